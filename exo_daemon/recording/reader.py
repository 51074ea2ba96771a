"""Reading a session file back, finished or not (docs/recording.md).

mcap's seeking reader needs the footer and summary a finished file ends with; a file whose writer was
killed has neither. :func:`read_messages` therefore reads in file order with mcap's stream reader (what
its non-seeking reader uses), which walks the records from the start, and stops at the first incomplete record: every chunk completed
before the kill is read, the one being built is lost. ``Session.truncated`` says it happened.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from mcap.records import Channel, Header, Message, Metadata
from mcap.stream_reader import StreamReader

from exo_daemon.config import Config, ConfigError, from_mapping

from . import schemas as S
from .schemas import PROFILE


class RecordingError(ValueError):
    """A session file that cannot be used: the message names the file and the problem."""


@dataclass(slots=True)
class Session:
    """A session file in memory: its metadata, its frames and its per-tick records by topic."""

    path: Path
    metadata: dict[str, str] = field(default_factory=dict)
    frames: list[can.Message] = field(default_factory=list)
    ticks: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    truncated: bool = False
    truncation: str = ""

    def topic(self, name: str) -> list[dict[str, Any]]:
        return self.ticks.get(name, [])

    def config(self) -> Config:
        """The config the session was recorded with (its metadata)."""
        try:
            return from_mapping(Config, json.loads(self.metadata["config"]))
        except KeyError:
            raise RecordingError(
                f"{self.path}: no config in its metadata (not an exo-daemon session)"
            ) from None
        except (ConfigError, ValueError) as err:
            raise RecordingError(f"{self.path}: the recorded config is not valid here: {err}") from None


def read_messages(path: str | Path, out: Session | None = None) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(topic, record)`` in file order; an unfinished file ends at its last completed chunk."""
    session = out if out is not None else Session(Path(path))
    try:
        stream = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as err:
        raise RecordingError(f"{path}: {err.strerror or err}") from None
    with stream:
        it = iter(StreamReader(stream).records)  # every record in file order, chunks opened
        channels: dict[int, str] = {}
        n = 0
        while True:
            try:
                rec = next(it)
            except StopIteration:
                return
            except Exception as err:  # an incomplete last record (a killed writer) or garbage
                if n == 0 and not channels:
                    raise RecordingError(
                        f"{path}: not an MCAP session file: {type(err).__name__}: {err}"
                    ) from None
                session.truncated = True
                session.truncation = f"{type(err).__name__}: {err}".strip()
                return
            if isinstance(rec, Header):
                continue
            if isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Metadata) and rec.name == PROFILE:
                session.metadata.update(rec.metadata)
            elif isinstance(rec, Message):
                n += 1
                yield channels[rec.channel_id], json.loads(rec.data)


def read_session(path: str | Path) -> Session:
    """The whole file (see :func:`read_messages`); RecordingError if it is not a session file."""
    session = Session(Path(path))
    for topic, record in read_messages(path, session):
        if topic == S.FRAMES:
            session.frames += S.frames_of(record)
        else:
            session.ticks.setdefault(topic, []).append(record)
    if not session.metadata:
        raise RecordingError(f"{path}: no exo-daemon metadata (not a session file)")
    return session


def read_metadata(path: str | Path) -> dict[str, str]:
    """The session's metadata (written before its first message; empty if there is none)."""
    session = Session(Path(path))
    for _ in read_messages(path, session):
        break
    return session.metadata
