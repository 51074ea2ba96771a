"""CAN ingest: frames → per-tick :class:`~exo_daemon.sample_set.SampleSet`.

:class:`IngestCore` is the pure, lockstep part: feed it ``can.Message`` objects, take a snapshot at a
time; everything is driven by the message timestamps and the snapshot time, so replay and evaluation
are deterministic. It keeps the latest valid value per channel (sample-and-hold), when it arrived and
when it last changed, and counts integrity problems; nothing in it raises. :class:`CanIngest` is the
live edge: a python-can bus from :class:`~exo_daemon.config.CANConfig`, a ``can.Notifier`` whose
listener handles ``on_error``, a bounded queue (overflow counted), and reopening after the bus fails
(a Notifier thread ends on its first error, docs/method.md §9).
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Database

from ..config.schema import Config
from ..sample_set import BusHealth, SampleSet
from .dbc import load_database
from .errors import ErrorFrameState
from .frames import CounterTracker, FrameCodec, FrameStatus, counter_of

log = logging.getLogger(__name__)
BUS_STATES = {can.BusState.ACTIVE: "active", can.BusState.PASSIVE: "passive", can.BusState.ERROR: "bus_off"}


def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """The python-can bus the daemon, its replay and the firmware simulator open (``can`` config keys)."""
    return can.Bus(interface=interface, channel=channel, bitrate=bitrate)


def database_for(config: Config) -> Database:
    """The DBC named by ``config.can.dbc`` (empty: the packaged one)."""
    return load_database(config.can.dbc)


@dataclass(slots=True)
class _Counts:
    counter_gaps: int = 0
    duplicates: int = 0
    checksum_errors: int = 0
    decode_errors: int = 0
    error_frames: int = 0
    out_of_range: int = 0
    node_resets: int = 0
    invalid_values: int = 0
    frames_rx: int = 0


class IngestCore:
    """Lockstep ingest: ``feed`` frames, ``snapshot(t)`` per tick. Montage signals absent from the DBC stay NaN."""

    def __init__(self, config: Config, db: Database | None = None) -> None:
        self.codec = FrameCodec(db if db is not None else database_for(config))
        self.terrains = config.terrains
        names = config.montage.names
        n = len(names)
        self.values = np.full(n, np.nan)
        self.updated_t = np.full(n, -np.inf)
        self.changed_t = np.full(n, -np.inf)
        self.lo = np.array([s.min for s in config.montage.signals])
        self.hi = np.array([s.max for s in config.montage.signals])
        index = {name: i for i, name in enumerate(names)}
        self._channels: dict[int, list[tuple[str, int]]] = {}
        for m in self.codec.db.messages:
            self._channels[m.frame_id] = [(s.name, index[s.name]) for s in m.signals if s.name in index]
        self._node_messages: dict[str, list[int]] = {}
        for m in self.codec.db.messages:
            self._node_messages.setdefault(m.senders[0] if m.senders else "", []).append(m.frame_id)
        self._boot: dict[int, float] = {}
        self.counters = CounterTracker()
        self.mode_selection: int | None = None
        self.mode_selection_t = -math.inf
        self.bus_state = "active"  # the interface's own view (CanIngest sets it); error frames may say worse
        self.errors = ErrorFrameState()
        self.dropped_rx = 0
        self._c = _Counts()

    def feed(self, msg: can.Message) -> None:
        """Take one received frame into the state; problems are counted, never raised."""
        c = self._c
        c.frames_rx += 1
        if msg.is_error_frame:
            c.error_frames += 1
            self.errors.feed(msg)  # SocketCAN reports bus-off and error-passive only this way
            return
        fid, data = msg.arbitration_id, bytes(msg.data)
        if msg.is_remote_frame:
            c.decode_errors += 1
            return
        status = self.codec.check(fid, data)
        if status is FrameStatus.BAD_CHECKSUM:
            c.checksum_errors += 1
            return
        if status is not FrameStatus.OK:
            c.decode_errors += 1
            return
        try:
            decoded = self.codec.decode(fid, data)
        except Exception:  # a malformed payload must not reach the loop
            c.decode_errors += 1
            return
        gap = self.counters.observe(fid, counter_of(data))
        if "node_state" in decoded and self._status(fid, decoded):
            self.counters.observe(fid, counter_of(data))  # a fresh boot: its counters start anew
            return
        if gap < 0:
            c.duplicates += 1
            return
        c.counter_gaps += gap
        if "terrain" in decoded:
            self._mode(decoded["terrain"], msg.timestamp)
        for name, i in self._channels[fid]:
            self._value(i, decoded[name], msg.timestamp)

    def _status(self, fid: int, decoded: dict[str, float | str]) -> bool:
        """Detect a node reset (boot state or uptime going back); forget that node's counters."""
        uptime = float(decoded.get("uptime", 0.0))
        prev = self._boot.get(fid)
        self._boot[fid] = uptime
        if prev is None or not (decoded["node_state"] == "boot" or uptime < prev):
            return False
        self._c.node_resets += 1
        sender = self.codec.by_id[fid].senders
        for other in self._node_messages.get(sender[0] if sender else "", [fid]):
            self.counters.reset(other)
        return True

    def _mode(self, terrain: float | str, t: float) -> None:
        if terrain == "none":
            self.mode_selection, self.mode_selection_t = None, t
        elif isinstance(terrain, str) and terrain in self.terrains:
            self.mode_selection, self.mode_selection_t = self.terrains.index(terrain), t
        else:
            self._c.decode_errors += 1

    def _value(self, i: int, v: float | str, t: float) -> None:
        if isinstance(v, str) or math.isnan(v):
            self._c.invalid_values += 1
            return
        if not self.lo[i] <= v <= self.hi[i]:
            self._c.out_of_range += 1
            return
        if v != self.values[i]:
            self.changed_t[i] = t
        self.values[i], self.updated_t[i] = v, t

    def effective_bus_state(self) -> str:
        """The worse of the interface's state and what its error frames reported (down > bus_off > passive)."""
        order = ("active", "passive", "bus_off", "down")
        mine, frames = self.bus_state, self.errors.state
        if mine not in order:
            return mine  # a state this code does not know: the checks fail closed on it
        return max(mine, frames, key=order.index)

    def snapshot(self, t: float) -> SampleSet:
        """The state at time ``t``; health counters are the deltas since the previous snapshot."""
        c = self._c
        health = BusHealth(
            counter_gaps=c.counter_gaps,
            duplicates=c.duplicates,
            checksum_errors=c.checksum_errors,
            decode_errors=c.decode_errors,
            error_frames=c.error_frames,
            out_of_range=c.out_of_range,
            node_resets=c.node_resets,
            bus_state=self.effective_bus_state(),
            dropped_rx=self.dropped_rx,
            invalid_values=c.invalid_values,
            frames_rx=c.frames_rx,
        )
        self._c, self.dropped_rx = _Counts(), 0
        return SampleSet(
            t=t,
            values=self.values.copy(),
            age_s=t - self.updated_t,
            mode_selection=self.mode_selection,
            mode_selection_age_s=t - self.mode_selection_t,
            health=health,
            unchanged_s=t - self.changed_t,
        )


