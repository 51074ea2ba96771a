"""``exo-dashboard --web``: the dashboard as a live web page, for the people walking beside the exo.

One process: a Zenoh subscriber (the terminal dashboard's :class:`~exo_daemon.dashboard.client.DashboardClient`,
the same session options) keeps the latest of every output and a short history; an ASGI app (Starlette
under uvicorn) serves one page and pushes updates to each browser over a WebSocket.

Decoupling (docs/protocol.md, "Delivery"): the daemon publishes with congestion control ``DROP``, and
this process's Zenoh callbacks only decode and store under a lock; they never wait for a browser. Each
browser has its own sender that wakes at most every :data:`PUSH_PERIOD_S` (10 updates a second) and
sends the *latest* state, so a slow tablet only gets fewer, fresher updates: nothing queues for it.

Label buttons put ``{"terrain": "<name>"}`` (``application/json``) on ``<prefix>/terrain/label``, as any
manual selection. A label the daemon will not take is reported on the page: where the daemon's access
control does not admit this dashboard as a label publisher (docs/security.md), the daemon's label
subscriber is never announced to it, so the label publisher has no match and the label is refused
before it is sent; otherwise the daemon's health counters (``labels_accepted`` / ``labels_rejected`` /
``labels_rate_limited``) say what became of it.

The page and its charting library (uPlot, vendored under ``static/vendor/uplot/`` with its licence) are
package data: the page needs no network beyond this server.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np
import uvicorn
import zenoh
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from ..zenoh_link import protocol as P
from ..zenoh_link.publisher import publisher_matched
from .client import DashboardClient

STATIC = Path(__file__).with_name("static")
PUSH_PERIOD_S = 0.1  # at most 10 updates a second to each browser
TIMELINE_S = 60.0  # the timeline of modes and selections
PLOT_S = 20.0  # the scrolling plot of predictions against the actual signal
RING = 1024  # predictions kept (> PLOT_S at 33 Hz)
SEGMENT_GAP_S = 0.5  # a gap in the mode stream longer than this starts a new timeline segment
SILENT_S = 1.0  # no mode for this long: the page says the daemon is silent
STATUS_STALE_S = 1.5  # no valid status (1 Hz) for this long: ask the health queryable instead
LABEL_CONFIRM_S = 2.0  # how long to watch the daemon's counters for what became of a label
SEND_TIMEOUT_S = 5.0  # a browser that takes longer to take one update is dropped
_LABEL_COUNTERS = ("labels_accepted", "labels_rejected", "labels_rate_limited")


def _num(x: Any, digits: int = 4) -> float | None:
    """A JSON-safe number: NaN and infinities become None."""
    v = float(x)
    return round(v, digits) if math.isfinite(v) else None


def _nums(a: Any, digits: int = 4) -> list[float | None]:
    return [_num(v, digits) for v in np.asarray(a, dtype=np.float64).reshape(-1)]


def parse_listen(listen: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) → (host, port); raises ValueError naming what is wrong."""
    host, sep, port = listen.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--listen must be HOST:PORT (e.g. 127.0.0.1:8080); got {listen!r}")
    return host, int(port)


