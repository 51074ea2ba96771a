"""Min-max normalisation of each signal onto [0, 1] with its configured physical range.

The paper normalises every signal to [0, 1]. On the device the range comes from the montage config
(sensor datasheet / calibration), so the map is fixed and identical live, in replay and in evaluation.
Values outside the range are clipped; a missing value (NaN) is held at the last valid state value.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import MontageConfig

from .arrays import Arrays, take


class Normalizer:
    """``state = clip((value - min) / (max - min), 0, 1)`` per signal; NaN holds the previous state."""

    def __init__(self, montage: MontageConfig) -> None:
        self.lo = np.array([s.min for s in montage.signals], dtype=np.float64)
        self.span = np.array([s.max - s.min for s in montage.signals], dtype=np.float64)
        self.last = np.full(len(montage.signals), 0.5)  # mid-range until a channel has spoken
        self._buf = np.empty_like(self.last)

    @property
    def size(self) -> int:
        return int(self.lo.size)

    def __call__(self, values: NDArray[np.float64]) -> NDArray[np.float64]:
        """Normalised state for one tick (a new array); updates the hold for missing channels."""
        z = self._buf
        np.subtract(values, self.lo, out=z)
        np.divide(z, self.span, out=z)
        np.clip(z, 0.0, 1.0, out=z)
        finite = np.isfinite(z)
        self.last[finite] = z[finite]
        return self.last.copy()

    def state_arrays(self, prefix: str = "") -> Arrays:
        """The hold (the last valid state of each signal) as ``<prefix>last``."""
        return {f"{prefix}last": self.last.copy()}

    def load_state_arrays(self, arrays: Arrays, prefix: str = "") -> None:
        """Restore :meth:`state_arrays`; ValueError (nothing assigned) unless it is a state in [0, 1]."""
        last = np.asarray(take(arrays, f"{prefix}last", self.last), dtype=np.float64)
        if not (np.isfinite(last).all() and ((last >= 0) & (last <= 1)).all()):
            raise ValueError(f"checkpoint {prefix}last is not a normalized state in [0, 1]")
        self.last[:] = last

    def to_physical(self, state: NDArray[np.float64]) -> NDArray[np.float64]:
        """Inverse map, for reporting predictions in the signal's own units."""
        return np.asarray(self.lo + state * self.span, dtype=np.float64)
