"""``exo-dashboard``: a view of a running daemon over Zenoh, in a terminal or (``--web``) in a browser.

Shows the current terrain and confidence, the terrain probabilities, GVF predictions against the actual
signals, loop timing, faults and learning progress, and whether the daemon's liveliness token is alive.
``--seconds N`` / ``--once`` print one plain-text frame and exit (for scripts and tests); otherwise the
screen is redrawn with ANSI escapes until Ctrl-C. ``--web`` serves the same view as a live page instead
(:mod:`exo_daemon.dashboard.web`). The session connects only where told, with multicast scouting off
(docs/method.md §9). Frames are rendered by the pure :func:`render`. Samples whose encoding is not the one
docs/protocol.md gives for their key are refused and counted, like undecodable ones.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from ..config import ConfigError, ZenohConfig
from ..config.schema import ZenohTLSConfig
from ..zenoh_link import protocol as P
from ..zenoh_link.session import ZenohLinkError, open_session

# The encoding of each output (docs/protocol.md, "Key expressions and QoS").
ENCODINGS = {
    "mode": zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("exo.mode.v1"),
    "probs": zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("exo.probs.v1"),
    "predictions": zenoh.Encoding.APPLICATION_OCTET_STREAM.with_schema("exo.predictions.v1"),
    "status": zenoh.Encoding.APPLICATION_JSON,
}


@dataclass
class DashboardState:
    """What the dashboard has seen; ``*_at`` are the dashboard's monotonic receive times (s)."""

    prefix: str
    terrains: tuple[str, ...] = ()
    signals: tuple[str, ...] = ()
    mode: P.ModeMessage | None = None
    mode_at: float = 0.0
    probs: P.ProbsMessage | None = None
    predictions: P.PredictionsMessage | None = None
    status: dict[str, Any] | None = None
    status_at: float = 0.0
    alive: bool | None = None
    links: int | None = None  # Zenoh peers + routers this session is connected to
    bad_messages: int = 0
    last_error: str = ""
    counts: dict[str, int] = field(default_factory=dict)


def _terrain_name(state: DashboardState, index: int) -> str:
    if index == P.NO_TERRAIN:
        return "(none)"
    return state.terrains[index] if index < len(state.terrains) else f"terrain[{index}]"


def _bar(value: float, width: int = 20) -> str:
    if not np.isfinite(value):
        return "?" * width
    n = round(min(max(value, 0.0), 1.0) * width)
    return "#" * n + "." * (width - n)


