"""Selective Kanerva coding (SKC), the seed paper's Algorithm 1 (Travnik & Pilarski 2017).

K prototypes are drawn once, uniformly in the n-dimensional unit cube, from a seeded generator. For a
state S the c_1 > c_2 > ... nearest prototypes (Euclidean distance) are active; level m's indices are
offset by (m-1)·K, so the result is the set of ones of the paper's binary feature vector of length
len(c)·K. Levels nest (the 25 nearest are among the 100 nearest, which are among the 500), so the
sorted c_1 nearest prototypes give every level.

Ties are broken by prototype index (lower wins), so the coding is a pure function of (prototypes, S).
Speed: prototypes are ranked on ``|P|² − 2P·S`` (one mat-vec and ``argpartition``); only when two of
the c_1 + 1 nearest distances lie within a rounding margin are they re-ranked on exact distances, so the
result always equals a full sort of exact distances (``brute_force_active``).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import SKCConfig
from exo_daemon.state.arrays import Arrays, take

_MARGIN = 1e-9  # well above the rounding error of |P|² − 2P·S + |S|² for states in the unit cube


def _exact_sq_dist(prototypes: NDArray[np.float64], state: NDArray[np.float64]) -> NDArray[np.float64]:
    diff = prototypes - state
    return np.einsum("ij,ij->i", diff, diff)


def brute_force_active(
    prototypes: NDArray[np.float64], state: NDArray[np.float64], levels: tuple[int, ...]
) -> NDArray[np.int64]:
    """Reference: full stable sort of exact distances; the independent check for :class:`SelectiveKanervaCoder`."""
    order = np.lexsort((np.arange(len(prototypes)), _exact_sq_dist(prototypes, state)))
    k = len(prototypes)
    return np.concatenate([np.sort(order[:c]) + m * k for m, c in enumerate(levels)]).astype(np.int64)


class SelectiveKanervaCoder:
    """Maps a normalized state in [0,1]^n to the active feature indices of Algorithm 1."""

    def __init__(self, n_dims: int, cfg: SKCConfig) -> None:
        rng = np.random.default_rng(cfg.seed)
        self.prototypes: NDArray[np.float64] = rng.uniform(0.0, 1.0, size=(cfg.prototypes, n_dims))
        self.levels = tuple(cfg.active)
        self._sq_norms = np.einsum("ij,ij->i", self.prototypes, self.prototypes)
        self._approx = np.empty(cfg.prototypes)
        self._offsets = np.repeat(np.arange(len(self.levels), dtype=np.int64) * cfg.prototypes, self.levels)

    @property
    def n_prototypes(self) -> int:
        return int(self.prototypes.shape[0])

    @property
    def n_features(self) -> int:
        """Length of the paper's binary feature vector: levels × K."""
        return self.n_prototypes * len(self.levels)

    @property
    def n_active(self) -> int:
        """Number of ones in every feature vector: c_1 + c_2 + ..."""
        return int(sum(self.levels))

    def state_arrays(self, prefix: str = "") -> Arrays:
        """The prototypes as ``<prefix>prototypes`` (drawn from ``skc.seed``: saved so a restore can check them)."""
        return {f"{prefix}prototypes": self.prototypes.copy()}

    def load_state_arrays(self, arrays: Arrays, prefix: str = "") -> None:
        """Check that ``arrays`` hold this coder's own prototypes; ValueError otherwise (nothing to assign:
        the prototypes are a function of the config)."""
        if not np.array_equal(take(arrays, f"{prefix}prototypes", self.prototypes), self.prototypes):
            raise ValueError("checkpoint prototypes differ from this config's (another skc.seed?)")

    def nearest(self, state: NDArray[np.float64]) -> NDArray[np.int64]:
        """The c_1 nearest prototype indices, ordered by (exact distance, index).

        Fast path: rank on ``|P|² − 2P·S``. Its rounding error is far below ``_MARGIN``, so where the c_1
        candidates and the next prototype are all more than the margin apart the ranking equals the exact
        one. Otherwise (near ties, duplicate prototypes) the candidates are re-ranked on exact distances.
        """
        c1 = self.levels[0]
        approx = self._approx
        np.dot(self.prototypes, state, out=approx)
        approx *= -2.0
        approx += self._sq_norms
        if c1 < len(approx):
            part = np.argpartition(approx, c1)
            cand = part[:c1]
            clear = approx[part[c1]] - approx[cand].max() > _MARGIN
        else:
            cand, clear = np.arange(len(approx)), True
        order = np.argsort(approx[cand])
        if clear and (c1 < 2 or float(np.diff(approx[cand[order]]).min()) > _MARGIN):
            return cand[order].astype(np.int64)
        return self._nearest_exact(state, approx)

    def _nearest_exact(self, state: NDArray[np.float64], approx: NDArray[np.float64]) -> NDArray[np.int64]:
        c1 = self.levels[0]
        kth = np.partition(approx, c1 - 1)[c1 - 1]
        cand = np.flatnonzero(approx <= kth + _MARGIN)
        exact = _exact_sq_dist(self.prototypes[cand], state)
        return cand[np.lexsort((cand, exact))[:c1]].astype(np.int64)

    def active(self, state: NDArray[np.float64]) -> NDArray[np.int64]:
        """Active feature indices (sorted within each level, level m offset by m·K), length ``n_active``."""
        order = self.nearest(state)
        parts = [np.sort(order[:c]) for c in self.levels]
        return np.concatenate(parts) + self._offsets
