"""A bank of GVFs learned together by true online TD(λ) over binary sparse features (paper Algorithm 2).

The trace update does not depend on the cumulant (docs/method.md §3), so every GVF of a (γ, λ, α) group
shares one trace vector ``e``; the group's weights form one matrix W (features × GVFs) and each step is
two rank-1 updates of it. With binary features given as active indices, per group and step:

    V  = W[x].sum()            # wᵀx for every GVF (carried over from the last step's prediction)
    V' = W[x'].sum()           # wᵀx'
    δ  = Z + γV' − V
    e ← γλe + x − αγλ(eᵀx)x    # eᵀx = e[x].sum(); x binary, so "+ x − ..." touches only e[x]
    W ← W + α(δ + V − V_old) ⊗ e − α(V − V_old) ⊗ x
    V_old ← V';  x ← x'

``α`` is the group's ``alpha`` divided by the number of active features (the usual normalisation; for
binary features ``|x|² = n_active``, so ``alpha < 1`` keeps TOTD stable). Predictions are the values
of the current state after its update, reported ``× (1 − γ)`` so they are in the cumulant's own units.
One GVF per (group, signal), cumulant = the normalised signal, ordered group-major.

The trace decays by γλ a step where a feature is inactive, so only the features active in the last few
steps carry one. An entry that decays below the dtype's machine epsilon is set to zero (docs/method.md
§3): its term in W is below one rounding of W. The first rank-1 update then touches only the rows of W
whose trace is nonzero (about a fifth of them with the default coder), not the whole matrix.

W is stored transposed, ``rows`` (features × GVFs, C order): each feature's weights are one contiguous
row, so gathering the active features' rows and scattering them back is cheap. ``w`` is its
(GVFs × features) view. Weights and traces are float64 by default (the exact reference, tested against
the online λ-return); the daemon's config chooses float32 (``gvf.dtype``): half the bytes is about half
the time, and float32's 1e-7 relative precision is far below the sensors' noise. The small per-GVF
vectors (V, δ, V_old) stay float64.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import blas

from exo_daemon.config import GVFGroup
from exo_daemon.state.arrays import Arrays, take

#: What each group saves: W (as ``w``, GVFs × features), the trace, V and V_old (Algorithm 2).
GROUP_STATE = ("w", "e", "v", "v_old")


@dataclass(slots=True)
class _Group:
    gamma: float
    lam: float
    alpha: float  # effective step: alpha / n_active
    rows: NDArray[np.floating]  # Wᵀ, (n_features, n_gvfs), C order: each feature's weights contiguous
    records: NDArray[np.void]  # the same memory, one record per row: a row scatter is one 1-D copy
    e: NDArray[np.floating]  # (n_features,)
    v: NDArray[np.float64]  # wᵀx of the current x, after the last update
    v_old: NDArray[np.float64]
    v_next: NDArray[np.float64]  # V' = wᵀx' of the pending transition (before its update)

    @property
    def w(self) -> NDArray[np.floating]:
        """W, (n_gvfs, n_features): a view of ``rows`` (writing to it writes the weights)."""
        return self.rows.T


class GVFBank:
    """All GVFs of the pipeline. ``update(active, z)`` learns the transition to ``active`` and predicts."""

    def __init__(
        self,
        n_features: int,
        n_active: int,
        n_cumulants: int,
        groups: tuple[GVFGroup, ...],
        dtype: str | type[np.floating] = np.float64,
    ) -> None:
        self.n_features, self.n_active, self.n_cumulants = n_features, n_active, n_cumulants
        self.dtype = np.dtype(dtype)
        self._ger = blas.get_blas_funcs("ger", dtype=self.dtype)  # dger / sger
        self._tol = float(np.finfo(self.dtype).eps)  # trace entries below it are dropped
        self._abs = np.zeros(n_features, dtype=self.dtype)  # scratch: |e|
        self._live = np.zeros(n_features, dtype=bool)  # scratch: e ≠ 0
        self.groups = [
            _Group(
                gamma=g.gamma,
                lam=g.lambda_,
                alpha=g.alpha / n_active,
                rows=(rows := np.zeros((n_features, n_cumulants), dtype=self.dtype)),
                records=rows.view(np.dtype((np.void, rows.strides[0]))).ravel(),
                e=np.zeros(n_features, dtype=self.dtype),
                v=np.zeros(n_cumulants),
                v_old=np.zeros(n_cumulants),
                v_next=np.zeros(n_cumulants),
            )
            for g in groups
        ]
        self.x: NDArray[np.int64] | None = None
        self.scale = np.concatenate([np.full(n_cumulants, 1.0 - g.gamma) for g in self.groups])
        self._pred = np.zeros(self.n_gvfs)
        self._ones = np.ones(n_active, dtype=self.dtype)
        self._pending: tuple[NDArray[np.int64], NDArray[np.float64]] | None = None
        self.steps = 0

    @property
    def n_gvfs(self) -> int:
        return self.n_cumulants * len(self.groups)

    @property
    def pending(self) -> bool:
        """True between :meth:`predict` and :meth:`learn`: a transition is waiting for its TOTD step."""
        return self._pending is not None

    def predict(self, active: NDArray[np.int64], z: NDArray[np.float64]) -> NDArray[np.float64]:
        """V' for x' = ``active`` with the current weights, ``(1 − γ)·wᵀx'`` in signal units (a new array).

        The TOTD step on x → x' with cumulants ``z`` is left pending for :meth:`learn`; a pending step
        not yet learned is applied first, so no transition is ever lost.
        """
        self.learn()
        for i, g in enumerate(self.groups):
            g.v_next = self._value(g.rows, active)  # V' = wᵀx'
            self._pred[i * self.n_cumulants : (i + 1) * self.n_cumulants] = g.v_next
        if self.x is None:  # first state: x ← x', e and V_old stay 0 (Algorithm 2, "Initialize")
            for g in self.groups:
                g.v = g.v_next
            self.x = active
        else:
            self._pending = (active, np.array(z, dtype=np.float64))
        return self._pred * self.scale

    def values(self, active: NDArray[np.int64]) -> NDArray[np.float64]:
        """What :meth:`predict` would return for x' = ``active`` now, with nothing changed or left pending."""
        return np.concatenate([self._value(g.rows, active) for g in self.groups]) * self.scale

    def learn(self) -> None:
        """The rest of the pending TOTD step (δ, e, W, V_old) for every GVF; nothing if none is pending."""
        if self._pending is None:
            return
        x_next, z = self._pending
        self._pending = None
        if self.x is None:  # no state to learn from (restored as fresh): x' is the first state
            self.x = x_next
            return
        for g in self.groups:
            self._step(g, self.x, x_next, z)
        self.x = x_next
        self.steps += 1
        for i, g in enumerate(self.groups):
            self._pred[i * self.n_cumulants : (i + 1) * self.n_cumulants] = g.v

    def drop_pending(self) -> None:
        """Forget the transition waiting for :meth:`learn` (when restored state replaces the bank's)."""
        self._pending = None

    def state_arrays(self, prefix: str = "") -> Arrays:
        """The bank's learned state as named arrays (copies), a pending TOTD step learned first so they
        hold every transition seen: ``x`` (the last active set; empty before the first state), ``steps``
        (TOTD steps taken) and, per group ``i``, ``i/w``, ``i/e``, ``i/v``, ``i/v_old``."""
        self.learn()
        x = self.x if self.x is not None else np.zeros(0, dtype=np.int64)
        out: Arrays = {f"{prefix}x": x.copy(), f"{prefix}steps": np.array([self.steps], dtype=np.int64)}
        for i, g in enumerate(self.groups):
            out.update({f"{prefix}{i}/{k}": getattr(g, k).copy() for k in GROUP_STATE})
        return out

    def load_state_arrays(self, arrays: Arrays, prefix: str = "") -> None:
        """Restore :meth:`state_arrays` (``x`` absent: no state yet); ValueError naming what is missing,
        mis-shaped, out of range or non-finite, with nothing assigned. A pending transition is dropped:
        the restored state replaces it."""
        steps = np.asarray(take(arrays, f"{prefix}steps", np.zeros(1, dtype=np.int64))).astype(np.int64)
        if steps[0] < 0:
            raise ValueError(f"checkpoint {prefix}steps is negative")
        x = np.asarray(arrays.get(f"{prefix}x", np.zeros(0)), dtype=np.int64)
        if x.size not in (0, self.n_active) or (x.size and not 0 <= x.min() <= x.max() < self.n_features):
            raise ValueError(f"checkpoint {prefix}x is not a valid active-feature set")
        groups = [
            {k: take(arrays, f"{prefix}{i}/{k}", getattr(g, k)) for k in GROUP_STATE}
            for i, g in enumerate(self.groups)
        ]
        for i, grp in enumerate(groups):
            if not all(np.isfinite(v).all() for v in grp.values()):
                raise ValueError(f"checkpoint GVF group {i} holds non-finite values")
        self.drop_pending()
        self.steps = int(steps[0])
        self.x = x if x.size else None
        for g, grp in zip(self.groups, groups, strict=True):
            for k, v in grp.items():
                getattr(g, k)[...] = v

    def update(self, active: NDArray[np.int64], z: NDArray[np.float64]) -> NDArray[np.float64]:
        """One whole TOTD step for every GVF on the transition x → x' = ``active`` with cumulants ``z``.

        Returns the predictions for x' after the update, ``(1 − γ)·wᵀx'`` (a new array).
        """
        self.predict(active, z)
        self.learn()
        return self._pred * self.scale

    def _step(
        self, g: _Group, x: NDArray[np.int64], x_next: NDArray[np.int64], z: NDArray[np.float64]
    ) -> None:
        a, gl = g.alpha, g.gamma * g.lam
        v = g.v  # V = wᵀx, computed after the previous step's update
        v_next = g.v_next  # V' = wᵀx', computed by predict() before this update
        delta = z + g.gamma * v_next - v  # δ = Z + γV' − V
        ex = float(g.e[x].sum())  # eᵀx
        g.e *= gl  # e ← γλe
        np.greater_equal(np.abs(g.e, out=self._abs), self._tol, out=self._live)
        g.e *= self._live  #   (entries below machine epsilon dropped)
        g.e[x] += 1.0 - a * gl * ex  #     + x − αγλ(eᵀx)x
        self._live[x] = True
        live = np.flatnonzero(self._live)  # the rows where e ≠ 0
        dv = v - g.v_old
        u = (delta + dv).astype(self.dtype)
        # W += α(δ + V − V_old) ⊗ e on those rows: BLAS ger on the gathered rows' transpose (Fortran
        # order, the same memory), in place; its return value is taken in case scipy copied.
        block = np.take(g.rows, live, axis=0)
        self._scatter(g, live, self._ger(a, u, g.e[live], a=block.T, overwrite_a=True).T)
        sub = np.take(g.rows, x, axis=0)
        sub -= (a * dv).astype(self.dtype)
        self._scatter(g, x, sub)  # W −= α(V − V_old) ⊗ x
        g.v_old = v_next  # V_old ← V'
        g.v = self._value(g.rows, x_next)  # wᵀx' after the update: the prediction, and next step's V

    @staticmethod
    def _scatter(g: _Group, index: NDArray[np.int64], rows: NDArray[np.floating]) -> None:
        """``g.rows[index] = rows`` for C-ordered ``rows``, as one copy of whole records."""
        g.records[index] = np.ascontiguousarray(rows).view(g.records.dtype).ravel()

    def _value(self, rows: NDArray[np.floating], active: NDArray[np.int64]) -> NDArray[np.float64]:
        """wᵀx for binary x given by its active indices, every GVF of a group (float64 out)."""
        return np.asarray(self._ones @ np.take(rows, active, axis=0), dtype=np.float64)