class WebHub(DashboardClient):
    """The dashboard's Zenoh side for the web page: the latest outputs plus the history the page plots.

    Zenoh callbacks run on Zenoh's threads and only store; :meth:`snapshot` and :meth:`predictions_since`
    are what the web side reads, and :meth:`send_label` is a manual selection (blocking: call it off the
    event loop).
    """

    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self._segments: deque[list[Any]] = deque()  # [t_start, t_end, terrain index, manual]
        self._labels_seen: deque[tuple[float, int]] = deque()  # labels on the label key, any peer
        self._ring: np.ndarray | None = None  # (RING, groups + 1, signals): predictions, then actual
        self._ring_t = np.zeros(RING)
        self._seq = 0  # predictions received so far
        self.last_label: dict[str, Any] | None = None
        self._label_send = threading.Lock()
        self._stop = threading.Event()
        super().__init__(session, prefix)
        # Remote destinations only: the match then means "a daemon takes labels from us", not our own
        # label watcher below (our own presses are recorded when they are sent).
        self._label_pub = session.declare_publisher(
            self.keys.label,
            encoding=zenoh.Encoding.APPLICATION_JSON,
            allowed_destination=zenoh.Locality.REMOTE,
        )
        self._entities += [session.declare_subscriber(self.keys.label, self._on_label_seen), self._label_pub]
        self._thread = threading.Thread(target=self._background, name="dashboard-info", daemon=True)

    def start(self) -> None:
        self._thread.start()

    # --- Zenoh side (callbacks hold self._lock) ------------------------------------------------------

    def _mode(self, data: bytes) -> None:
        super()._mode(data)
        m, t = self.state.mode, self.state.mode_at
        assert m is not None
        key = [m.terrain, m.manual_override]
        segs = self._segments
        if segs and segs[-1][2:] == key and t - segs[-1][1] < SEGMENT_GAP_S:
            segs[-1][1] = t
        else:
            segs.append([t, t, *key])
        while segs and segs[0][1] < t - TIMELINE_S:
            segs.popleft()

    def _pred(self, data: bytes) -> None:
        super()._pred(data)
        pr = self.state.predictions
        assert pr is not None
        groups, signals = pr.predictions.shape
        if self._ring is None or self._ring.shape[1:] != (groups + 1, signals):
            self._ring = np.full((RING, groups + 1, signals), np.nan, dtype=np.float32)
            self._seq = 0
        k = self._seq % RING
        self._ring[k, :groups] = pr.predictions
        self._ring[k, groups] = pr.actual
        self._ring_t[k] = time.monotonic()
        self._seq += 1

    def _on_label_seen(self, sample: zenoh.Sample) -> None:
        try:
            with self._lock:
                self._label_seen(P.decode_label(sample.payload.to_bytes(), self.state.terrains))
        except P.ProtocolError:
            pass  # someone else's bad label: the daemon counts it, not us

    def _label_seen(self, index: int) -> None:
        """A label on the label key (another peer's, or ours); holds self._lock."""
        now = time.monotonic()
        self._labels_seen.append((now, index))
        while self._labels_seen and self._labels_seen[0][0] < now - TIMELINE_S:
            self._labels_seen.popleft()

    def _background(self) -> None:
        """Terrain and signal names (until known), the number of Zenoh links, and the health fallback."""
        while not self._stop.is_set():
            self.refresh_info(timeout_s=0.5)
            try:
                links = len(list(self._session.info.peers_zid())) + len(
                    list(self._session.info.routers_zid())
                )
            except zenoh.ZError:
                links = 0
            with self._lock:
                self.state.links = links
                stale = self.state.status is None or time.monotonic() - self.state.status_at > STATUS_STALE_S
            if stale and self.state.alive:
                self._status_from_health()
            self._stop.wait(0.5)

    def _status_from_health(self) -> None:
        """No valid status lately (none sent, or refused): ``<prefix>/query/health`` carries the same
        faults, timing and learning (docs/protocol.md, health JSON), so the page shows those instead."""
        asked_at = self.state.status_at
        try:
            for reply in self._session.get(self.keys.query("health"), timeout=0.5):
                if reply.ok is not None:
                    health = P.decode_json(reply.ok.payload.to_bytes(), P.HEALTH_SCHEMA)
                    with self._lock:
                        if self.state.status_at == asked_at:  # no status came in meanwhile
                            self.state.status = {**health, "source": "health"}
                            self.state.status_at = time.monotonic()
                    return
        except (zenoh.ZError, P.ProtocolError) as err:
            with self._lock:
                self.state.last_error = f"health: {err}"

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        for e in self._entities:
            with contextlib.suppress(Exception):
                e.undeclare()

    # --- what the page reads -------------------------------------------------------------------------

    def snapshot(self, now: float | None = None) -> dict[str, Any]:
        """Everything the page shows except the plot (JSON-safe); times are seconds before ``now``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            st = self.state
            terrains = list(st.terrains)
            m = st.mode
            mode = None
            if m is not None:
                name = None if m.terrain == P.NO_TERRAIN else self._name(m.terrain)
                mode = {
                    "terrain": name,
                    "index": None if m.terrain == P.NO_TERRAIN else m.terrain,
                    "confidence": _num(m.confidence),
                    "manual": m.manual_override,
                    "safe": m.safe_mode,
                    "fault": m.fault,
                    "tick": m.tick,
                    "model_version": m.model_version,
                }
            timeline = {
                "window_s": TIMELINE_S,
                "modes": [
                    [round(a - now, 3), round(b - now, 3), None if i == P.NO_TERRAIN else i, manual]
                    for a, b, i, manual in self._segments
                    if b >= now - TIMELINE_S
                ],
                "labels": [[round(t - now, 3), i] for t, i in self._labels_seen if t >= now - TIMELINE_S],
            }
            pr = st.predictions
            return {
                "type": "update",
                "prefix": st.prefix,
                "terrains": terrains,
                "signals": list(st.signals),
                "groups": 0 if pr is None else int(pr.predictions.shape[0]),
                "alive": st.alive,
                "links": st.links,
                "mode": mode,
                "mode_age_s": None if m is None else round(now - st.mode_at, 3),
                "probs": None if st.probs is None else _nums(st.probs.probs),
                "timeline": timeline,
                "status": st.status,
                "status_age_s": None if st.status is None else round(now - st.status_at, 3),
                "bad_messages": st.bad_messages,
                "last_error": st.last_error,
                "last_label": self.last_label,
            }

    def _name(self, index: int) -> str:
        t = self.state.terrains
        return t[index] if index < len(t) else f"terrain[{index}]"

    def predictions_since(self, signal: int, cursor: int) -> tuple[dict[str, Any] | None, int]:
        """The plot's new points for ``signal`` since ``cursor`` (0: the whole window), and the new cursor.

        ``reset`` in the answer tells the page to drop what it had (a new signal, or it fell behind).
        """
        now = time.monotonic()
        with self._lock:
            ring, seq = self._ring, self._seq
            if ring is None or not 0 <= signal < ring.shape[2]:
                return None, cursor
            first = max(0, seq - RING + 1)
            reset = cursor < first or cursor > seq or cursor == 0
            start = first if reset else cursor
            idx = np.arange(start, seq) % RING
            t = self._ring_t[idx]
            keep = t >= now - PLOT_S
            idx, t = idx[keep], t[keep]
            values = ring[idx, :, signal]  # (n, groups + 1)
        groups = values.shape[1] - 1
        return {
            "signal": signal,
            "reset": reset,
            "now": round(now, 3),
            "t": [round(float(x), 3) for x in t],
            "pred": [_nums(values[:, g]) for g in range(groups)],
            "actual": _nums(values[:, groups]),
        }, seq

    # --- manual selection ----------------------------------------------------------------------------

    def _health_counters(self) -> dict[str, Any] | None:
        """The daemon's label counters from ``<prefix>/query/health`` (None when it does not answer)."""
        try:
            for reply in self._session.get(self.keys.query("health"), timeout=0.5):
                if reply.ok is not None:
                    zc = P.decode_json(reply.ok.payload.to_bytes(), P.HEALTH_SCHEMA).get("zenoh", {})
                    return zc if isinstance(zc, dict) else None
        except (zenoh.ZError, P.ProtocolError):
            pass
        return None

    def send_label(self, terrain: str) -> dict[str, Any]:
        """Put the user's selection on ``<prefix>/terrain/label`` and find out what became of it.

        Blocks up to :data:`LABEL_CONFIRM_S`. The answer (also kept as :attr:`last_label`) has ``ok``:
        True (the daemon took it), False (refused, ``text`` says why) or None (sent, not confirmed).
        """
        with self._label_send:
            with self._lock:
                terrains, alive = self.state.terrains, self.state.alive
            if terrain not in terrains:
                known = ", ".join(terrains) or "none known yet"
                result = self._label_result(terrain, False, f"refused: unknown terrain (known: {known})")
            elif alive is not True:
                result = self._label_result(terrain, False, "refused: the daemon is not alive")
            elif not publisher_matched(self._label_pub):
                result = self._label_result(
                    terrain,
                    False,
                    "refused: the daemon does not take labels from this dashboard (its access control "
                    "admits only its label publishers)",
                )
            else:
                result = self._put_label(terrain)
            self.last_label = result
            return result

    def _put_label(self, terrain: str) -> dict[str, Any]:
        before = self._health_counters()
        try:
            self._label_pub.put(json.dumps({"terrain": terrain}))
        except zenoh.ZError as err:
            return self._label_result(terrain, False, f"refused: Zenoh could not send it ({err})")
        with self._lock:
            self._label_seen(self.state.terrains.index(terrain))
        if before is None:
            return self._label_result(terrain, None, "sent; the daemon did not confirm it")
        end = time.monotonic() + LABEL_CONFIRM_S
        while time.monotonic() < end:
            time.sleep(0.05)
            after = self._health_counters()
            if after is None:
                continue
            grew = {k: int(after.get(k, 0)) - int(before.get(k, 0)) for k in _LABEL_COUNTERS}
            if grew["labels_accepted"] > 0:
                return self._label_result(terrain, True, "accepted by the daemon")
            if grew["labels_rejected"] > 0:
                why = after.get("label_last_error", "")
                return self._label_result(terrain, False, f"refused by the daemon: {why}")
            if grew["labels_rate_limited"] > 0:
                return self._label_result(terrain, False, "refused by the daemon: too many labels a second")
        return self._label_result(terrain, None, "sent; the daemon did not confirm it")

    @staticmethod
    def _label_result(terrain: str, ok: bool | None, text: str) -> dict[str, Any]:
        return {"terrain": terrain, "ok": ok, "text": text, "at": time.time()}


