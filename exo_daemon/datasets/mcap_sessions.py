"""``--dataset mcap``: the daemon's own session recordings as a dataset (docs/recording.md).

Each tick's sample set is rebuilt from the recorded CAN frames through the daemon's ingest
(:func:`exo_daemon.recording.ticks.recorded_ticks`), exactly as the live loop saw it. The tick's label
is the user's selection under the rule the daemon learns by online: a selection counts while it is at
most :data:`~exo_daemon.sample_set.LABEL_MAX_AGE_S` old, else the tick is unlabelled.

Participants: a file's ``participant`` metadata (the demo writes it), else the folder it lies in below
``--data``, else its file name; a participant's files (sessions, rotated parts) run in name order.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import islice
from pathlib import Path

from exo_daemon.config import Config
from exo_daemon.sample_set import LABEL_MAX_AGE_S, SampleSet

from .errors import SourceError


@dataclass(frozen=True, slots=True)
class SessionTicks:
    """One participant's recorded ticks with their labels (None: no fresh selection)."""

    participant: str
    sample_sets: tuple[SampleSet, ...]
    labels: tuple[int | None, ...]

    @property
    def steps(self) -> int:
        return len(self.sample_sets)

    def __iter__(self) -> Iterator[tuple[SampleSet, int | None]]:
        yield from zip(self.sample_sets, self.labels, strict=True)


def session_files(root: str | Path) -> dict[str, list[Path]]:
    """The ``.mcap`` files under ``root`` by participant (see the module docstring)."""
    from exo_daemon.recording.reader import RecordingError, read_metadata

    base = Path(root)
    out: dict[str, list[Path]] = {}
    for p in sorted(base.rglob("*.mcap")):
        try:
            meta = read_metadata(p)
        except RecordingError as err:
            raise SourceError(str(err)) from None
        pid = meta.get("participant") or (p.parent.name if p.parent != base else p.stem)
        out.setdefault(pid, []).append(p)
    return out


def fresh_label(sample: SampleSet) -> int | None:
    """The selection as the daemon learns from it online (``Daemon._learn``): fresh enough, or none."""
    if sample.mode_selection is None or sample.mode_selection_age_s > LABEL_MAX_AGE_S:
        return None
    return sample.mode_selection


def session_ticks(files: list[Path], pid: str, config: Config, max_steps: int | None = None) -> SessionTicks:
    """``pid``'s recorded ticks from ``files``, in order, at most ``max_steps``."""
    from exo_daemon.recording.reader import RecordingError
    from exo_daemon.recording.ticks import recorded_ticks

    def sets() -> Iterator[SampleSet]:
        for f in files:
            for rt in recorded_ticks(str(f), config):
                yield rt.sample

    try:
        samples = tuple(islice(sets(), max_steps) if max_steps is not None else sets())
    except (RecordingError, KeyError, ValueError) as err:
        raise SourceError(f"recording of participant {pid!r}: {err}") from None
    if not samples:
        raise SourceError(f"participant {pid!r}: no recorded ticks in {', '.join(map(str, files))}")
    labels = tuple(fresh_label(s) for s in samples)
    bad = sorted({y for y in labels if y is not None and not 0 <= y < len(config.terrains)})
    if bad:
        raise SourceError(f"participant {pid!r}: selections {bad} are not among the config's terrains")
    return SessionTicks(pid, samples, labels)