def _fmt_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}={_fmt_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def _fmt_dict(d: Any) -> str:
    if not isinstance(d, dict) or not d:
        return "-"
    return "  ".join(f"{k}={_fmt_value(v)}" for k, v in d.items())


def _fmt_num(v: float) -> str:
    return "   nan" if not np.isfinite(v) else f"{v:6.3f}"


def render(state: DashboardState, now: float) -> str:
    """One plain-text frame of the dashboard (``now``: monotonic seconds, for message ages)."""
    alive = {None: "unknown", True: "alive", False: "LOST"}[state.alive]
    links = (
        ""
        if state.links is None
        else f"  links={state.links}" + (" (NOT CONNECTED)" if not state.links else "")
    )
    lines = [f"exo-dashboard  prefix={state.prefix}  daemon={alive}{links}"]
    m = state.mode
    if m is None:
        lines.append("terrain: (no mode message yet)")
    else:
        flags = [
            name
            for on, name in ((m.manual_override, "MANUAL"), (m.safe_mode, "SAFE"), (m.fault, "FAULT"))
            if on
        ]
        lines.append(
            f"terrain: {_terrain_name(state, m.terrain)}  confidence {m.confidence:.3f}  tick {m.tick}"
            f"  model v{m.model_version}  age {now - state.mode_at:.2f}s  {' '.join(flags)}".rstrip()
        )
    if state.probs is not None:
        lines.append("probabilities:")
        for i, p in enumerate(state.probs.probs):
            lines.append(f"  {_terrain_name(state, i):<16} {float(p):.3f} {_bar(float(p))}")
    s = state.status
    if s is None:
        lines.append("status: (none yet)")
    else:
        faults = s.get("faults") or []
        lines.append(f"loop: {_fmt_dict(s.get('timing'))}")
        lines.append(
            f"faults: {', '.join(map(str, faults)) if faults else 'none'}  safe_mode={s.get('safe_mode')}"
        )
        lines.append(f"learning: {_fmt_dict(s.get('learning'))}  model v{s.get('model_version')}")
        lines.append(f"status age {now - state.status_at:.1f}s")
    pr = state.predictions
    if pr is not None:
        lines.append("GVF predictions vs actual (normalised; group 0):")
        lines.append(f"  {'signal':<20} {'actual':>6} {'pred':>6}  actual / pred")
        for i, a in enumerate(pr.actual):
            name = state.signals[i] if i < len(state.signals) else f"signal[{i}]"
            pred = float(pr.predictions[0, i])
            lines.append(
                f"  {name:<20} {_fmt_num(float(a))} {_fmt_num(pred)}  {_bar(float(a), 10)} {_bar(pred, 10)}"
            )
    if state.bad_messages:
        lines.append(f"rejected messages: {state.bad_messages} (last: {state.last_error})")
    return "\n".join(lines) + "\n"


class DashboardClient:
    """Subscribes to a daemon's outputs and keeps a :class:`DashboardState` (thread-safe snapshot)."""

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self.keys = P.Keys(prefix)
        self.state = DashboardState(prefix)
        self._lock = threading.Lock()
        self._session = session
        self._info_tried = 0.0
        self._entities: list[Any] = [
            session.declare_subscriber(self.keys.mode, self._on(self._mode, "mode")),
            session.declare_subscriber(self.keys.probs, self._on(self._probs, "probs")),
            session.declare_subscriber(self.keys.predictions, self._on(self._pred, "predictions")),
            session.declare_subscriber(self.keys.status, self._on(self._status, "status")),
            session.liveliness().declare_subscriber(self.keys.alive, self._on_alive, history=True),
        ]

    def _on(self, handle: Any, what: str) -> Any:
        expected = ENCODINGS[what]

        def callback(sample: zenoh.Sample) -> None:
            try:
                if sample.encoding != expected:
                    raise P.ProtocolError(f"{what}: encoding {sample.encoding}, expected {expected}")
                with self._lock:
                    handle(sample.payload.to_bytes())
            except P.ProtocolError as err:
                with self._lock:
                    self.state.bad_messages += 1
                    self.state.last_error = str(err)

        return callback

    def _mode(self, data: bytes) -> None:
        self.state.mode = P.decode_mode(data)
        self.state.mode_at = time.monotonic()

    def _probs(self, data: bytes) -> None:
        self.state.probs = P.decode_probs(data)

    def _pred(self, data: bytes) -> None:
        self.state.predictions = P.decode_predictions(data)

    def _status(self, data: bytes) -> None:
        self.state.status = P.decode_json(data, P.STATUS_SCHEMA)
        self.state.status_at = time.monotonic()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.state.alive = sample.kind == zenoh.SampleKind.PUT

    def refresh_info(self, timeout_s: float = 1.0) -> bool:
        """Ask ``<prefix>/query/info`` for terrain and signal names; True once known."""
        if self.state.terrains:
            return True
        try:
            for reply in self._session.get(self.keys.query("info"), timeout=timeout_s):
                if reply.ok is None:
                    continue
                info = P.decode_json(reply.ok.payload.to_bytes(), P.INFO_SCHEMA)
                with self._lock:
                    self.state.terrains = tuple(map(str, info.get("terrains", ())))
                    self.state.signals = tuple(map(str, info.get("signals", ())))
                return True
        except (zenoh.ZError, P.ProtocolError) as err:
            with self._lock:
                self.state.last_error = f"info: {err}"
        return False

    def frame(self) -> str:
        try:
            links = len(list(self._session.info.peers_zid())) + len(list(self._session.info.routers_zid()))
        except zenoh.ZError:
            links = 0
        with self._lock:
            self.state.links = links
            return render(self.state, time.monotonic())

    def close(self) -> None:
        for e in self._entities:
            e.undeclare()


def _parse(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        prog="exo-dashboard",
        description="Terminal view of an exo-daemon over Zenoh; with --web, a live web page instead.",
    )
    ap.add_argument("--connect", action="append", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--prefix", default="exo", help="the daemon's key prefix (default: exo)")
    ap.add_argument("--mode", choices=("peer", "client"), default="peer", help="Zenoh session mode")
    group = ap.add_mutually_exclusive_group()
    group.add_argument(
        "--seconds", type=float, help="listen N seconds, print one plain-text frame, exit (--web: serve N s)"
    )
    group.add_argument("--once", action="store_true", help="print one frame as soon as a mode arrives")
    ap.add_argument("--timeout", type=float, default=10.0, help="--once: give up after N seconds")
    ap.add_argument("--refresh", type=float, default=5.0, help="interactive redraws per second")
    ap.add_argument(
        "--tls-ca", default="", help="TLS: the CA certificate (PEM) of a daemon on tls/ endpoints"
    )
    ap.add_argument("--tls-cert", default="", help="TLS: this dashboard's certificate (PEM), for mutual TLS")
    ap.add_argument("--tls-key", default="", help="TLS: this dashboard's private key (PEM), for mutual TLS")
    ap.add_argument(
        "--web",
        action="store_true",
        help="serve a live web page (HTTP + WebSocket) instead of the terminal view",
    )
    ap.add_argument(
        "--listen",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="--web: where the page is served (default 127.0.0.1:8080; port 0 picks a free one)",
    )
    args = ap.parse_args(argv)
    if args.web and args.once:
        ap.error("--once prints a terminal frame; it cannot be combined with --web")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Exit codes: 0 a mode was seen, 1 none was seen (plain-text modes), 2 bad arguments or no session."""
    args = _parse(argv)
    if args.web:
        from .web import parse_listen

        try:
            parse_listen(args.listen)
        except ValueError as err:
            print(f"exo-dashboard: {err}", file=sys.stderr)
            return 2
    try:
        tls = ZenohTLSConfig(ca=args.tls_ca, cert=args.tls_cert, key=args.tls_key, mtls=bool(args.tls_cert))
        cfg = ZenohConfig(mode=args.mode, connect=tuple(args.connect), prefix=args.prefix, tls=tls)
        session = open_session(cfg)
    except ConfigError as err:
        print(f"exo-dashboard: --tls-{err.path}: {err.detail}", file=sys.stderr)
        return 2
    except (ZenohLinkError, ValueError) as err:
        print(f"exo-dashboard: {err}", file=sys.stderr)
        return 2
    if args.web:
        from .web import serve

        try:
            return serve(session, args.prefix, args.listen, seconds=args.seconds)
        finally:
            session.close()
    client = DashboardClient(session, args.prefix)
    try:
        if args.seconds is not None or args.once:
            end = time.monotonic() + (args.seconds if args.seconds is not None else args.timeout)
            while time.monotonic() < end:
                client.refresh_info(timeout_s=0.5)
                if args.once and client.state.mode is not None:
                    break
                time.sleep(0.05)
            client.refresh_info(timeout_s=0.5)
            sys.stdout.write(client.frame())
            return 0 if client.state.mode is not None else 1
        while True:
            client.refresh_info(timeout_s=0.2)
            sys.stdout.write("\x1b[H\x1b[2J" + client.frame())
            sys.stdout.flush()
            time.sleep(1.0 / max(args.refresh, 0.1))
    except KeyboardInterrupt:
        return 0
    finally:
        client.close()
        session.close()
