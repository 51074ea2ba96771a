"""Causal windowed time-domain features, the locomotion-mode-recognition standard (docs/method.md §4).

Over the last ``W`` normalized states s_{t−W+1..t} of each signal (Hudgins et al. 1993; Huang et al. 2011):

    mean_t = (1/W) Σ s_k        sd_t = sqrt((1/W) Σ (s_k − mean_t)²)
    min_t  = min_k s_k          max_t = max_k s_k          wl_t = Σ_{k>t−W+1} |s_k − s_{k−1}|

The feature vector is ``[mean | sd | min | max | wl]``, each block in montage order (5·n values). Before
``W`` states have arrived, the window is padded with the first state, so the stream and the batch form
agree from the first tick. :class:`WindowFeatures` is the per-tick form the daemon runs (every window from one ring);
:func:`window_features` the batch form for offline training and evaluation; the tests check both
against a literal loop over the window.
"""

from __future__ import annotations

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

STATS = ("mean", "sd", "min", "max", "wl")


def feature_names(signal_names: tuple[str, ...], window: int) -> list[str]:
    """``<stat>[<window>]:<signal>`` for every feature, in vector order."""
    return [f"{stat}[{window}]:{name}" for stat in STATS for name in signal_names]


def window_features(states: FloatArray, window: int) -> FloatArray:
    """Features of every tick of a recording ``states[T, n]`` → ``[T, 5n]`` (causal, first-state padded)."""
    if window < 1:
        raise ValueError(f"window must be >= 1 tick, got {window}")
    s = np.asarray(states, dtype=np.float64)
    padded = np.concatenate([np.repeat(s[:1], window - 1, axis=0), s], axis=0)
    v = sliding_window_view(padded, window, axis=0)  # [T, n, W]
    wl = np.abs(np.diff(v, axis=-1)).sum(axis=-1)
    return np.concatenate([v.mean(-1), v.std(-1), v.min(-1), v.max(-1), wl], axis=1)


class WindowFeatures:
    """The per-tick form for one or several windows at once: the features of each window in ``windows``,
    concatenated in that order (the batch form's ``window_features`` of each, side by side).

    One doubled ring holds the last ``L = max(windows)`` states newest first, so they are always one
    contiguous ``[L, n]`` slice ``v`` (row ``j`` is s_{t−j}), and the steps |s_k − s_{k−1}| beside them.
    Every window's statistics then come from the same few passes over ``v``:

        sum_W = Σ_{j<W} v_j (a cumulative sum),   min_W / max_W (cumulative minimum / maximum),
        sd_W = sqrt((1/W) Σ_{j<W} (v_j − mean_W)²),   wl_W = Σ_{j<W−1} step_j.
    """

    def __init__(self, n_signals: int, windows: int | tuple[int, ...]) -> None:
        ws = (windows,) if isinstance(windows, int) else tuple(windows)
        if not ws or min(ws) < 1:
            raise ValueError(f"every window must be >= 1 tick, got {ws}")
        self.n_signals = n_signals
        self.windows = ws
        self.size = len(STATS) * n_signals * len(ws)
        self._length = max(ws)
        w = np.array(ws)
        self._last = w - 1  # row of v where each window ends
        self._inv_w = (1.0 / w)[:, None]
        self._inside = (np.arange(self._length)[None, :] < w[:, None]).astype(np.float64)  # [windows, L]
        self._ring = np.zeros((2 * self._length, n_signals))  # slot k and k + L hold the same state
        self._steps = np.zeros((2 * self._length, n_signals))
        self._newest = 0
        self._filled = False

    @property
    def empty(self) -> bool:
        """True before the first state (and after :meth:`reset`)."""
        return not self._filled

    def reset(self) -> None:
        """Forget the past: the next state pads every window (a new recording)."""
        self._filled = False
        self._newest = 0

    def __call__(self, state: FloatArray) -> FloatArray:
        """Add this tick's state; the features of the windows ending with it (a new array)."""
        L = self._length
        if not self._filled:
            self._ring[:] = state
            self._steps[:] = 0.0
            self._filled = True
        previous = self._ring[self._newest]
        i = self._newest = (self._newest - 1) % L
        np.abs(state - previous, out=self._steps[i])
        self._steps[i + L] = self._steps[i]
        self._ring[i] = self._ring[i + L] = state
        return self.current()

    def current(self) -> FloatArray:
        """The features of the windows ending with the newest state (a new array), adding nothing.

        ValueError before the first state."""
        if self.empty:
            raise ValueError("no state yet: the windows are empty")
        L, i = self._length, self._newest
        v, steps, last = self._ring[i : i + L], self._steps[i : i + L], self._last
        mean = np.cumsum(v, axis=0)[last] * self._inv_w  # [windows, n]
        spread = (self._inside[:, None] @ np.square(v[None] - mean[:, None]))[:, 0]  # Σ over each window
        out = np.empty((len(last), len(STATS), self.n_signals))
        out[:, 0] = mean
        out[:, 1] = np.sqrt(spread * self._inv_w)
        out[:, 2] = np.minimum.accumulate(v, axis=0)[last]
        out[:, 3] = np.maximum.accumulate(v, axis=0)[last]
        cum_steps = np.cumsum(steps, axis=0)
        out[:, 4] = cum_steps[last] - steps[last]  # the oldest state's step reaches outside its window
        return out.reshape(-1)
