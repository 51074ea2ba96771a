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
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
from can.io.logger import MESSAGE_WRITERS
from can.io.player import MESSAGE_READERS

from ..sample_set import SampleSet
from .ingest import IngestCore

log = logging.getLogger(__name__)


class LogError(ValueError):
    """A log file that cannot be read: the message names the file and what is wrong with it."""


#: The formats python-can both writes and reads back (``.txt`` is written only, for people to read).
LOG_SUFFIXES = tuple(s for s in sorted(MESSAGE_READERS) if s in MESSAGE_WRITERS)


def log_suffix(path: str | Path) -> str:
    """The log format of ``path`` (``.asc``, ``.blf``, …; ``.gz`` is python-can's compression of it)."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes.pop()
    return suffixes[-1] if suffixes else ""


def check_log_path(path: str | Path) -> None:
    """Raise :class:`LogError` unless ``path`` names a format python-can can write and read back."""
    fmt = log_suffix(path)
    if fmt not in LOG_SUFFIXES:
        raise LogError(
            f"{path}: unknown log format {fmt or '(no suffix)'!r}; use one of {', '.join(LOG_SUFFIXES)}"
        )


def ended_early(path: str | Path) -> str | None:
    """Why the file at ``path`` ended before its end, if its format says where the end is; else None.

    A BLF header states the file's size (python-can writes it on close); a Vector ASC log that opens a
    trigger block closes it with ``End TriggerBlock`` as its last line.
    """
    name = Path(path)
    if name.suffix.lower() == ".gz":  # compressed: the reader reports a cut stream itself
        return None
    fmt, size = log_suffix(name), name.stat().st_size
    if fmt == ".blf":
        from can.io.blf import FILE_HEADER_STRUCT

        with name.open("rb") as f:
            head = f.read(FILE_HEADER_STRUCT.size)
        if len(head) == FILE_HEADER_STRUCT.size and head[:4] == b"LOGG":
            declared = int(FILE_HEADER_STRUCT.unpack(head)[10])
            if declared > size:
                return f"the file ended early: {size} of the {declared} bytes its BLF header declares"
    elif fmt == ".asc":
        with name.open("rb") as f:
            opened = b"begin triggerblock" in f.read(4096).lower()
            f.seek(max(0, size - 256))
            tail = f.read()
        lines = tail.rstrip(b"\r\n").splitlines()
        if opened and not (lines and lines[-1].strip().lower() == b"end triggerblock"):
            return "the file ended early: no 'End TriggerBlock' line closes its trigger block"
    return None


def read_log(
    path: str | Path, strict: bool = False, early_end: Callable[[str], None] | None = None
) -> Iterator[can.Message]:
    """Messages of a log file (.blf, .asc, .csv, .log, …), in file order.

    Anything python-can's readers raise on a bad file (a corrupt BLF, a CSV that is not a python-can
    log, an unknown suffix, bytes that are not text) becomes one :class:`LogError` naming the file, the
    format and how far it got; so does a file that holds no frame at all. A missing file, and with
    ``strict`` a file that ended early (:func:`ended_early`), are a :class:`LogError` here, before any
    frame; without ``strict``, once its frames are read, ``early_end`` (default: a log warning) gets
    one line saying that the file ended early and how much was read.
    """
    name = Path(path)
    if not name.is_file():
        raise LogError(f"{name}: no such file")
    try:
        early = ended_early(name)
    except OSError as err:
        raise LogError(f"{name}: cannot be read: {err.strerror or err}") from None
    if early and strict:
        raise LogError(f"{name}: {early} (--strict: nothing replayed)")
    return _messages(name, early, early_end or log.warning)


def _messages(name: Path, early: str | None, early_end: Callable[[str], None]) -> Iterator[can.Message]:
    fmt = name.suffix.lower() or "(no suffix)"
    if fmt == MCAP_SUFFIX:  # a session the daemon recorded (docs/recording.md)
        yield from read_mcap(name)
        return
    n = 0
    t_first = t_last = 0.0
    try:
        with can.LogReader(str(name)) as reader:
            for msg in reader:
                if not isinstance(msg, can.Message):
                    raise LogError(f"{name}: not a CAN log ({fmt}): record {n + 1} is not a CAN frame")
                if n == 0:
                    t_first = msg.timestamp
                t_last = msg.timestamp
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
    if early:
        early_end(f"{name}: {early}; read {n} frames ({t_last - t_first:.2f} s of log) up to there")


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
