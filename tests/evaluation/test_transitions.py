"""Change figures on hand-built sequences whose answers are known (exo_daemon.evaluation.transitions)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_daemon.config import default_config, packaged_config
from exo_daemon.evaluation import transitions as tr
from exo_daemon.state.normalize import Normalizer

RATE = 10.0  # Hz: the new label must last 10 ticks; the steady-state margin is 10 ticks


def _contacts(n: int, ticks: list[int]) -> np.ndarray:
    c = np.zeros(n, dtype=bool)
    c[ticks] = True
    return c


def test_latency_in_seconds_and_in_contacts() -> None:
    y = np.array([0] * 30 + [1] * 30 + [2] * 30)
    m = y.copy()
    m[30:37] = 0  # 0 → 1 decided at tick 37: 0.7 s
    m[60:64] = 1  # 1 → 2 decided at tick 64: 0.4 s
    c = _contacts(y.size, [5, 15, 31, 34, 36, 37, 61, 63, 64])
    t = tr.transition_metrics(m, y, RATE, c)
    assert t["n_changes"] == 2
    assert [ch["latency_s"] for ch in t["changes"]] == pytest.approx([0.7, 0.4])
    # contacts on ticks t … k−1: 31, 34, 36 (not 37, the deciding tick); then 61, 63
    assert [ch["contacts_before"] for ch in t["changes"]] == [3.0, 2.0]
    assert t["by_second_contact"] == 0.0  # both came after the second contact
    assert t["within_0_5_s"] == 0.5 and t["never_reached"] == 0.0
    assert t["latency_s_median"] == pytest.approx(0.55) and t["contacts_before_median"] == 2.5
    assert (t["changes"][0]["from"], t["changes"][0]["to"], t["changes"][0]["tick"]) == (0, 1, 30)


def test_decided_by_the_second_contact_and_never_reached() -> None:
    y = np.array([0] * 30 + [1] * 30 + [2] * 30)
    m = y.copy()
    m[30:33] = 0  # decided at 33, one contact (31) before: by the second contact
    m[60:] = 1  # 2 is never reached
    c = _contacts(y.size, [31, 33, 45, 62, 70, 80])
    t = tr.transition_metrics(m, y, RATE, c)
    assert t["changes"][0]["contacts_before"] == 1.0
    assert math.isnan(t["changes"][1]["latency_s"]) and math.isnan(t["changes"][1]["contacts_before"])
    assert t["by_second_contact"] == 0.5  # a change never reached is not decided by any contact
    assert t["never_reached"] == 0.5 and t["within_0_5_s"] == 0.5
    assert t["latency_s_median"] == pytest.approx(0.3)  # over the changes reached


def test_short_labels_stepless_modes_and_no_detector() -> None:
    y = np.array([0] * 30 + [1] * 5 + [0] * 30 + [3] * 30)  # 0→1 lasts 0.5 s: not scored
    m = y.copy()
    c = _contacts(y.size, [40, 50, 60, 70, 80])
    t = tr.transition_metrics(m, y, RATE, c, stepless=frozenset({3}))
    assert [ch["tick"] for ch in t["changes"]] == [35, 65]  # 1→0 and 0→3
    assert t["changes"][0]["contacts_before"] == 0.0 and t["changes"][1]["contacts_before"] is None
    assert t["n_changes_with_contacts"] == 1 and t["by_second_contact"] == 1.0
    none = tr.transition_metrics(m, y, RATE, None)
    assert all(ch["contacts_before"] is None for ch in none["changes"])
    assert math.isnan(none["by_second_contact"]) and none["within_0_5_s"] == 1.0
    # a new run in which the detector saw fewer than 0.75 contacts a second is timed in seconds only
    blind = tr.transition_metrics(m, y, RATE, _contacts(y.size, [5, 40, 50, 70]))
    assert [ch["contacts_before"] for ch in blind["changes"]] == [None, None]  # 2 in 3 s; 0→3 stepless


def test_unlabelled_ticks_and_the_mask() -> None:
    y = np.array([0] * 20 + [-1] * 5 + [1] * 20 + [2] * 20)
    m = np.where(y < 0, 0, y)
    # a change across unlabelled ticks is not a change; 1→2 is
    assert [ch["tick"] for ch in tr.transition_metrics(m, y, RATE, None)["changes"]] == [45]
    mask = np.zeros(y.size, dtype=bool)
    assert tr.transition_metrics(m, y, RATE, None, mask=mask)["n_changes"] == 0
    assert math.isnan(tr.transition_metrics(m, y, RATE, None, mask=mask)["within_0_5_s"])


def test_false_switches_split_steady_state_from_changes() -> None:
    y = np.array([0] * 60 + [1] * 60)  # 12 s at 10 Hz; the change at 60
    m = y.copy()
    m[20:22] = 2  # a wrong switch in steady state (tick 20; tick 22's return to 0 is right)
    m[65:68] = 2  # a wrong switch within 1 s of the change (tick 65; back to 1 at 68 is right)
    m[55:60] = 1  # an early switch into 1 at tick 55: wrong, within the margin
    t = tr.transition_metrics(m, y, RATE, None)
    steady_min = (50 + 50) / RATE / 60  # ticks 0–49 and 70–119
    change_min = 20 / RATE / 60  # ticks 50–69
    assert t["false_switches_per_min_steady"] == pytest.approx(1 / steady_min)
    assert t["false_switches_per_min_transition"] == pytest.approx(2 / change_min)


def _reference_contacts_before(m: np.ndarray, y: np.ndarray, c: np.ndarray, need: int) -> list[float]:
    out = []
    for t in range(1, y.size):
        if y[t] < 0 or y[t - 1] < 0 or y[t] == y[t - 1]:
            continue
        end = t
        while end < y.size and y[end] == y[t]:
            end += 1
        if end - t < need or sum(c[t:end]) < 0.75 * (end - t) / RATE:
            continue
        k = next((i for i in range(t, end) if m[i] == y[t]), None)
        out.append(math.nan if k is None else float(sum(c[t:k])))
    return out


def test_contacts_before_match_a_loop() -> None:
    rng = np.random.default_rng(4)
    for _ in range(30):
        y = np.repeat(rng.integers(-1, 4, 15), rng.integers(3, 30, 15))
        m = np.repeat(rng.integers(0, 4, 40), rng.integers(1, 12, 40))[: y.size]
        m = np.pad(m, (0, y.size - m.size), mode="edge")
        c = rng.random(y.size) < 0.1
        got = [ch["contacts_before"] for ch in tr.transition_metrics(m, y, RATE, c)["changes"]]
        np.testing.assert_allclose([g for g in got if g is not None], _reference_contacts_before(m, y, c, 10))


def test_recording_contacts_from_normalized_states() -> None:
    config = default_config()
    norm = Normalizer(config.montage)
    values = np.zeros((40, len(config.montage.signals)))
    heel = [i for i, n in enumerate(config.montage.names) if n.startswith("insole_l_")]
    values[20:30, heel] = 150.0  # the left foot loads at tick 20 after 20 ticks in the air
    states = np.array([norm(v) for v in values])
    got = tr.recording_contacts(config, states)
    assert got is not None and np.flatnonzero(got).tolist() == [20]
    emg_free = packaged_config("hugadb_acc_emg")
    assert tr.recording_contacts(emg_free, np.full((5, len(emg_free.montage.signals)), 0.5)) is not None
    assert tr.stepless_indices(emg_free.terrains) == {3, 5, 6, 7}  # standing, sitting and between
    with pytest.raises(ValueError, match="differ in length"):
        tr.transition_metrics([0, 1], [0], RATE, None)
    with pytest.raises(ValueError, match="contacts"):
        tr.transition_metrics([0, 1], [0, 1], RATE, [True])


def test_nothing_scored_gives_no_change_and_no_rate() -> None:
    m = tr.transition_metrics([], [], 33.0, [], ())
    assert m["n_changes"] == 0 and m["changes"] == [] and np.isnan(m["false_switches_per_min_steady"])
