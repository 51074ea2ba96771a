"""Lockstep replay of a session file through the whole daemon, checked against its recorded decisions.

Tick by tick, in file order: the frames the live ingest took in before the tick are fed to an
:class:`~exo_daemon.canbus.ingest.IngestCore`, which is then read at the tick's recorded time. What
the frames cannot tell is taken from the tick's records: the bus health (the interface's own state and
its receive-queue drops), the user's selection (it may have come over Zenoh), the deadline misses in a
row and whether learning was skipped for lack of time. With the model and config the session started
from (its metadata), every decision comes out bit for bit (docs/recording.md). A session that did not
start from the model alone (a checkpoint, a warm-up, a later part of a rotated session) or lost ticks
is replayed all the same, and the summary says why it is not expected to match.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from exo_daemon.config import Config
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.service import Daemon
from exo_daemon.sample_set import SampleSet

from .ticks import RecordedTick, recorded_ticks

EXACT_STARTS = ("initial_model", "fresh_start")


class _ReplayDaemon(Daemon):
    """The daemon whose learning is skipped exactly where the recorded run skipped it."""

    skip = False

    def _remaining(self) -> float:
        return 0.0 if self.skip else math.inf


class _Ingest:
    sample: SampleSet | None = None

    def snapshot(self, t: float | None = None) -> SampleSet:
        assert self.sample is not None
        return self.sample

    def close(self) -> None:
        pass


def _same(d: Any, r: Any, rt: RecordedTick) -> bool:
    """The decision and the deployed net's probabilities, as recorded (JSON keeps a float exactly)."""
    mode, faults = rt.mode, rt.faults
    conf = None if math.isnan(d.confidence) else d.confidence
    if (r is None) != (rt.probs is None):
        return False
    if (
        r is not None
        and rt.probs is not None
        and [float(p) for p in r.probs] != list(rt.probs["probs"].values())
    ):
        return False
    return bool(
        d.mode == mode["mode"]
        and d.source == mode["source"]
        and conf == mode["confidence"]
        and d.switched == mode["switched"]
        and list(d.faults) == faults["faults"]
    )


def replay_session(path: str, config: Config, metadata: dict[str, str]) -> dict[str, Any]:
    """Replay ``path`` in lockstep with ``config``; the summary says how many decisions matched."""
    ingest = _Ingest()
    daemon = _ReplayDaemon(config, ingest, None, VirtualClock())
    daemon.restore()  # the model of policy.init, as the live daemon started without a checkpoint
    matched = ticks = gaps = 0
    first_mismatch: int | None = None
    expected = -1
    for k, rt in enumerate(recorded_ticks(path, config)):
        gaps += int(expected >= 0 and rt.index != expected)
        expected = rt.index + 1
        ingest.sample = rt.sample
        daemon.misses_in_row, daemon.skip = rt.misses_in_row, rt.learn_skipped
        d = daemon.tick(k, rt.t)
        ticks += 1
        if _same(d, daemon.last_result, rt):
            matched += 1
        elif first_mismatch is None:
            first_mismatch = rt.index
    caveats = []
    if metadata.get("start", "") not in EXACT_STARTS:
        caveats.append(
            f"the session started from {metadata.get('start', 'an unknown state')!r}, not the model alone"
        )
    if metadata.get("part", "0") != "0":
        caveats.append(f"part {metadata['part']} of a rotated session starts mid-session")
    if gaps:
        caveats.append(f"{gaps} gap(s) where the recorder dropped ticks")
    return {
        "ticks": ticks,
        "decisions_matched": matched,
        "first_mismatch_tick": first_mismatch,
        "exact": matched == ticks and ticks > 0,
        "not_expected_to_match": caveats,
        "mode_switches": daemon.counters.mode_switches,
        "learner_updates": daemon.pipeline.learner_updates(),
        "faults": dict(daemon.counters.faults_seen),
    }


def replay_file(path: str, config: Config | None = None, init: str | None = None) -> dict[str, Any]:
    """:func:`replay_session` with the session's own config unless ``config`` is given, and its model
    (``policy.init``) unless ``init`` is."""
    from .reader import RecordingError, read_metadata

    metadata = read_metadata(path)
    if config is None:
        from .reader import Session

        config = Session(Path(path), metadata).config()
    if not metadata:
        raise RecordingError(f"{path}: no exo-daemon metadata (not a session file)")
    if init is not None:
        config = dataclasses.replace(config, policy=dataclasses.replace(config.policy, init=init))
    return replay_session(path, config, metadata)
