"""A lockstep replay of a committed CAN log through the whole daemon gives bit-identical results.

The log (``data/walk_20s.blf``: 20 s of simulated participant 2, seed 3, mode selections "sometimes",
written by ``firmware-sim record``) is replayed twice through :class:`Daemon` on a virtual clock
(docs/method.md §7): untrained, and from the shipped paper-montage model. Every tick's decision, the
deployed net's probabilities, the GVF predictions and, at the end, every checkpoint array go into one
SHA-256; a fresh pipeline then restores those arrays and runs the last second again with its labels, and
its outputs and arrays go in too. So the learner, the GVFs, the int8 builds and their requantization
cadence, and the checkpoint round trip are all pinned: a change of any bit of behaviour changes the
digest. The committed value was computed on the code before the tick was split into stages.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_daemon.canbus.ingest import IngestCore
from exo_daemon.canbus.replay import lockstep, read_log
from exo_daemon.config import Config, default_config
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.run import LockstepIngest
from exo_daemon.daemon.service import Daemon
from exo_daemon.model import PAPER_MODEL
from exo_daemon.pipeline import Pipeline
from exo_daemon.runtime import flushed_denormals, single_threaded_math
from exo_daemon.sample_set import SampleSet

LOG = Path(__file__).parent / "data" / "walk_20s.blf"
# (start, gate) -> digest. The "reference" gate is the one the digests were first computed with, on the
# code before the tick was split into stages (threshold 0.6, 5 ticks, switching when due): it pins the
# restructuring bit for bit. "packaged" is today's default gate (docs/method.md §7), which switches at a
# foot contact and so publishes other decisions from the model.
REFERENCE_GATE = {"confidence_threshold": 0.6, "switch_ticks": 5, "at_contact": False}
DIGESTS = {
    ("untrained", "reference"): "fa18dc593b2be1122a208909bab46def0610f902e7be7fff1585414a5f071ca5",
    (PAPER_MODEL, "reference"): "64c11e831e53dcc0e1d091160306ab2c948ab52517f7a5895c5ba684df19276c",
    ("untrained", "packaged"): "fa18dc593b2be1122a208909bab46def0610f902e7be7fff1585414a5f071ca5",
    (PAPER_MODEL, "packaged"): "d760f3abb85828c3985af70379046bf04c7be74d51a29fec72568b9418922d2b",
}
RERUN_TICKS = 33  # the last second, replayed by a pipeline restored from the final arrays


def _add_arrays(h: Any, arrays: dict[str, np.ndarray]) -> None:
    for key in sorted(arrays):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}|{a.dtype.str}|{a.shape}".encode())
        h.update(a.tobytes())


@flushed_denormals()
def _replay_digest(init: str, gate: str) -> tuple[str, dict[str, int]]:
    single_threaded_math()
    base = default_config()
    decision = dataclasses.replace(base.decision, **REFERENCE_GATE) if gate == "reference" else base.decision
    config: Config = dataclasses.replace(
        base, policy=dataclasses.replace(base.policy, init=init), decision=decision
    )
    ingest = LockstepIngest(lockstep(read_log(LOG), IngestCore(config), config.loop.rate_hz))
    clock = VirtualClock()
    daemon = Daemon(config, ingest, None, clock)
    daemon.restore()
    h = hashlib.sha256()
    samples: list[SampleSet] = []
    k = 0
    while True:
        try:
            d = daemon.tick(k, clock.now())
        except StopIteration:
            break
        h.update(f"{k}|{d.mode}|{d.source}|{d.confidence!r}|{','.join(d.faults)}".encode())
        r = daemon.last_result
        assert r is not None
        h.update(r.probs.tobytes() + r.predictions.tobytes() + r.state.tobytes())
        assert daemon.last_sample is not None
        samples.append(daemon.last_sample)
        k += 1
        clock.advance(1.0 / config.loop.rate_hz)
    pipe = daemon.pipeline
    counts = {"ticks": k, "updates": pipe.learner_updates(), "builds": pipe.model_version()}
    arrays = pipe.state_arrays()
    _add_arrays(h, arrays)
    # the checkpoint round trip: a fresh pipeline from those arrays goes on as the daemon's would
    again = Pipeline(config)
    again.load_state_arrays(arrays)
    for s in samples[-RERUN_TICKS:]:
        label = s.mode_selection
        r = again.step(s, label if label is not None and 0 <= label < len(config.terrains) else None)
        h.update(r.probs.tobytes() + r.predictions.tobytes())
    _add_arrays(h, again.state_arrays())
    return h.hexdigest(), counts


@pytest.mark.parametrize("gate", ["reference", "packaged"])
@pytest.mark.parametrize("init", ["untrained", PAPER_MODEL])
def test_a_lockstep_replay_of_a_committed_log_is_bit_identical(init: str, gate: str) -> None:
    digest, counts = _replay_digest("" if init == "untrained" else init, gate)
    # the run exercises what the digest is meant to pin: labelled ticks, Adam steps and int8 rebuilds
    assert counts["ticks"] == 660 and counts["updates"] > 0 and counts["builds"] > 0, counts
    assert digest == DIGESTS[init, gate], f"{init}, {gate} gate: {digest} ({counts})"
