"""The daemon service end to end in lockstep: simulated nodes → CAN frames → ingest → pipeline →
decision → outputs, on a virtual clock: safety in the same tick, learning, checkpoints."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from exo_daemon.canbus.ingest import IngestCore
from exo_daemon.canbus.replay import lockstep
from exo_daemon.config import Config, config_from_dict
from exo_daemon.daemon.checkpoint import CheckpointStore
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.run import LockstepIngest
from exo_daemon.daemon.service import Daemon
from exo_daemon.sample_set import SampleSet
from firmware_sim.session import sim_session

SMALL = {
    "skc": {"prototypes": 400, "active": [40, 12, 4]},
    "learner": {"requantize_every": 25},
    "safety": {"min_learner_updates": 50},
    "checkpoint": {"interval_s": 2.0},
}


def small_config(**over: object) -> Config:
    return config_from_dict({**SMALL, **over})


def frames(config: Config, seconds: float, faults: tuple[str, ...] = ()) -> Iterator[can.Message]:
    session = sim_session("default", 0, faults=faults, config=config, duration_s=seconds)
    return itertools.chain.from_iterable(msgs for _, msgs in session)


def daemon_on(
    config: Config, seconds: float, faults: tuple[str, ...] = (), store: CheckpointStore | None = None
) -> tuple[Daemon, VirtualClock]:
    core = IngestCore(config)
    clock = VirtualClock()
    ingest = LockstepIngest(lockstep(frames(config, seconds, faults), core, config.loop.rate_hz))
    return Daemon(config, ingest, None, clock, store=store), clock


def run_all(d: Daemon, clock: VirtualClock, limit: int = 100_000) -> list:
    out = []
    for k in range(limit):
        try:
            out.append(d.tick(k, clock.now()))
        except StopIteration:
            break
        clock.advance(1 / 33.0)
    return out


def test_learns_from_the_users_selections_and_swaps_the_int8_net_between_ticks() -> None:
    d, clock = daemon_on(small_config(), 12.0)
    decisions = run_all(d, clock)
    members = [d.pipeline.policies[k] for k in d.pipeline.members[d.pipeline.deployed]]
    assert len(decisions) >= 390 and d.counters.labels_used > 300
    assert d.pipeline.learner_updates() > 300  # one ensemble member learns on each labelled tick
    assert all(u.version == u.learner.updates // 25 > 0 for u in members)
    assert d.counters.tick_errors == 0
    # while the model is untrained the user's selection drives the mode; afterwards the policy may
    assert decisions[40].source == "manual" and "MODEL_UNTRAINED" in decisions[40].faults
    assert "MODEL_UNTRAINED" not in decisions[-1].faults


@pytest.mark.parametrize(
    ("fault", "code"),
    [
        ("dead:node=EMG_L,start=6", "CHANNEL_STALE"),
        ("nan:signal=knee_l,start=6", "VALUE_NAN"),
        ("range:signal=insole_r_heel_lat,start=6", "VALUE_OUT_OF_RANGE"),
    ],
)
def test_a_fault_publishes_the_safe_mode_in_the_same_tick_and_the_loop_goes_on(fault: str, code: str) -> None:
    config = small_config()
    d, clock = daemon_on(config, 9.0, faults=(fault,))
    decisions = run_all(d, clock)
    first = next(i for i, x in enumerate(decisions) if code in x.faults)
    assert decisions[first].safe and decisions[first].terrain == config.terrains[0]
    assert 6.0 * 33 - 2 <= first <= 6.0 * 33 + 6  # within a few ticks of the injection time (max_age 0.1 s)
    assert all(x.safe for x in decisions[first:])  # it stays safe while the fault lasts
    assert len(decisions) >= 290  # the loop ran to the end of the recording


def test_checkpoints_restore_learned_state_and_a_corrupted_one_falls_back(tmp_path: Path) -> None:
    config = small_config()
    store = CheckpointStore(tmp_path, keep=2)
    d, clock = daemon_on(config, 8.0, store=store)
    d.start()
    run_all(d, clock)
    d.close()  # final checkpoint, after the periodic ones
    updates = d.pipeline.learner_updates()
    assert len(store.checkpoints()) == 2 and d.writer is not None and d.writer.saved >= 2

    d2, _ = daemon_on(config, 1.0, store=CheckpointStore(tmp_path, keep=2))
    assert d2.restore() == "restored"
    assert d2.pipeline.learner_updates() == updates
    assert (d2.pipeline.gvfs.groups[0].w == d.pipeline.gvfs.groups[0].w).all()

    newest = store.checkpoints()[0]  # newest first
    data = bytearray(newest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    newest.write_bytes(bytes(data))
    d3, _ = daemon_on(config, 1.0, store=CheckpointStore(tmp_path, keep=2))
    assert d3.restore() == "fell_back_to_previous" and not d3.restore_failed
    assert 0 < d3.pipeline.learner_updates() <= updates

    for p in store.checkpoints():
        p.write_bytes(b"garbage")
    d4, clock4 = daemon_on(config, 1.0, store=CheckpointStore(tmp_path, keep=2))
    assert d4.restore() == "fresh_start" and d4.restore_failed
    assert "CHECKPOINT_RESTORE_FAILED" in d4.tick(0, clock4.now()).faults


def test_a_checkpoint_of_another_model_config_is_not_loaded(tmp_path: Path) -> None:
    store = CheckpointStore(tmp_path, keep=2)
    d, clock = daemon_on(small_config(), 3.0, store=store)
    run_all(d, clock)
    d.close()
    other = small_config(skc={"prototypes": 400, "active": [40, 12, 4], "seed": 9})
    d2, _ = daemon_on(other, 1.0, store=CheckpointStore(tmp_path, keep=2))
    assert d2.restore() == "fresh_start" and d2.restore_failed
    assert d2.pipeline.learner_updates() == 0


class _DrainingIngest(LockstepIngest):
    """Recorded sample sets; ``drain`` records when the loop called it, and fails when told to."""

    def __init__(self, sets: Iterator[SampleSet], clock: VirtualClock, fail: bool = False) -> None:
        super().__init__(sets)
        self.clock, self.fail = clock, fail
        self.drained: list[float] = []

    def drain(self) -> None:
        self.drained.append(self.clock.now())
        if self.fail:
            raise RuntimeError("drain broke")


@pytest.mark.parametrize("fail", [False, True])
def test_the_loop_drains_the_ingest_before_each_deadline_and_survives_a_failing_drain(fail: bool) -> None:
    config = small_config(loop={"prepare_s": 0.003})
    clock = VirtualClock()
    sets = lockstep(frames(config, 5.0), IngestCore(config), config.loop.rate_hz)
    ingest = _DrainingIngest(sets, clock, fail)
    d = Daemon(config, ingest, None, clock)
    d.start()
    d.run(n_ticks=6)
    period = 1 / config.loop.rate_hz
    assert len(ingest.drained) == 6 and d.counters.ticks == 6
    t0 = ingest.drained[0]
    for k in range(1, 6):
        assert ingest.drained[k] == pytest.approx(t0 + k * period - 0.003)
    assert d.counters.tick_errors == (6 if fail else 0)


@pytest.mark.parametrize(
    ("warm_up", "passes", "fail"),
    [(True, 1, False), (True, 2, False), (True, 3, False), (True, 2, True), (False, 2, False)],
)
def test_the_loop_warms_the_pipeline_before_each_tick_unless_told_not_to(
    warm_up: bool, passes: int, fail: bool
) -> None:
    """``loop.warm_up``: :meth:`Pipeline.warm`, then :meth:`Decider.warm`, ``loop.warm_up_passes`` times
    in the prepare step before every tick; a failing warm-up is a counted tick error (one a tick: the
    passes stop), never the end of the loop."""
    config = small_config(loop={"warm_up": warm_up, "warm_up_passes": passes})
    clock = VirtualClock()
    sets = lockstep(frames(config, 5.0), IngestCore(config), config.loop.rate_hz)
    d = Daemon(config, LockstepIngest(sets), None, clock)  # an ingest without drain()
    warmed: list[int] = []

    def warm() -> None:
        warmed.append(d.counters.ticks)
        if fail:
            raise RuntimeError("warm-up broke")

    decider_warm, checks_warmed = d.decider.warm, []

    def warm_checks() -> None:
        checks_warmed.append(d.counters.ticks)
        decider_warm()

    d.pipeline.warm = warm  # type: ignore[method-assign]
    d.decider.warm = warm_checks  # type: ignore[method-assign]
    d.start()
    d.run(n_ticks=6)
    assert d.counters.ticks == 6
    each = [k for k in range(6) for _ in range(1 if fail else passes)]  # before tick k, k ticks are done
    assert warmed == (each if warm_up else [])
    assert checks_warmed == ([] if fail or not warm_up else each)
    assert d.counters.tick_errors == (6 if fail else 0)