class _Receiver(can.Listener):
    """Notifier listener: restamp on the loop's clock, bounded hand-off, errors recorded (never raised)."""

    def __init__(self, size: int, clock: Callable[[], float]) -> None:
        self.queue: queue.Queue[can.Message] = queue.Queue(maxsize=size)
        self.clock = clock
        self.dropped = 0
        self.error: Exception | None = None
        self._lock = threading.Lock()

    def on_message_received(self, msg: can.Message) -> None:
        msg.timestamp = self.clock()
        try:
            self.queue.put_nowait(msg)
        except queue.Full:
            with self._lock:
                self.dropped += 1

    def on_error(self, exc: Exception) -> None:
        log.warning("CAN receive failed: %s", exc)
        self.error = exc

    def take_dropped(self) -> int:
        with self._lock:
            n, self.dropped = self.dropped, 0
        return n


class CanIngest:
    """Live ingest from the configured bus. Call :meth:`snapshot` once per tick from the loop thread."""

    def __init__(
        self,
        config: Config,
        bus_factory: Callable[[], can.BusABC] | None = None,
        clock: Callable[[], float] = time.monotonic,
        queue_size: int = 4096,
        reopen_after_s: float = 1.0,
    ) -> None:
        cfg = config.can
        self.core = IngestCore(config)
        self.clock = clock
        self.queue_size = queue_size
        self.reopen_after_s = reopen_after_s
        self._factory = bus_factory or (lambda: open_bus(cfg.interface, cfg.channel, cfg.bitrate))
        self.bus: can.BusABC | None = None
        self.notifier: can.Notifier | None = None
        self.rx = _Receiver(queue_size, clock)
        self._failed_t = -math.inf
        self.reopens = 0
        self.open_error = ""  # why the bus is not open (empty once it is)
        self._link = cfg.channel if cfg.interface == "socketcan" and bus_factory is None else None
        self.tap: Callable[[can.Message], None] | None = None  # sees every frame taken in (the recorder)
        self._open()

    def link_problem(self) -> str:
        """Why the SocketCAN link is unusable (no such interface, or not up), else ``""``.

        A raw socket binds to a link that is down and then only reports ENETDOWN; the link's flags in
        /sys/class/net say it directly. Only for the configured ``socketcan`` channel.
        """
        if self._link is None:
            return ""
        try:
            flags = int(Path(f"/sys/class/net/{self._link}/flags").read_text(), 16)
        except FileNotFoundError:
            return f"no network interface {self._link}"
        except (OSError, ValueError) as exc:
            return f"cannot read the state of {self._link}: {exc}"
        return "" if flags & 0x1 else f"{self._link} is down"  # IFF_UP

    def problem(self) -> str:
        """Why the bus cannot deliver frames now (cannot open, failed, link down), else ``""``."""
        link = self.link_problem()  # the cause, when a receive error is only its ENETDOWN
        if self.bus is None:
            return self.open_error or link or "not open"
        if link:
            return link
        return f"receive failed: {self.rx.error}" if self.rx.error is not None else ""

    def try_open(self) -> str:
        """Reopen the bus if it is closed and the retry interval passed; returns :meth:`problem`."""
        now = self.clock()
        if self.rx.error is not None and self.bus is not None:
            self._close_bus()
            self._failed_t = now
        if self.bus is None and now - self._failed_t >= self.reopen_after_s:
            self.reopens += 1
            self._open()
        return self.problem()

    def _open(self) -> None:
        try:
            self.bus = self._factory()
            self.rx = _Receiver(self.queue_size, self.clock)
            self.notifier = can.Notifier(self.bus, [self.rx], timeout=0.1)
            self.core.bus_state = "active"
            self.core.errors.reset()  # a reopened bus starts error-active
            self.open_error = ""
        except Exception as exc:  # interface missing or link down: report, retry later
            reason = f"cannot open: {type(exc).__name__}: {exc}"
            if reason != self.open_error:  # one log line per distinct reason while it retries
                log.warning("CAN bus %s", reason)
            self.open_error = reason
            self._close_bus()
            self.core.bus_state = "down"
            self._failed_t = self.clock()

    def _close_bus(self) -> None:
        if self.notifier is not None:
            self.notifier.stop(timeout=0.5)
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception as exc:
                log.debug("bus shutdown: %s", exc)
        self.notifier, self.bus = None, None

    def _supervise(self, now: float) -> None:
        if self.rx.error is not None and self.bus is not None:
            self._close_bus()
            self.core.bus_state = "down"
            self._failed_t = now
        if self.bus is None:
            if now - self._failed_t >= self.reopen_after_s:
                self.reopens += 1
                self._open()
            return
        try:
            self.core.bus_state = BUS_STATES.get(self.bus.state, "active")
        except Exception:  # interfaces that cannot tell
            self.core.bus_state = "active"
        if self._link is not None and self.link_problem():
            self.core.bus_state = "down"

    def drain(self) -> None:
        """Decode what arrived so far (at most one queue's worth); the loop calls it just before a tick."""
        rx = self.rx
        for _ in range(self.queue_size):
            try:
                msg = rx.queue.get_nowait()
            except queue.Empty:
                break
            self.core.feed(msg)
            if self.tap is not None:
                self.tap(msg)

    def snapshot(self, t: float | None = None) -> SampleSet:
        """Drain what arrived (at most one queue's worth), then the state at ``t`` (default: now)."""
        now = self.clock() if t is None else t
        rx = self.rx
        self.drain()
        self.core.dropped_rx += rx.take_dropped()
        self._supervise(now)
        snap = self.core.snapshot(now)
        if rx.error is not None and snap.health.bus_state != "down":
            snap = replace(snap, health=replace(snap.health, bus_state="down"))
        return snap

    def close(self) -> None:
        """Stop the notifier and shut the bus down."""
        self._close_bus()

    def __enter__(self) -> CanIngest:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
