"""Windowed time-domain features: the per-tick ring and the batch form against a literal loop."""

from __future__ import annotations

import numpy as np
import pytest

from exo_daemon.features.window import STATS, WindowFeatures, feature_names, window_features


def literal(states: np.ndarray, t: int, w: int) -> np.ndarray:
    """The features of tick t by the definitions, over the first-state-padded window."""
    rows = [states[max(k, 0)] for k in range(t - w + 1, t + 1)]
    win = np.array(rows)
    wl = sum(np.abs(win[i] - win[i - 1]) for i in range(1, w)) if w > 1 else np.zeros(states.shape[1])
    return np.concatenate([win.mean(0), win.std(0), win.min(0), win.max(0), wl])


@pytest.mark.parametrize("w", [1, 2, 10, 33])
def test_stream_and_batch_equal_the_literal_definition(w: int) -> None:
    rng = np.random.default_rng(w)
    states = rng.uniform(0, 1, size=(80, 3))
    batch = window_features(states, w)
    ring = WindowFeatures(3, w)
    for t in range(len(states)):
        ref = literal(states, t, w)
        np.testing.assert_allclose(batch[t], ref, atol=1e-12)
        np.testing.assert_allclose(ring(states[t]), ref, atol=1e-12)


@pytest.mark.parametrize("windows", [(3, 10, 33, 66), (5, 1, 2), (4, 4)])
def test_several_windows_from_one_ring_equal_each_window_alone(windows: tuple[int, ...]) -> None:
    rng = np.random.default_rng(len(windows))
    states = rng.uniform(0, 1, size=(150, 4))
    ring = WindowFeatures(4, windows)
    assert ring.size == len(STATS) * 4 * len(windows)
    for t in range(len(states)):
        if t == 90:  # a new recording mid-stream: every window restarts from the next state
            ring.reset()
        start = 90 if t >= 90 else 0
        ref = np.concatenate([literal(states[start:], t - start, w) for w in windows])
        np.testing.assert_allclose(ring(states[t]), ref, atol=1e-12)


def test_reset_starts_a_new_window() -> None:
    ring = WindowFeatures(2, 5)
    for v in np.linspace(0, 1, 7):
        ring(np.array([v, 1 - v]))
    ring.reset()
    out = ring(np.array([0.25, 0.75]))
    np.testing.assert_allclose(out, window_features(np.array([[0.25, 0.75]]), 5)[0])
    assert out[2:4].tolist() == [0.0, 0.0]  # a constant window has no spread


def test_names_follow_vector_order() -> None:
    names = feature_names(("a", "b"), 10)
    assert len(names) == len(STATS) * 2
    assert names[:3] == ["mean[10]:a", "mean[10]:b", "sd[10]:a"]


def test_bad_window_is_refused() -> None:
    with pytest.raises(ValueError, match="window"):
        WindowFeatures(2, 0)
    with pytest.raises(ValueError, match="window"):
        WindowFeatures(2, (3, 0))
    with pytest.raises(ValueError, match="window"):
        WindowFeatures(2, ())
    with pytest.raises(ValueError, match="window"):
        window_features(np.zeros((3, 2)), 0)


def test_current_repeats_the_last_features_and_adds_no_state() -> None:
    """``current()`` (the cache warm-up, docs/method.md §9) gives the newest features again and changes
    nothing: a ring asked between every state gives the same stream as one never asked."""
    rng = np.random.default_rng(11)
    states = rng.uniform(0, 1, size=(120, 3))
    asked, plain = WindowFeatures(3, (3, 10, 33)), WindowFeatures(3, (3, 10, 33))
    assert asked.empty
    with pytest.raises(ValueError, match="no state yet"):
        asked.current()
    for t, s in enumerate(states):
        got, ref = asked(s), plain(s)
        assert got.tobytes() == ref.tobytes()
        again = asked.current()
        assert again.tobytes() == got.tobytes() and again is not got
        np.testing.assert_allclose(again[:3], literal(states, t, 3)[:3], atol=1e-12)
    asked.reset()
    assert asked.empty
