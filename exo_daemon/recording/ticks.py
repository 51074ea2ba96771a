"""A session's ticks rebuilt from its recorded frames, as the live ingest saw them (docs/recording.md).

Tick by tick, in file order: the frames the live ingest took in before the tick are fed to an
:class:`~exo_daemon.canbus.ingest.IngestCore`, which is then read at the tick's recorded time. What
the frames cannot tell is taken from the tick's records: the bus health (the interface's own state and
its receive-queue drops) and the user's selection (it may have come over Zenoh).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import can

from exo_daemon.canbus.ingest import IngestCore
from exo_daemon.config import Config
from exo_daemon.sample_set import BusHealth, SampleSet

from . import schemas as S
from .reader import read_messages


@dataclasses.dataclass(frozen=True, slots=True)
class RecordedTick:
    """One recorded tick: the sample set rebuilt from its frames, and what the live daemon did."""

    index: int
    t: float
    sample: SampleSet
    misses_in_row: int
    learn_skipped: bool
    mode: dict[str, Any]
    faults: dict[str, Any]
    probs: dict[str, Any] | None  # None: the live pipeline failed that tick


def recorded_ticks(path: str, config: Config) -> Iterator[RecordedTick]:
    """The session's ticks in order, each with its sample set rebuilt from the recorded frames."""
    core = IngestCore(config)
    pending: list[can.Message] = []
    last: dict[str, dict[str, Any]] = {}
    for topic, rec in read_messages(path):
        if topic == S.FRAMES:
            pending += S.frames_of(rec)
            continue
        if topic != S.TIMING:
            last[topic] = rec
            continue
        for msg in pending:
            core.feed(msg)
        pending.clear()
        s = core.snapshot(rec["t"])
        sel, age = last[S.SELECTION]["selection"], last[S.SELECTION]["age_s"]
        s = dataclasses.replace(
            s,
            health=BusHealth(**last[S.SAMPLES]["health"]),
            mode_selection=sel,
            mode_selection_age_s=math.inf if age is None else float(age),
        )
        probs = last.pop(S.PROBS, None)
        if probs is not None and probs["tick"] != rec["tick"]:
            probs = None
        yield RecordedTick(
            rec["tick"],
            rec["t"],
            s,
            rec["misses_in_row"],
            rec["learn_skipped"],
            last[S.MODE],
            last[S.FAULTS],
            probs,
        )
