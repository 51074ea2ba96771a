"""Metrics against brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from exo_daemon.evaluation import metrics as m


def test_accuracy_skips_unlabeled_ticks() -> None:
    pred = [0, 1, 2, 2, 0]
    labels = [0, -1, 2, 1, -1]
    assert m.accuracy(pred, labels) == pytest.approx(2 / 3)
    assert math.isnan(m.accuracy([1, 2], [-1, -1]))


def test_accuracy_rejects_mismatched_lengths() -> None:
    with pytest.raises(ValueError, match="differ in length"):
        m.accuracy([0, 1], [0])


def test_confusion_and_per_class() -> None:
    pred = [0, 0, 1, 2, 2, 1]
    labels = [0, 1, 1, 2, 0, -1]
    cm = m.confusion_matrix(pred, labels, 4)
    expected = np.zeros((4, 4), dtype=np.int64)
    for p, y in zip(pred, labels, strict=True):
        if y >= 0:
            expected[y, p] += 1
    np.testing.assert_array_equal(cm, expected)
    pc = m.per_class_accuracy(pred, labels, 4)
    np.testing.assert_allclose(pc[:3], [0.5, 0.5, 1.0])
    assert math.isnan(pc[3])
    with pytest.raises(ValueError, match="class index"):
        m.confusion_matrix([5], [0], 4)


def test_convergence_curve_matches_loop() -> None:
    rng = np.random.default_rng(1)
    labels = rng.integers(-1, 3, 237)
    pred = rng.integers(0, 3, 237)
    steps, acc = m.convergence_curve(pred, labels, window=40, stride=7)
    assert steps[0] == 7 and steps[-1] == 231
    for s, a in zip(steps, acc, strict=True):
        y, p = labels[max(s - 40, 0) : s], pred[max(s - 40, 0) : s]
        keep = y >= 0
        assert a == pytest.approx(np.mean(p[keep] == y[keep]))


def test_agreement() -> None:
    assert m.agreement([1, 2, 3, 4], [1, 0, 3, 0]) == 0.5


@settings(max_examples=30, deadline=None)
@given(
    z=st.lists(st.floats(-5, 5), min_size=1, max_size=40),
    gamma=st.floats(0.0, 0.99),
)
def test_discounted_return_is_the_forward_sum(z: list[float], gamma: float) -> None:
    g = m.discounted_return(np.array(z), gamma)
    for t in range(len(z)):
        brute = sum(gamma**k * z[t + 1 + k] for k in range(len(z) - t - 1))
        assert g[t] == pytest.approx(brute, abs=1e-9)


def test_discounted_return_columns_are_independent() -> None:
    z = np.random.default_rng(0).random((50, 3))
    g = m.discounted_return(z, 0.9)
    for j in range(3):
        np.testing.assert_allclose(g[:, j], m.discounted_return(z[:, j], 0.9))


def test_nrmse_zero_for_the_true_return_and_one_for_the_mean() -> None:
    rng = np.random.default_rng(2)
    z = rng.random((400, 2))
    gamma = 0.8
    span = m.scored_span(400, gamma)
    assert span == 400 - math.ceil(math.log(1e-3) / math.log(0.8))
    true = (1 - gamma) * m.discounted_return(z, gamma)
    mean_pred = np.broadcast_to(true[:span].mean(axis=0), z.shape)
    perfect = m.gvf_nrmse(true, z, [gamma, gamma])
    np.testing.assert_allclose(perfect, 0.0, atol=1e-12)
    np.testing.assert_allclose(m.gvf_nrmse(mean_pred, z, [gamma, gamma]), 1.0)


def test_nrmse_mixed_gammas_and_constant_signal() -> None:
    z = np.ones((300, 2))
    z[:, 1] = np.sin(np.arange(300) / 5)
    pred = np.zeros_like(z)
    out = m.gvf_nrmse(pred, z, [0.5, 0.9])
    assert math.isnan(out[0])  # a constant return has no spread to normalise by
    t1 = 0.1 * m.discounted_return(z[:, 1], 0.9)[: m.scored_span(300, 0.9)]
    assert out[1] == pytest.approx(np.sqrt(np.mean(t1**2)) / t1.std())
    with pytest.raises(ValueError):
        m.gvf_nrmse(pred, z, [0.5])


def _balanced_reference(pred: np.ndarray, labels: np.ndarray) -> float:
    recalls = []
    for c in sorted(set(labels.tolist()) - {-1}):
        ticks = [i for i in range(labels.size) if labels[i] == c]
        recalls.append(sum(pred[i] == c for i in ticks) / len(ticks))
    return sum(recalls) / len(recalls)


def test_balanced_accuracy_hand_cases() -> None:
    # Recall 1 on terrain 0 and 0 on terrain 1: balanced 0.5 where plain accuracy is 0.75.
    assert m.balanced_accuracy([0, 0, 0, 0], [0, 0, 0, 1], 3) == pytest.approx(0.5)
    assert m.accuracy([0, 0, 0, 0], [0, 0, 0, 1]) == pytest.approx(0.75)
    # A class predicted but never labeled does not enter the mean; unlabeled ticks are ignored.
    assert m.balanced_accuracy([0, 1, 2], [0, 0, -1], 3) == pytest.approx(0.5)
    assert math.isnan(m.balanced_accuracy([0, 1], [-1, -1], 3))


@pytest.mark.filterwarnings("ignore:y_pred contains classes not in y_true")
def test_balanced_accuracy_matches_references() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        labels = rng.integers(-1, 5, 300)
        labels[labels == 3] = 4  # one class absent from the labels
        pred = np.where(rng.random(300) < 0.6, labels, rng.integers(0, 5, 300)).clip(0)
        got = m.balanced_accuracy(pred, labels, 5)
        assert got == pytest.approx(_balanced_reference(pred, labels))
        try:
            from sklearn.metrics import balanced_accuracy_score
        except ImportError:
            continue
        keep = labels >= 0
        assert got == pytest.approx(balanced_accuracy_score(labels[keep], pred[keep]))


def test_per_class_recall_is_per_class_accuracy() -> None:
    pred, labels = [0, 1, 1, 2, 0], [0, 0, 1, 1, -1]
    rec = m.per_class_recall(pred, labels, 3)
    np.testing.assert_allclose(rec[:2], [0.5, 0.5])
    assert math.isnan(rec[2])
    np.testing.assert_array_equal(rec, m.per_class_accuracy(pred, labels, 3))


def test_transition_latencies_hand_case() -> None:
    labels = [0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 0, 0]
    modes = [0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 0, 0]
    # 0→1 at tick 3, reached at 5 (0.2 s); 1→2 at 7, never reached; 2→0 at 10, already there (0 s).
    lat = m.transition_latencies_s(modes, labels, 10.0)
    np.testing.assert_allclose(lat, [0.2, math.nan, 0.0])
    assert m.median_transition_latency_s(modes, labels, 10.0) == pytest.approx(0.1)
    assert m.transitions_reached(modes, labels) == pytest.approx(2 / 3)


def test_transition_search_stops_at_the_next_change() -> None:
    labels = [0, 0, 1, 1, 0, 0]
    modes = [0, 0, 0, 0, 1, 0]
    # The mode reaches 1 only at tick 4, after the terrain has changed back to 0: not reached.
    np.testing.assert_allclose(m.transition_latencies_s(modes, labels, 10.0), [math.nan, 0.1])
    # An unlabeled gap neither makes a true change nor ends the span; a relabel across one does.
    np.testing.assert_allclose(m.transition_latencies_s([0, 0, 0, 1], [0, 1, -1, 1], 2.0), [1.0])
    gap = m.transition_latencies_s([0, 0, 0, 0, 0, 0, 1, 1], [0, 0, 1, 1, -1, -1, 2, 2], 10.0)
    np.testing.assert_allclose(gap, [math.nan])


def test_transitions_none_or_unreached() -> None:
    labels = [-1, -1, 0, 0, -1, 1, 1]  # no two adjacent labeled ticks differ
    assert m.transition_latencies_s([0] * 7, labels, 33.0).size == 0
    assert math.isnan(m.median_transition_latency_s([0] * 7, labels, 33.0))
    assert math.isnan(m.transitions_reached([0] * 7, labels))
    assert math.isnan(m.median_transition_latency_s([0, 0, 0], [0, 1, 1], 33.0))
    assert m.transitions_reached([0, 0, 0], [0, 1, 1]) == 0.0
    with pytest.raises(ValueError, match="differ in length"):
        m.transition_latencies_s([0, 1], [0], 33.0)
    with pytest.raises(ValueError, match="rate_hz"):
        m.transition_latencies_s([0], [0], 0.0)


def _latency_reference(modes: np.ndarray, labels: np.ndarray, rate_hz: float) -> list[float]:
    out = []
    for t in range(1, labels.size):
        if labels[t - 1] == -1 or labels[t] == -1 or labels[t - 1] == labels[t]:
            continue
        found = math.nan
        k = t
        while k < labels.size and labels[k] in (-1, labels[t]):
            if modes[k] == labels[t]:
                found = (k - t) / rate_hz
                break
            k += 1
        out.append(found)
    return out


def test_transition_latencies_match_loop() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        labels = np.repeat(rng.integers(-1, 4, 25), rng.integers(1, 12, 25))
        modes = np.repeat(rng.integers(0, 4, 40), rng.integers(1, 10, 40))[: labels.size]
        modes = np.pad(modes, (0, labels.size - modes.size), mode="edge")
        np.testing.assert_allclose(
            m.transition_latencies_s(modes, labels, 33.0), _latency_reference(modes, labels, 33.0)
        )


def test_false_switches_per_min_hand_case() -> None:
    modes = [0, 0, 1, 1, 0, 0, 2, 2, 2, 1, 1, 1]
    labels = [0, 0, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2]
    # Switches at ticks 2 (right), 4, 6 and 9 (wrong): 3 wrong switches in 12 ticks at 2 Hz = 0.1 min.
    assert m.false_switches_per_min(modes, labels, 2.0) == pytest.approx(30.0)
    # Unlabeled ticks are not judged and do not count toward the length: 2 wrong in 0.05 min.
    part = [-1] * 6 + labels[6:]
    assert m.false_switches_per_min(modes, part, 2.0) == pytest.approx(40.0)
    assert m.false_switches_per_min([1, 1, 1], [0, 0, 0], 2.0) == 0.0  # wrong but never switching
    assert math.isnan(m.false_switches_per_min([0, 1], [-1, -1], 2.0))
    with pytest.raises(ValueError, match="differ in length"):
        m.false_switches_per_min([0, 1], [0], 2.0)


def test_steady_state_mask_hand_case() -> None:
    y = np.array([0] * 6 + [1] * 3 + [2] * 7 + [-1] * 2 + [2] * 4)
    got = m.steady_state_mask(y, 2)
    # terrain 0 from the recording's start (no change before it) to 2 ticks before the change at 6
    assert got[:6].tolist() == [True] * 4 + [False] * 2
    assert not got[6:9].any()  # 3 ticks between two changes: none is 2 ticks from both
    assert got[9:16].tolist() == [False] * 2 + [True] * 3 + [False] * 2  # the change into -1 counts
    assert not got[16:18].any()  # unlabelled ticks are never steady
    assert got[18:].tolist() == [False] * 2 + [True] * 2  # the recording's end is not a change
    assert m.steady_state_mask(y, 0).tolist() == (y != -1).tolist()
    with pytest.raises(ValueError, match="margin"):
        m.steady_state_mask(y, -1)


def test_steady_state_mask_matches_loop() -> None:
    rng = np.random.default_rng(5)
    for _ in range(40):
        y = np.repeat(rng.integers(-1, 4, 20), rng.integers(1, 9, 20))
        margin = int(rng.integers(0, 5))
        ref = [
            y[t] != -1 and bool(np.all(y[max(0, t - margin) : t + margin + 1] == y[t])) for t in range(y.size)
        ]
        assert m.steady_state_mask(y, margin).tolist() == ref
