"""Replay of a recorded CAN log through the same pipeline (docs/method.md §7), any python-can format (``can.LogReader``).

Two ways: :func:`replay_onto_bus` sends at recorded timing (``can.MessageSync``) onto a bus (vcan0,
virtual); :func:`lockstep` feeds an :class:`~.ingest.IngestCore` straight from the messages and ticks at
``rate_hz`` of log time — as fast as possible and deterministic. Tick ``k`` is taken at
``t_first + (k + ½) / rate_hz`` and holds every frame stamped before it: half a period away from the
tick starts, where a node's burst of frames begins, so format rounding of timestamps cannot move a frame
across a tick.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from ..sample_set import SampleSet
from .ingest import IngestCore

log = logging.getLogger(__name__)


class LogError(ValueError):
    """A log file that cannot be read: the message names the file and what is wrong with it."""


LOG_SUFFIXES = (".asc", ".blf", ".csv", ".db", ".log", ".mf4", ".trc")


def read_log(path: str | Path) -> Iterator[can.Message]:
    """Messages of a log file (.blf, .asc, .csv, .log, …), in file order.

    Anything python-can's readers raise on a bad file (a corrupt BLF, a CSV that is not a python-can
    log, an unknown suffix, bytes that are not text) becomes one :class:`LogError` naming the file, the
    format and how far it got; so does a file that holds no frame at all.
    """
    name = Path(path)
    fmt = name.suffix.lower() or "(no suffix)"
    if fmt == MCAP_SUFFIX:  # a session the daemon recorded (docs/recording.md)
        yield from read_mcap(name)
        return
    n = 0
    try:
        if not name.is_file():
            raise LogError(f"{name}: no such file")
        with can.LogReader(str(path)) as reader:
            for msg in reader:
                if not isinstance(msg, can.Message):
                    raise LogError(f"{name}: not a CAN log ({fmt}): record {n + 1} is not a CAN frame")
                n += 1
                yield msg
    except LogError:
        raise
    except Exception as err:  # python-can's readers raise whatever their parser hits
        where = f"after {n} frame(s)" if n else "before the first frame"
        what = str(err).splitlines()[0] if str(err) else type(err).__name__
        if isinstance(err, ValueError) and "unknown" in what.lower() and "format" in what.lower():
            raise LogError(
                f"{name}: unknown log format {fmt!r}; readable: {', '.join(LOG_SUFFIXES)}"
            ) from None
        raise LogError(f"{name}: not a valid {fmt} CAN log ({where}): {type(err).__name__}: {what}") from None
    if n == 0:
        raise LogError(f"{name}: no CAN frames in it (an empty or header-only {fmt} log)")


MCAP_SUFFIX = ".mcap"


def read_mcap(path: Path) -> Iterator[can.Message]:
    """The CAN frames of a recorded session, as received; :class:`LogError` if it is not one."""
    from exo_daemon.recording import schemas
    from exo_daemon.recording.reader import RecordingError, read_messages

    n = 0
    try:
        for topic, record in read_messages(path):
            if topic == schemas.FRAMES:
                for msg in schemas.frames_of(record):
                    n += 1
                    yield msg
    except RecordingError as err:
        raise LogError(str(err)) from None
    if n == 0:
        raise LogError(f"{path}: no CAN frames in it (a session recorded without frames)")


def lockstep(messages: Iterable[can.Message], core: IngestCore, rate_hz: float = 33.0) -> Iterator[SampleSet]:
    """One sample set per tick of log time, from the first message to the last (inclusive)."""
    period = 1.0 / rate_hz
    t_first: float | None = None
    k = 0
    for msg in messages:
        if t_first is None:
            t_first = msg.timestamp
        while msg.timestamp >= t_first + (k + 0.5) * period:
            yield core.snapshot(t_first + (k + 0.5) * period)
            k += 1
        core.feed(msg)
    if t_first is not None:
        yield core.snapshot(t_first + (k + 0.5) * period)


@dataclass(frozen=True, slots=True)
class ReplayStats:
    """What :func:`replay_onto_bus` did."""

    sent: int
    send_errors: int


def replay_onto_bus(messages: Iterable[can.Message], bus: can.BusABC, skip_s: float = 60.0) -> ReplayStats:
    """Send at recorded timing (gaps over ``skip_s`` are shortened); failed sends (ENOBUFS, link down)
    are counted, not raised."""
    sent = errors = 0
    for msg in can.MessageSync(messages, timestamps=True, gap=0.0, skip=skip_s):
        try:
            bus.send(msg)
            sent += 1
        except can.CanError as exc:
            errors += 1
            log.debug("replay send failed: %s", exc)
    return ReplayStats(sent, errors)
