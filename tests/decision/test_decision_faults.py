"""Every fault code: it fires in the same tick, the safe mode is published, and it clears only after its
recovery time (docs/method.md §8)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from decision_helpers import DT, TRAINED, make_config, result, run, sample

from exo_daemon.config import FAULT_CODES
from exo_daemon.decision import Decider, LoopFacts, RateCounter, build_checks
from exo_daemon.pipeline import TickResult

NAN, INF = math.nan, math.inf
GOOD = result(1, 0.9)


@dataclass
class Fault:
    """One faulty tick: changes to a healthy sample set, the policy output and the loop facts."""

    changes: dict[str, Any] = field(default_factory=dict)
    r: TickResult | None = GOOD
    facts: LoopFacts = TRAINED
    also: tuple[str, ...] = ()  # codes that rightly fire together with the one under test


CASES: dict[str, list[Fault]] = {
    "CHANNEL_MISSING": [
        Fault({"values": np.array([1.0, NAN, 1.0]), "age_s": np.array([0.0, INF, 0.0])}),
        Fault({"values": np.array([1.0, 2.0]), "age_s": np.zeros(2)}),  # a channel short
    ],
    "CHANNEL_STALE": [
        Fault({"age_s": np.array([0.5, 0.0, 0.0])}),
        Fault({"age_s": np.array([0.0, NAN, 0.0])}),
    ],
    "VALUE_NAN": [
        Fault({"values": np.array([NAN, 1.0, 1.0])}),
        Fault({"values": np.array([1.0, -INF, 1.0])}),
    ],
    "VALUE_OUT_OF_RANGE": [
        Fault({"values": np.array([1.0, 400.5, 1.0])}),
        Fault({"values": np.array([1.0, 1.0, -10.5])}),
        Fault({"health": {"out_of_range": 1}}),
    ],
    "CAN_BUS_OFF": [
        Fault({"health": {"bus_state": "bus_off"}}),
        Fault({"health": {"bus_state": "down"}}),
        Fault({"health": {"bus_state": "no-such-state"}}),  # unknown: fail closed
    ],
    "CAN_BUS_ERROR": [Fault({"health": {"error_frames": 4}}), Fault({"health": {"bus_state": "passive"}})],
    "CAN_COUNTER_ERRORS": [
        Fault({"health": {"counter_gaps": 4}}),
        Fault({"health": {"duplicates": 2, "counter_gaps": 2}}),
    ],
    "CAN_FRAME_ERRORS": [Fault({"health": {"checksum_errors": 1}}), Fault({"health": {"decode_errors": 1}})],
    "CAN_RX_OVERRUN": [Fault({"health": {"dropped_rx": 1}})],
    "CAN_NODE_RESET": [Fault({"health": {"node_resets": 1}})],
    "DEADLINE_MISSES": [Fault(facts=LoopFacts(deadline_misses_in_row=3, learner_updates=10_000))],
    "MODEL_UNTRAINED": [Fault(facts=LoopFacts(learner_updates=499)), Fault(r=result(1, 0.9, version=0))],
    "CHECKPOINT_RESTORE_FAILED": [
        Fault(facts=LoopFacts(checkpoint_restore_failed=True, learner_updates=10), also=("MODEL_UNTRAINED",))
    ],
    "POLICY_OUTPUT_INVALID": [
        Fault(r=None),
        Fault(r=result(1, 0.9, n=4)),  # wrong number of terrains
        Fault(r=TickResult(0, np.zeros(3), np.zeros(3), np.full(3, np.nan, np.float32), 1, math.nan, 1)),
        Fault(r=TickResult(0, np.zeros(3), np.zeros(3), np.ones(3, np.float32) / 3, 7, 0.9, 1)),
    ],
    "MANUAL_SELECTION_INVALID": [
        Fault({"mode_selection": 3, "mode_selection_age_s": 0.0}),
        Fault({"mode_selection": -1, "mode_selection_age_s": 0.05}),
    ],
}


def test_every_fault_code_has_a_check_and_a_case() -> None:
    assert tuple(c.code for c in build_checks(make_config())) == FAULT_CODES
    assert set(CASES) == set(FAULT_CODES)


def _policy_mode(decider: Decider, ticks: int = 8) -> int:
    """Healthy ticks until the policy has switched to stairs_up (index 1, not the safe mode)."""
    for k in range(ticks):
        d = run(decider, k, GOOD)
        assert d.faults == ()
    assert d.mode == 1 and d.source == "policy"
    return ticks


@pytest.mark.parametrize(
    ("code", "case"), [(code, i) for code, cases in CASES.items() for i in range(len(cases))]
)
def test_fault_fires_same_tick_publishes_safe_mode_and_recovers_after_clear_time(
    code: str, case: int
) -> None:
    fault = CASES[code][case]
    decider = Decider(make_config())
    k = _policy_mode(decider)
    for _ in range(3):  # the fault persists for three ticks
        d = decider.decide(k * DT, sample(k, **fault.changes), fault.r, fault.facts)
        assert set(d.faults) == {code, *fault.also}, d.details
        assert (d.mode, d.terrain, d.source, d.safe) == (0, "even_ground", "safe", True)
        assert all(detail.split(":")[0] in d.faults for detail in d.details)
        k += 1
    last_fault_t = (k - 1) * DT
    while k * DT < last_fault_t + 1.0:  # clear, but not yet for recovery_s = 1.0
        d = run(decider, k, GOOD)
        assert code in d.faults and d.mode == 0, f"recovered too early at {k * DT - last_fault_t} s"
        k += 1
    d = run(decider, k, GOOD)
    assert d.faults == () and d.source == "policy" and not d.safe


def test_first_faulty_tick_reports_the_switch_to_safe_mode() -> None:
    decider = Decider(make_config())
    k = _policy_mode(decider)
    d = run(decider, k, GOOD, health={"bus_state": "bus_off"})
    assert d.switched and d.mode == 0
    assert not run(decider, k + 1, GOOD, health={"bus_state": "bus_off"}).switched


def test_per_fault_recovery_time_overrides_the_default() -> None:
    config = make_config(safety={"recovery": [{"code": "CAN_NODE_RESET", "recovery_s": 3.0}]})
    decider = Decider(config)
    run(decider, 0, GOOD, health={"node_resets": 1})
    times = [k * DT for k in range(1, 40) if "CAN_NODE_RESET" in run(decider, k, GOOD).faults]
    assert times[-1] == 3.0 - DT  # clear at t = 3.0 exactly
    bus = Decider(config)
    run(bus, 0, GOOD, health={"error_frames": 9})
    assert [k for k in range(1, 20) if run(bus, k, GOOD).faults][-1] * DT == 1.0 - DT


def test_a_disabled_check_does_not_fire() -> None:
    decider = Decider(make_config(safety={"disabled": ["CAN_BUS_OFF"]}))
    assert run(decider, 0, GOOD, health={"bus_state": "bus_off"}).faults == ()


def test_fault_that_recurs_while_latched_restarts_its_clear_time() -> None:
    decider = Decider(make_config())
    run(decider, 0, GOOD, health={"node_resets": 1})
    run(decider, 6, GOOD, health={"node_resets": 1})  # t = 0.75, still latched from t = 0
    assert "CAN_NODE_RESET" in run(decider, 13, GOOD).faults  # 0.875 s after the recurrence
    assert run(decider, 14, GOOD).faults == ()


def test_stuck_channel_is_stale_after_stuck_s_only() -> None:
    decider = Decider(make_config(safety={"stuck_s": 1.0}))
    stuck_at = []
    for k in range(20):
        values = np.array([100.0 + k, 50.0 + k, 33.0])  # the knee never changes
        d = run(decider, k, GOOD, values=values)
        if d.faults:
            stuck_at.append(k)
    assert stuck_at[0] * DT == 1.0 + DT  # unchanged for more than 1.0 s
    assert (
        "stuck" in decider.monitor.details["CHANNEL_STALE"]
        and "knee" in decider.monitor.details["CHANNEL_STALE"]
    )


def test_stuck_check_uses_ingests_unchanged_time_when_given() -> None:
    decider = Decider(make_config(safety={"stuck_s": 1.0}))
    assert run(decider, 0, GOOD, unchanged_s=np.array([0.0, 0.0, 0.9])).faults == ()
    assert run(decider, 1, GOOD, unchanged_s=np.array([0.0, 1.2, 0.0])).faults == ("CHANNEL_STALE",)


def test_stuck_check_off_when_stuck_s_is_zero() -> None:
    decider = Decider(make_config(safety={"stuck_s": 0.0}))
    assert all(not run(decider, k, GOOD, values=np.array([1.0, 1.0, 1.0])).faults for k in range(40))


def test_rate_checks_count_over_the_window() -> None:
    decider = Decider(make_config())  # max_counter_errors 3 per 1.0 s
    for k in (0, 2, 4):
        assert not run(decider, k, GOOD, health={"counter_gaps": 1}).faults
    assert run(decider, 6, GOOD, health={"counter_gaps": 1}).faults == ("CAN_COUNTER_ERRORS",)  # 4 in 1 s
    later = Decider(make_config())
    for k in (0, 2, 4, 8):  # at t = 1.0 the gap of t = 0 has left the window: 3 in 1 s
        assert not run(later, k, GOOD, health={"counter_gaps": 1}).faults
    quiet = Decider(make_config())
    for k in range(0, 80, 8):  # one gap a second never exceeds 3 a second
        assert not run(quiet, k, GOOD, health={"counter_gaps": 1}).faults


def test_rate_counter_window_edges() -> None:
    rc = RateCounter(window_s=1.0, max_count=2)
    assert not rc.add(0.0, 2)
    assert rc.add(0.5, 1)
    assert not rc.add(0.6, 0) and rc.total == 3  # over the limit, but no new event: does not fire
    assert not rc.add(1.0, 0) and rc.total == 1  # the events of t = 0 left the window at t = 1
    assert not rc.add(1.4, -5) and rc.total == 1  # a negative count is not an event


def test_two_missed_deadlines_are_no_fault_three_are() -> None:
    decider = Decider(make_config())
    assert run(decider, 0, GOOD, LoopFacts(deadline_misses_in_row=2, learner_updates=10_000)).faults == ()
    assert run(decider, 1, GOOD, LoopFacts(deadline_misses_in_row=3, learner_updates=10_000)).faults


def test_restore_failure_clears_once_the_fresh_model_is_retrained() -> None:
    decider = Decider(make_config())
    assert run(decider, 0, GOOD, LoopFacts(checkpoint_restore_failed=True, learner_updates=499)).faults
    d = run(decider, 9, GOOD, LoopFacts(checkpoint_restore_failed=True, learner_updates=500))
    assert d.faults == ()


def test_never_received_channel_is_missing_not_nan() -> None:
    decider = Decider(make_config())
    d = run(decider, 0, GOOD, values=np.array([1.0, NAN, 1.0]), age_s=np.array([0.0, INF, 0.0]))
    assert d.faults == ("CHANNEL_MISSING",)
    assert "insole" in d.details[0]


def test_garbage_input_is_a_fault_not_a_crash() -> None:
    decider = Decider(make_config())
    d = run(decider, 0, GOOD, values=np.array(["a", "b", "c"]))
    assert d.safe and d.faults
    assert any("check failed on bad input" in x for x in d.details)
    assert math.isnan(run(decider, 1, None).confidence)


def test_non_finite_tick_time_is_refused() -> None:
    with pytest.raises(ValueError, match="tick_time"):
        Decider(make_config()).decide(math.nan, sample(0), GOOD, TRAINED)


@pytest.mark.parametrize(
    ("code", "case"), [(code, i) for code, cases in CASES.items() for i in range(len(cases))]
)
def test_warm_between_ticks_changes_no_decision_and_no_fault_state(code: str, case: int) -> None:
    """:meth:`Decider.warm` (the loop's cache warm-up, docs/method.md §9) before every tick of a run
    with each fault, and a stuck channel, gives every decision and the monitor's state as without it."""
    fault = CASES[code][case]
    warmed, plain = Decider(make_config()), Decider(make_config())
    warmed.warm()  # before the first tick: nothing to warm, and no error
    stuck = np.array([5.0, 5.0, 5.0])
    for k in range(60):
        r, facts, changes = GOOD, TRAINED, {}
        if 8 <= k < 11 or k == 14:
            r, facts, changes = fault.r, fault.facts, fault.changes
        elif 20 <= k < 45:
            changes = {"values": stuck}  # unchanged for over stuck_s: CHANNEL_STALE
        a = warmed.decide(k * DT, sample(k, **changes), r, facts)
        b = plain.decide(k * DT, sample(k, **changes), r, facts)
        assert a == b, k
        warmed.warm()
        warmed.warm()  # the loop's second pass (loop.warm_up_passes)
    assert warmed.monitor.details == plain.monitor.details
    assert warmed.monitor._last_fired == plain.monitor._last_fired
    for cw, cp in zip(warmed.monitor.checks, plain.monitor.checks, strict=True):
        for counter in ("counter", "frames", "dropped"):
            if hasattr(cw, counter):
                rw, rp = getattr(cw, counter), getattr(cp, counter)
                assert (rw.total, list(rw._events)) == (rp.total, list(rp._events)), cw.code
    assert "CHANNEL_STALE" in plain.monitor.details
