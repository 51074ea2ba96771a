"""Where participants' recordings come from: ``synthetic`` (firmware_sim), ``hugadb``, ``logs`` (CAN),
``csv`` (researchers' own recordings, docs/datasets.md), ``mcap`` (the daemon's own, docs/recording.md).

A :class:`TickSource` yields one ``(SampleSet, label)`` per 33 Hz tick in recording order, the way ingest
hands ticks to the daemon's loop; the evaluation runs them in lockstep on a virtual clock.
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config
from exo_daemon.datasets.errors import SourceError as SourceError  # the readers' error, named here too
from exo_daemon.sample_set import SampleSet

DATASETS = ("synthetic", "hugadb", "logs", "csv", "mcap")
SYNTHETIC_PARTICIPANTS = tuple(f"{i:02d}" for i in range(1, 11))  # the paper's ten
DEFAULT_SCENARIO = "paper"  # ~15k ticks, all 7 terrains with transitions (firmware_sim/scenarios)
LOG_SUFFIXES = (".blf", ".asc", ".csv", ".log")


class TickSource(Protocol):
    @property
    def participant(self) -> str: ...

    @property
    def steps(self) -> int: ...

    def __iter__(self) -> Iterator[tuple[SampleSet, int | None]]: ...


@dataclass(frozen=True, slots=True)
class ArrayTicks:
    """A recording held as arrays: ``values[T, n]`` in montage units, ``labels[T]`` (−1 = none)."""

    participant: str
    values: NDArray[np.float64]
    labels: NDArray[np.int64]
    rate_hz: float

    @property
    def steps(self) -> int:
        return int(self.labels.shape[0])

    def __iter__(self) -> Iterator[tuple[SampleSet, int | None]]:
        for t in range(self.steps):
            y = int(self.labels[t])
            label = None if y < 0 else y
            yield SampleSet.from_values(t / self.rate_hz, self.values[t], label), label


def stream_labels(ticks: TickSource) -> NDArray[np.int64]:
    """A recording's labels, one per tick (−1 = none); an :class:`ArrayTicks` without streaming it."""
    if isinstance(ticks, ArrayTicks):
        return ticks.labels.copy()
    return np.array([(-1 if lab is None else lab) for _, lab in ticks], dtype=np.int64)


