"""``--dataset logs``: a recorded CAN log replayed through the daemon's own ingest, in lockstep.

The frames go through :class:`exo_daemon.canbus.ingest.IngestCore` (DBC decode, counters, CRC,
sample-and-hold) and :func:`exo_daemon.canbus.replay.lockstep` cuts ticks at the loop rate of log time,
so the pipeline sees exactly the sample sets the live daemon would. The tick's label is the user's
latest manual mode selection (MODE_SELECT frames), ``None`` before the first one.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

from exo_daemon.canbus.dbc import load_database, packaged_dbc_path
from exo_daemon.canbus.ingest import IngestCore
from exo_daemon.canbus.replay import lockstep, read_log
from exo_daemon.config import Config
from exo_daemon.datasets.errors import SourceError
from exo_daemon.sample_set import SampleSet


@dataclass(frozen=True, slots=True)
class LogTicks:
    """The sample sets of one log, materialized so the stream's length is known up front."""

    participant: str
    sample_sets: tuple[SampleSet, ...]

    @property
    def steps(self) -> int:
        return len(self.sample_sets)

    def __iter__(self) -> Iterator[tuple[SampleSet, int | None]]:
        for ss in self.sample_sets:
            yield ss, ss.mode_selection


def _database_path(config: Config) -> str:
    """``config.can.dbc``; a bare file name that is not a file here names a packaged DBC (hugadb_*.dbc)."""
    dbc = config.can.dbc
    if dbc and not Path(dbc).is_file() and Path(dbc).name == dbc:
        return str(packaged_dbc_path().parent / dbc)
    return dbc


def log_ticks(path: str | Path, pid: str, config: Config, max_steps: int | None = None) -> LogTicks:
    """Read ``path`` (any python-can log format) into ticks at ``config.loop.rate_hz``."""
    try:
        core = IngestCore(config, load_database(_database_path(config)))
        ticks = lockstep(read_log(path), core, config.loop.rate_hz)
        sets = tuple(islice(ticks, max_steps) if max_steps is not None else ticks)
    except (OSError, ValueError) as err:
        raise SourceError(f"CAN log {path}: {err}") from None
    if not sets:
        raise SourceError(f"CAN log {path}: no frames")
    return LogTicks(pid, sets)