@dataclass
class _Browser:
    """One WebSocket client: its chosen signal, its plot cursor and the label answers it waits for."""

    signal: int = 0
    cursor: int = 0
    answers: list[dict[str, Any]] = field(default_factory=list)
    tasks: set[asyncio.Task[Any]] = field(default_factory=set)
    label_pending: bool = False


def _same_origin(ws: WebSocket) -> bool:
    """A browser's WebSocket must come from this server's own page (no cross-site label presses)."""
    origin = ws.headers.get("origin")
    return origin is None or urlsplit(origin).netloc == ws.headers.get("host", "")


async def _push(ws: WebSocket, hub: WebHub, browser: _Browser) -> None:
    """Send the latest state at most every PUSH_PERIOD_S; a slow browser only gets fewer updates."""
    loop = asyncio.get_running_loop()
    while True:
        started = loop.time()
        msg = hub.snapshot()
        msg["pred"], browser.cursor = hub.predictions_since(browser.signal, browser.cursor)
        if browser.answers:
            msg["label_answers"], browser.answers = browser.answers, []
        text = json.dumps(msg, separators=(",", ":"), allow_nan=False)
        await asyncio.wait_for(ws.send_text(text), SEND_TIMEOUT_S)
        await asyncio.sleep(max(0.0, started + PUSH_PERIOD_S - loop.time()))


