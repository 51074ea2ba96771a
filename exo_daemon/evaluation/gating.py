"""Offline replay of the daemon's terrain gate over a recorded stream of policy probabilities.

The mode a user would have had is not the net's argmax: the daemon switches only through
:class:`~exo_daemon.decision.gate.ConfidenceGate` (``switch_ticks`` consecutive confident votes, then
``min_dwell_s``). :func:`gate_modes` runs that same class on a virtual clock so held-out scores
(latencies, false switches) can be computed on the gated mode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_daemon.config import DecisionConfig
from exo_daemon.decision.gate import ConfidenceGate


def gate_modes(
    probs: ArrayLike, rate_hz: float, decision: DecisionConfig, initial_mode: int
) -> NDArray[np.int64]:
    """The gated mode per tick for ``probs[T, K]``, with tick i at ``t = i / rate_hz``.

    Each tick votes ``(argmax_k p_k, max_k p_k)``; a row with a non-finite probability gives no vote
    (as the daemon treats a malformed policy output). No manual selections are applied.
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"probs must be [T, K] with K >= 1; got shape {p.shape}")
    if not rate_hz > 0.0:
        raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
    gate = ConfidenceGate(decision, n_terrains=p.shape[1], initial_mode=initial_mode)
    finite: NDArray[np.bool_] = np.all(np.isfinite(p), axis=1)
    terrain = np.argmax(np.where(np.isfinite(p), p, -np.inf), axis=1)
    confidence = p[np.arange(p.shape[0]), terrain] if p.shape[0] else np.zeros(0)
    out = np.empty(p.shape[0], dtype=np.int64)
    for i in range(p.shape[0]):
        vote = (int(terrain[i]), float(confidence[i])) if finite[i] else None
        out[i] = gate.update(i / rate_hz, vote)[0]
    return out