def _cut(
    values: NDArray[np.float64], labels: NDArray[np.int64], max_steps: int | None
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    return (values, labels) if max_steps is None else (values[:max_steps], labels[:max_steps])


def synthetic_ticks(
    pid: str, config: Config, scenario: str = DEFAULT_SCENARIO, max_steps: int | None = None
) -> ArrayTicks:
    """Participant ``pid`` (a number) of firmware_sim walking ``scenario``; every tick carries its label."""
    from firmware_sim.gait import simulate, values_by_name
    from firmware_sim.participant import participant
    from firmware_sim.scenario import load_scenario

    if not pid.isdigit():
        raise SourceError(f"synthetic participant ids are numbers (01, 02, ...); got {pid!r}")
    rate = config.loop.rate_hz
    values: list[NDArray[np.float64]] = []
    labels: list[int] = []
    for tick in simulate(load_scenario(scenario), participant(int(pid)), config.terrains, rate):
        if max_steps is not None and len(labels) >= max_steps:
            break
        values.append(values_by_name(tick, config.montage.names))
        labels.append(tick.terrain)
    return ArrayTicks(pid, np.array(values, dtype=np.float64), np.array(labels, dtype=np.int64), rate)


def hugadb_ticks(
    root: str | Path, pid: str, config: Config, montage: str, max_steps: int | None = None
) -> ArrayTicks:
    """A HuGaDB participant read directly from its ``various`` files, in the config's montage order."""
    from exo_daemon.datasets import hugadb

    try:
        rec = hugadb.load_participant(root, pid, montage, rate_hz=config.loop.rate_hz)  # type: ignore[arg-type]
    except hugadb.HugadbError as err:
        raise SourceError(str(err)) from None
    if rec.steps == 0:
        raise SourceError(f"HuGaDB participant {pid!r}: no recordings under {root}")
    names = config.montage.names
    missing = [n for n in names if n not in rec.signal_names]
    if missing:
        raise SourceError(f"HuGaDB montage {montage!r} lacks the config's signals {missing}")
    cols = [rec.signal_names.index(n) for n in names]
    index = {t: i for i, t in enumerate(config.terrains)}
    unknown = sorted(set(rec.terrains) - set(index))
    lut = np.array([index.get(t, -1) for t in rec.terrains], dtype=np.int64)
    if unknown and np.isin(lut[rec.labels], -1).any():
        raise SourceError(
            f"HuGaDB labels {unknown} are not among the config's terrains {list(config.terrains)}"
        )
    values, labels = _cut(rec.values[:, cols], lut[rec.labels], max_steps)
    return ArrayTicks(pid, values, labels, rec.rate_hz)


def csv_ticks(root: str | Path, pid: str, config: Config, max_steps: int | None = None) -> ArrayTicks:
    """A participant of a csv dataset folder (docs/datasets.md), its sessions resampled to the loop rate."""
    from exo_daemon.datasets import csv_recordings

    values, labels = csv_recordings.load_participant(root, pid, config)
    values, labels = _cut(values, labels, max_steps)
    return ArrayTicks(pid, values, labels, config.loop.rate_hz)


_ID_RE = re.compile(r"(?<!\d)(\d{2})(?!\d)")


def log_files(root: str | Path) -> dict[str, Path]:
    """CAN logs in ``root`` by participant id: the first two-digit number in the file name, else the stem."""
    out: dict[str, Path] = {}
    for p in sorted(Path(root).iterdir()):
        if p.suffix.lower() in LOG_SUFFIXES and p.is_file():
            m = _ID_RE.search(p.stem)
            pid = m.group(1) if m else p.stem
            if pid in out:
                raise SourceError(f"two CAN logs for participant {pid!r}: {out[pid].name} and {p.name}")
            out[pid] = p
    return out


def list_participants(dataset: str, data: str | Path) -> list[str]:
    """Every participant the dataset holds."""
    if dataset == "synthetic":
        return list(SYNTHETIC_PARTICIPANTS)
    if not Path(data).is_dir():
        raise SourceError(f"--data {data}: not a directory")
    if dataset == "hugadb":
        from exo_daemon.datasets import hugadb

        return hugadb.list_participants(data)
    if dataset == "logs":
        return list(log_files(data))
    if dataset == "csv":
        from exo_daemon.datasets import csv_recordings

        return csv_recordings.list_participants(data)
    if dataset == "mcap":
        from exo_daemon.datasets.mcap_sessions import session_files

        return list(session_files(data))
    raise SourceError(f"unknown dataset {dataset!r}; allowed: {', '.join(DATASETS)}")


def open_participant(
    dataset: str,
    data: str,
    pid: str,
    config: Config,
    max_steps: int | None = None,
    montage: str = "full",
    scenario: str = DEFAULT_SCENARIO,
) -> TickSource:
    """The tick stream of one participant."""
    if dataset == "synthetic":
        return synthetic_ticks(pid, config, scenario, max_steps)
    if dataset == "hugadb":
        return hugadb_ticks(data, pid, config, montage, max_steps)
    if dataset == "logs":
        from .replay import log_ticks

        files = log_files(data)
        if pid not in files:
            raise SourceError(f"no CAN log for participant {pid!r} in {data}")
        return log_ticks(files[pid], pid, config, max_steps)
    if dataset == "csv":
        return csv_ticks(data, pid, config, max_steps)
    if dataset == "mcap":  # the daemon's own recordings (docs/recording.md)
        from exo_daemon.datasets.mcap_sessions import session_files, session_ticks

        sessions = session_files(data)
        if pid not in sessions:
            raise SourceError(f"no recording of participant {pid!r} in {data}")
        return session_ticks(sessions[pid], pid, config, max_steps)
    raise SourceError(f"unknown dataset {dataset!r}; allowed: {', '.join(DATASETS)}")


def check_participants(requested: Sequence[str] | None, available: Sequence[str]) -> list[str]:
    """The participants to run: all available ones, or the requested ones (each must exist)."""
    if not requested:
        return list(available)
    missing = [p for p in requested if p not in available]
    if missing:
        raise SourceError(f"unknown participants {missing}; available: {', '.join(available)}")
    return list(requested)
