"""Resampling one recorded file to the loop rate, shared by every reader (docs/datasets.md §Resampling).

Each file is resampled on its own, never across file boundaries, with an anti-aliasing polyphase FIR
(``scipy.signal.resample_poly``, Kaiser window) by the rational ratio ``up/down`` nearest the rates'
ratio; labels take the nearest raw sample.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from numpy.typing import NDArray

MAX_DENOMINATOR = 1000  # bounds the polyphase filter's length (and the rate error, < 0.1 % at 1 kHz)


def resample_ratio(rate_hz: float, source_hz: float) -> tuple[int, int]:
    """``(up, down)``: the fraction nearest ``rate_hz / source_hz`` with both terms at most 1000."""
    r = Fraction(rate_hz / source_hz).limit_denominator(MAX_DENOMINATOR)
    if r.numerator == 0:
        raise ValueError(f"cannot resample {source_hz!r} Hz to {rate_hz!r} Hz (ratio below 1/1000)")
    return r.numerator, r.denominator


def resample_file(
    x: NDArray[np.float64], labels: NDArray[np.int64], up: int, down: int
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Anti-aliased polyphase resampling of one file by ``up/down``; labels from the nearest raw row."""
    n = x.shape[0]
    if n == 0:
        return np.empty((0, x.shape[1])), np.empty(0, dtype=np.int64)
    from scipy.signal import resample_poly  # here, not at import: firmware-sim's CLI starts without scipy

    y = np.asarray(resample_poly(x, up, down, axis=0, padtype="line"), dtype=np.float64)
    nearest = np.minimum(np.rint(np.arange(y.shape[0]) * down / up).astype(np.int64), n - 1)
    return y, labels[nearest]
