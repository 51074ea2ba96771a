"""The confidence gate: n consecutive confident ticks, minimum dwell, no chattering; manual override and
its hold; manual selections versus safety."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
from decision_helpers import DT, TRAINED, make_config, result, run, sample

from exo_daemon.config import DecisionConfig
from exo_daemon.decision import ConfidenceGate, Decider, LoopFacts


def gate(switch_ticks: int = 3, min_dwell_s: float = 0.0, **kw: float) -> ConfidenceGate:
    cfg = replace(
        DecisionConfig(), confidence_threshold=0.6, switch_ticks=switch_ticks, min_dwell_s=min_dwell_s
    )
    return ConfidenceGate(replace(cfg, **kw), n_terrains=3, initial_mode=0)


def test_switches_on_the_nth_consecutive_confident_tick() -> None:
    decider = Decider(make_config())  # switch_ticks 5
    modes = [run(decider, k, result(2, 0.8)) for k in range(6)]
    assert [d.mode for d in modes] == [0, 0, 0, 0, 2, 2]
    assert [d.switched for d in modes] == [False, False, False, False, True, False]
    assert modes[4].source == "policy" and math.isclose(modes[4].confidence, 0.8, rel_tol=1e-6)


def test_unconfident_tick_restarts_the_count() -> None:
    g = gate()
    votes = [(1, 0.9), (1, 0.9), (1, 0.59), (1, 0.9), (1, 0.9)]
    assert [g.update(k * DT, v)[0] for k, v in enumerate(votes)] == [0, 0, 0, 0, 0]
    assert g.update(5 * DT, (1, 0.6)) == (1, "policy")  # threshold inclusive


def test_confident_in_the_current_mode_restarts_the_count() -> None:
    g = gate()
    for k, v in enumerate([(1, 0.9), (1, 0.9), (0, 0.9), (1, 0.9), (1, 0.9)]):
        assert g.update(k * DT, v)[0] == 0


def test_no_usable_vote_restarts_the_count() -> None:
    g = gate()
    for k, v in enumerate([(1, 0.9), (1, 0.9), None, (1, 0.9), (1, 0.9)]):
        assert g.update(k * DT, v)[0] == 0


def test_alternating_confident_candidates_never_switch() -> None:
    g = gate(switch_ticks=2)
    modes = {g.update(k * DT, (1 + k % 2, 0.99))[0] for k in range(200)}
    assert modes == {0}


def test_minimum_dwell_delays_the_next_switch() -> None:
    g = gate(switch_ticks=2, min_dwell_s=0.5)
    assert [g.update(k * DT, (1, 0.9))[0] for k in range(2)] == [0, 1]  # switched at t = 0.125
    # a complete run for terrain 2 at t = 0.375 waits for the dwell, then switches at t = 0.625
    modes = [g.update(k * DT, (2, 0.9))[0] for k in range(2, 7)]  # t = 0.25 ... 0.75
    assert modes == [1, 1, 1, 2, 2]
    assert g.last_switch_t == 0.625


def test_run_broken_during_the_dwell_does_not_switch_after_it() -> None:
    g = gate(switch_ticks=2, min_dwell_s=0.5)
    g.update(0.0, (1, 0.9))
    g.update(DT, (1, 0.9))
    g.update(2 * DT, (2, 0.9))
    g.update(3 * DT, (2, 0.9))
    g.update(4 * DT, (2, 0.1))  # broken
    assert g.update(5 * DT, (2, 0.9))[0] == 1


def test_fresh_manual_selection_applies_at_once_and_holds() -> None:
    decider = Decider(make_config(decision={"manual_hold_s": 1.0}))
    d = run(decider, 0, result(1, 0.99), mode_selection=2, mode_selection_age_s=0.0)
    assert (d.mode, d.source, d.switched) == (2, "manual", True)
    held = [
        run(decider, k, result(1, 0.99), mode_selection=2, mode_selection_age_s=k * DT) for k in range(1, 8)
    ]
    assert all((h.mode, h.source) == (2, "manual") for h in held)
    # the hold ends at t = 1.0; the policy has been confident in stairs_up all along and takes over
    d = run(decider, 8, result(1, 0.99), mode_selection=2, mode_selection_age_s=1.0)
    assert (d.mode, d.source, d.switched) == (1, "policy", True)


def test_hold_runs_from_when_the_selection_was_made() -> None:
    g = gate(manual_hold_s=1.0, manual_window_s=0.125)
    assert g.update(5.0, None, selection=1, selection_age_s=0.125) == (1, "manual")  # made at t = 4.875
    assert g.update(5.75, None, selection=1, selection_age_s=0.875)[1] == "manual"
    assert g.update(5.875, None, selection=1, selection_age_s=1.0)[1] == "policy"


def test_old_selection_is_ignored() -> None:
    g = gate(manual_window_s=0.1)
    assert g.update(1.0, None, selection=2, selection_age_s=0.2) == (0, "policy")
    assert g.update(1.0, None, selection=2, selection_age_s=math.nan) == (0, "policy")


def test_repeated_selection_extends_the_hold_and_a_new_one_replaces_it() -> None:
    g = gate(manual_hold_s=1.0)
    g.update(0.0, (1, 0.9), selection=2, selection_age_s=0.0)
    g.update(0.75, (1, 0.9), selection=2, selection_age_s=0.0)  # picked again: held to 1.75
    assert g.update(1.5, (1, 0.9)) == (2, "manual")
    assert g.update(1.625, (1, 0.9), selection=0, selection_age_s=0.0) == (0, "manual")


def test_manual_does_not_override_safety_and_is_discarded() -> None:
    decider = Decider(make_config(decision={"manual_hold_s": 5.0, "manual_window_s": 2.0}))
    dead = {"health": {"bus_state": "bus_off"}}
    d = run(decider, 0, result(0, 0.9), mode_selection=2, mode_selection_age_s=0.0, **dead)
    assert (d.mode, d.source) == (0, "safe")
    for k in range(1, 9):  # clear from t = 1.0, when the selection (made at t = 0) would still be fresh
        d = run(decider, k, result(0, 0.9), mode_selection=2, mode_selection_age_s=k * DT)
    assert d.faults == () and (d.mode, d.source) == (0, "policy")
    d = run(decider, 9, result(0, 0.9), mode_selection=2, mode_selection_age_s=0.0)  # picked anew
    assert (d.mode, d.source) == (2, "manual")


def test_after_recovery_the_policy_needs_a_full_run_and_the_dwell_again() -> None:
    decider = Decider(make_config(decision={"switch_ticks": 2, "min_dwell_s": 0.5}))
    for k in range(3):
        run(decider, k, result(1, 0.9))
    run(decider, 3, result(1, 0.9), health={"node_resets": 1})  # fault at t = 0.375, clear from t = 1.375
    modes = [run(decider, k, result(1, 0.9)) for k in range(4, 16)]
    sources = [d.source for d in modes]
    assert sources.index("policy") == 7  # t = 1.375
    first_policy_switch = next(d for d in modes if d.mode == 1)
    assert first_policy_switch.t == 1.75  # dwell 0.5 s from the last safe tick (t = 1.25)


def test_same_inputs_give_the_same_decisions() -> None:
    def trace() -> list[tuple[int, str, tuple[str, ...]]]:
        decider = Decider(make_config())
        out = []
        for k in range(60):
            extra = {"health": {"counter_gaps": 5}} if k == 30 else {}
            d = run(decider, k, result(1 + (k // 20) % 2, 0.7 + 0.005 * (k % 7)), **extra)
            out.append((d.mode, d.source, d.faults))
        return out

    assert trace() == trace()


def test_clock_stepping_back_does_not_reopen_a_switch() -> None:
    decider = Decider(make_config(decision={"switch_ticks": 1, "min_dwell_s": 0.5}))
    assert run(decider, 0, result(1, 0.9)).mode == 1
    d = decider.decide(-5.0, sample(1), result(2, 0.9), TRAINED)
    assert d.t == 0.0 and d.mode == 1  # dwell counted on the last good time, not on -5 s


def test_manual_selection_applies_while_only_the_model_is_at_fault() -> None:
    """Untrained model: the policy is not trusted, but the user's own selection still drives the exo."""
    decider = Decider(make_config(decision={"manual_hold_s": 1.0}))
    untrained = LoopFacts(learner_updates=3)
    d = run(decider, 0, result(1, 0.99), untrained)
    assert (d.mode, d.source, d.faults) == (0, "safe", ("MODEL_UNTRAINED",))  # the confident vote is ignored
    d = run(decider, 1, result(1, 0.99), untrained, mode_selection=2, mode_selection_age_s=0.0)
    assert (d.mode, d.source) == (2, "manual") and "MODEL_UNTRAINED" in d.faults
    # a sensor fault on top still wins over the selection
    d = run(
        decider,
        2,
        result(1, 0.99),
        untrained,
        mode_selection=2,
        mode_selection_age_s=0.0,
        values=np.array([np.nan, 1.0, 1.0]),
    )
    assert (d.mode, d.source) == (0, "safe") and "VALUE_NAN" in d.faults
