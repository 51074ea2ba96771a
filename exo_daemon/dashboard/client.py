"""What a dashboard sees of a daemon: a Zenoh subscriber (:class:`DashboardClient`) filling a
:class:`DashboardState`, and the pure :func:`render` of one plain-text frame (docs/protocol.md).

Samples whose encoding is not the one docs/protocol.md gives for their key are refused and counted, like
undecodable ones. The terminal view (:mod:`exo_daemon.dashboard`) and the web page
(:mod:`exo_daemon.dashboard.web`) both read from it.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from ..zenoh_link import protocol as P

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
