"""Reservoir replay buffer for CLEAR-style continual learning (Rolnick et al. 2019; docs/method.md §5).

CLEAR fills its buffer by reservoir sampling so that it always holds a uniform sample of everything seen
so far, old terrains as well as new ones. This is Vitter's Algorithm R: the first ``capacity`` samples
fill the slots; sample number ``n`` (0-based) then replaces slot ``j ~ U{0..n}`` if ``j < capacity``.
Storage is preallocated; the RNG is an explicit PCG64 whose state checkpoints as plain integer arrays.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_U64 = (1 << 64) - 1


def _split128(v: int) -> list[int]:
    return [(v >> 64) & _U64, v & _U64]


class ReservoirBuffer:
    """Fixed-capacity uniform sample of a stream of labelled (signals, predictions) pairs."""

    def __init__(self, capacity: int, n_signals: int, n_predictions: int, seed: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1; got {capacity}")
        self.capacity = capacity
        self.n_signals = n_signals
        self.n_predictions = n_predictions
        self.signals = np.zeros((capacity, n_signals), dtype=np.float32)
        self.predictions = np.zeros((capacity, n_predictions), dtype=np.float32)
        self.labels = np.zeros(capacity, dtype=np.int64)
        self.seen = 0
        self._rng = np.random.Generator(np.random.PCG64(seed))

    def __len__(self) -> int:
        return min(self.seen, self.capacity)

    def add(self, signals: NDArray[np.floating], predictions: NDArray[np.floating], label: int) -> None:
        """Offer one sample to the reservoir (Algorithm R). Shapes are the caller's to check."""
        n = self.seen
        slot = n if n < self.capacity else int(self._rng.integers(0, n + 1))
        self.seen = n + 1
        if slot < self.capacity:
            self.signals[slot] = signals
            self.predictions[slot] = predictions
            self.labels[slot] = label

    def sample_indices(self, k: int) -> NDArray[np.int64]:
        """``k`` distinct slot indices, uniformly without replacement from the filled slots."""
        held = len(self)
        if not 0 <= k <= held:
            raise ValueError(f"cannot sample {k} of the {held} samples held")
        return self._rng.choice(held, size=k, replace=False)

    def sample(self, k: int) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.int64]]:
        """``(signals[k], predictions[k], labels[k])`` drawn uniformly without replacement (copies)."""
        idx = self.sample_indices(k)
        return self.signals[idx], self.predictions[idx], self.labels[idx]

    def state_arrays(self) -> dict[str, NDArray[np.generic]]:
        """Contents, counters and RNG state as plain arrays (no pickle)."""
        st = self._rng.bit_generator.state
        rng = [*_split128(st["state"]["state"]), *_split128(st["state"]["inc"])]
        rng += [int(st["has_uint32"]), int(st["uinteger"])]
        held = len(self)
        return {
            "signals": self.signals[:held].copy(),
            "predictions": self.predictions[:held].copy(),
            "labels": self.labels[:held].copy(),
            "meta": np.array([self.capacity, self.seen], dtype=np.int64),
            "rng_pcg64": np.array(rng, dtype=np.uint64),
        }

    def load_state_arrays(self, d: dict[str, NDArray[np.generic]]) -> None:
        """Restore from :meth:`state_arrays`; a mismatching checkpoint raises ValueError, changing nothing."""
        try:
            capacity, seen = (int(v) for v in d["meta"])
            sig, pred, lab, rng = d["signals"], d["predictions"], d["labels"], d["rng_pcg64"]
        except (KeyError, ValueError, TypeError) as err:
            raise ValueError(f"replay checkpoint is incomplete or malformed: {err}") from None
        held = min(seen, capacity)
        if capacity != self.capacity:
            raise ValueError(f"replay checkpoint capacity {capacity} != buffer capacity {self.capacity}")
        if sig.shape != (held, self.n_signals) or pred.shape != (held, self.n_predictions):
            raise ValueError(
                f"replay checkpoint shapes {sig.shape}, {pred.shape} do not fit "
                f"{held} samples of {self.n_signals} signals / {self.n_predictions} predictions"
            )
        if lab.shape != (held,) or rng.shape != (6,) or seen < 0:
            raise ValueError("replay checkpoint labels, rng state or counters are malformed")
        r = [int(v) for v in rng]
        if r[3] % 2 == 0:  # PCG64's increment is odd; 0 makes it emit zeros and sample_indices loop forever
            raise ValueError("replay checkpoint rng state is malformed: the PCG64 increment must be odd")
        state = {
            "bit_generator": "PCG64",
            "state": {"state": (r[0] << 64) | r[1], "inc": (r[2] << 64) | r[3]},
            "has_uint32": r[4],
            "uinteger": r[5],
        }
        try:
            self._rng.bit_generator.state = state
        except (OverflowError, ValueError, TypeError) as err:  # e.g. a negative word (found by fuzzing)
            raise ValueError(f"replay checkpoint rng state is malformed: {err}") from None
        self.signals[:held] = sig
        self.predictions[:held] = pred
        self.labels[:held] = lab
        self.seen = seen
