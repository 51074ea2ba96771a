"""Causal windowed time-domain features, the locomotion-mode-recognition standard (docs/method.md §4).

Over the last ``W`` normalized states s_{t−W+1..t} of each signal (Hudgins et al. 1993; Huang et al. 2011):

    mean_t = (1/W) Σ s_k        sd_t = sqrt((1/W) Σ (s_k − mean_t)²)
    min_t  = min_k s_k          max_t = max_k s_k          wl_t = Σ_{k>t−W+1} |s_k − s_{k−1}|

The feature vector is ``[mean | sd | min | max | wl]``, each block in montage order (5·n values). Before
``W`` states have arrived, the window is padded with the first state, so the stream and the batch form
agree from the first tick. :class:`WindowFeatures` is the per-tick form the daemon runs;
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
    """The per-tick form: a ring of the last ``window`` states; :meth:`__call__` returns the features."""

    def __init__(self, n_signals: int, window: int) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1 tick, got {window}")
        self.n_signals = n_signals
        self.window = window
        self.size = len(STATS) * n_signals
        self._ring = np.zeros((window, n_signals))
        # _steps[k] = |s_k − s_{k−1}|, held in the slot of s_k: wl is their sum without the oldest's
        self._steps = np.zeros((window, n_signals))
        self._next = 0
        self._filled = False

    def reset(self) -> None:
        """Forget the past: the next state pads the whole window (a new recording)."""
        self._filled = False
        self._next = 0

    def __call__(self, state: FloatArray) -> FloatArray:
        """Add this tick's state; the features of the window ending with it (a new array)."""
        if not self._filled:
            self._ring[:] = state
            self._steps[:] = 0.0
            self._filled = True
        newest = self._next
        previous = (newest - 1) % self.window
        np.abs(state - self._ring[previous], out=self._steps[newest])
        self._ring[newest] = state
        self._next = (newest + 1) % self.window  # now the oldest state's slot
        ring, n = self._ring, self.n_signals
        out = np.empty(self.size)
        mean = ring.mean(axis=0)
        out[:n] = mean
        out[n : 2 * n] = np.sqrt(np.square(ring - mean).mean(axis=0))
        out[2 * n : 3 * n] = ring.min(axis=0)
        out[3 * n : 4 * n] = ring.max(axis=0)
        out[4 * n :] = self._steps.sum(axis=0) - self._steps[self._next]
        return out