async def _on_message(hub: WebHub, browser: _Browser, msg: Any) -> None:
    if not isinstance(msg, dict):
        return
    if msg.get("type") == "signal" and isinstance(msg.get("index"), int):
        browser.signal, browser.cursor = msg["index"], 0
    elif msg.get("type") == "label" and isinstance(msg.get("terrain"), str):
        if browser.label_pending:  # one label at a time per browser: presses never pile up
            text = "not sent: the previous label is still being confirmed"
            browser.answers.append(WebHub._label_result(msg["terrain"], False, text))
            return
        browser.label_pending = True
        try:
            answer = await asyncio.to_thread(hub.send_label, msg["terrain"])
        finally:
            browser.label_pending = False
        browser.answers.append(answer)


def create_app(hub: WebHub) -> Starlette:
    """The page (``/``), its files (``/static/...``), the WebSocket (``/ws``) and ``/api/snapshot``."""

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def snapshot(request: Request) -> Response:
        return JSONResponse(hub.snapshot(), headers={"Cache-Control": "no-store"})

    async def websocket(ws: WebSocket) -> None:
        if not _same_origin(ws):
            await ws.close(code=1008)
            return
        await ws.accept()
        browser = _Browser()
        sender = asyncio.create_task(_push(ws, hub, browser))
        try:
            while True:
                receive = asyncio.ensure_future(ws.receive_json())
                done, _ = await asyncio.wait({receive, sender}, return_when=asyncio.FIRST_COMPLETED)
                if sender in done:  # the browser went away or stalled
                    receive.cancel()
                    break
                task = asyncio.create_task(_on_message(hub, browser, receive.result()))
                browser.tasks.add(task)
                task.add_done_callback(browser.tasks.discard)
        except (WebSocketDisconnect, RuntimeError, ValueError):
            pass
        finally:
            sender.cancel()
            with contextlib.suppress(BaseException):
                await sender

    return Starlette(
        routes=[
            Route("/", index),
            Route("/api/snapshot", snapshot),
            WebSocketRoute("/ws", websocket),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ]
    )


def _bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError:
        sock.close()
        raise
    sock.listen(128)  # connections wait in the backlog until uvicorn takes the socket
    sock.set_inheritable(True)
    return sock


def serve(session: zenoh.Session, prefix: str, listen: str, seconds: float | None = None) -> int:
    """Serve the page at ``listen`` until Ctrl-C / SIGTERM (or for ``seconds``); 2 if it cannot bind."""
    try:
        host, port = parse_listen(listen)
        sock = _bind(host, port)
    except (ValueError, OSError) as err:
        print(f"exo-dashboard: --listen {listen}: {err}", file=sys.stderr)
        return 2
    hub = WebHub(session, prefix)
    hub.start()
    config = uvicorn.Config(
        create_app(hub),
        log_level="warning",
        access_log=False,
        lifespan="off",
        ws_ping_interval=None,
        timeout_graceful_shutdown=1,
    )
    server = uvicorn.Server(config)
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    print(f"exo-dashboard: serving http://{shown}:{bound}/ (daemon prefix {prefix!r})", flush=True)
    timer = None
    if seconds is not None:
        timer = threading.Timer(seconds, lambda: setattr(server, "should_exit", True))
        timer.daemon = True
        timer.start()
    try:
        server.run(sockets=[sock])
    finally:
        if timer is not None:
            timer.cancel()
        hub.close()
        sock.close()
    return 0
