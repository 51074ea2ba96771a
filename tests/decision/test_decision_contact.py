"""Safe timing: a due switch waits for a foot contact (at most ``contact_wait_s``), in the gate, in its
offline replay and in the Decider, which runs the contact detector on every tick's sample set."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from decision_helpers import DT, TRAINED, result

from exo_daemon.config import DecisionConfig, config_from_dict
from exo_daemon.decision import ConfidenceGate, Decider
from exo_daemon.evaluation.gating import gate_modes
from exo_daemon.sample_set import SampleSet


def gate(**kw: object) -> ConfidenceGate:
    cfg = DecisionConfig(confidence_threshold=0.6, switch_ticks=2, min_dwell_s=0.0, contact_wait_s=1.0)
    return ConfidenceGate(replace(cfg, **kw), n_terrains=3, initial_mode=0)  # type: ignore[arg-type]


def step(g: ConfidenceGate, k: int, vote: tuple[int, float] | None, contact: bool | None) -> int:
    return g.update(k * DT, vote, contact=contact)[0]


def test_a_due_switch_waits_for_the_next_contact() -> None:
    g = gate()
    contacts = [False, False, False, True, False]
    assert [step(g, k, (1, 0.9), c) for k, c in enumerate(contacts)] == [0, 0, 0, 1, 1]


def test_without_a_contact_signal_or_with_at_contact_off_the_switch_is_due_at_once() -> None:
    for g, contact in ((gate(), None), (gate(at_contact=False), False)):
        assert [step(g, k, (1, 0.9), contact) for k in range(3)] == [0, 1, 1]


def test_an_unconfident_tick_keeps_the_waiting_switch_a_confident_contrary_vote_drops_it() -> None:
    g = gate()
    step(g, 0, (1, 0.9), False)
    step(g, 1, (1, 0.9), False)  # due, waiting
    assert step(g, 2, (1, 0.3), False) == 0
    assert step(g, 3, (1, 0.3), True) == 1  # still switches at the contact
    h = gate()
    step(h, 0, (1, 0.9), False)
    step(h, 1, (1, 0.9), False)
    assert step(h, 2, (0, 0.9), False) == 0  # confident in the current mode
    assert step(h, 3, (1, 0.3), True) == 0  # dropped: the contact finds nothing due
    k = gate()
    step(k, 0, (1, 0.9), False)
    step(k, 1, (1, 0.9), False)
    step(k, 2, (2, 0.9), False)  # a confident vote for another terrain
    assert step(k, 3, (2, 0.3), True) == 0


def test_with_no_contact_the_switch_happens_after_contact_wait_s() -> None:
    g = gate(contact_wait_s=0.5)  # 4 ticks of DT
    modes = [step(g, k, (1, 0.9), False) for k in range(8)]
    assert modes.index(1) == 1 + 4  # due on tick 1, switched 0.5 s later


def test_the_dwell_runs_before_the_wait() -> None:
    g = gate(min_dwell_s=0.5)
    step(g, 0, (1, 0.9), None)
    assert step(g, 1, (1, 0.9), None) == 1  # switched at t = 0.125
    modes = [step(g, k, (2, 0.9), k == 3 or k == 6) for k in range(2, 8)]
    # due from t = 0.625 (tick 5): the contact on tick 3 is inside the dwell, the next one is tick 6
    assert modes == [1, 1, 1, 1, 2, 2]


def test_manual_hold_is_untouched_by_contacts() -> None:
    g = gate()
    assert g.update(0.0, (1, 0.9), selection=2, selection_age_s=0.0, contact=False) == (2, "manual")
    assert g.update(DT, (1, 0.9), contact=True) == (2, "manual")


def test_gate_modes_replays_the_gate_with_its_contacts() -> None:
    rng = np.random.default_rng(3)
    probs = rng.dirichlet(np.ones(3) * 0.3, size=300).astype(np.float32)
    contacts = rng.random(300) < 0.15
    cfg = DecisionConfig(switch_ticks=2, min_dwell_s=0.25)
    g = ConfidenceGate(cfg, n_terrains=3, initial_mode=0)
    want = [
        g.update(i / 33.0, (int(p.argmax()), float(p.max())), contact=bool(c))[0]
        for i, (p, c) in enumerate(zip(probs, contacts, strict=True))
    ]
    got = gate_modes(probs, 33.0, cfg, 0, contacts)
    assert got.tolist() == want
    assert got.tolist() != gate_modes(probs, 33.0, cfg, 0).tolist()  # the contacts change the timing
    with pytest.raises(ValueError, match="contacts and probs differ in length"):
        gate_modes(probs, 33.0, cfg, 0, contacts[:-1])


INSOLE = [
    {"name": f"insole_{s}_{z}", "kind": "insole", "unit": "kPa", "min": 0.0, "max": 400.0}
    for s in "lr"
    for z in ("heel", "toe")
]


def test_decider_switches_at_a_contact_its_detector_finds_in_the_sample_sets() -> None:
    config = config_from_dict({
        "montage": {"name": "insoles", "signals": INSOLE},
        "terrains": ["even_ground", "stairs_up", "stairs_down"],
        "decision": {"switch_ticks": 2, "min_dwell_s": 0.0, "contact_wait_s": 1.0},
        "safety": {"stuck_s": 0.0},
    })  # fmt: skip
    rate = config.loop.rate_hz
    decider = Decider(config)
    # the left foot swings (no load) for 10 ticks, then lands with 100 kPa on tick 10
    load = [0.0] * 10 + [100.0] * 5
    out = []
    for k, kpa in enumerate(load):
        values = np.array([kpa, kpa, 0.0, 0.0])
        s = SampleSet(t=k / rate, values=values, age_s=np.zeros(4))
        out.append(decider.decide(k / rate, s, result(1, 0.9), TRAINED))
    assert [d.mode for d in out].index(1) == 10
    assert out[10].switched and out[10].at_contact
    assert not any(d.at_contact for d in out[:10])
