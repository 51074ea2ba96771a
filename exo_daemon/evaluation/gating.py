"""Offline replay of the daemon's terrain gate over a recorded stream of policy probabilities.

The mode a user would have had is not the net's argmax: the daemon switches only through
:class:`~exo_daemon.decision.gate.ConfidenceGate` (``switch_ticks`` consecutive confident votes, then
``min_dwell_s``, at a foot contact where the montage has a contact signal). :func:`gate_modes` runs
that same class on a virtual clock so held-out scores (latencies, false switches) can be computed on
the gated mode.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_daemon.config import DecisionConfig
from exo_daemon.decision.gate import ConfidenceGate


def gate_modes(
    probs: ArrayLike, rate_hz: float, decision: DecisionConfig, initial_mode: int,
    contacts: ArrayLike | None = None, stepless: frozenset[int] = frozenset(),
) -> NDArray[np.int64]:  # fmt: skip
    """The gated mode per tick for ``probs[T, K]``, with tick i at ``t = i / rate_hz``.

    Each tick votes ``(argmax_k p_k, max_k p_k)``; a row with a non-finite probability gives no vote
    (as the daemon treats a malformed policy output). ``contacts[T]``: a foot contact on each tick
    (the causal detector's, as the daemon's :class:`~exo_daemon.decision.decider.Decider` runs it);
    None: no contact signal. ``stepless``: the terrains without steps (the gate's). No manual selections
    are applied.
    """
    p = np.asarray(probs, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 1:
        raise ValueError(f"probs must be [T, K] with K >= 1; got shape {p.shape}")
    if not rate_hz > 0.0:
        raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
    c = None if contacts is None else np.asarray(contacts, dtype=bool).ravel()
    if c is not None and c.size != p.shape[0]:
        raise ValueError(f"contacts and probs differ in length: {c.size} vs {p.shape[0]}")
    gate = ConfidenceGate(decision, n_terrains=p.shape[1], initial_mode=initial_mode, stepless=stepless)
    finite: NDArray[np.bool_] = np.all(np.isfinite(p), axis=1)
    terrain = np.argmax(np.where(np.isfinite(p), p, -np.inf), axis=1)
    confidence = p[np.arange(p.shape[0]), terrain] if p.shape[0] else np.zeros(0)
    out = np.empty(p.shape[0], dtype=np.int64)
    for i in range(p.shape[0]):
        vote = (int(terrain[i]), float(confidence[i])) if finite[i] else None
        contact = None if c is None else bool(c[i])
        out[i] = gate.update(i / rate_hz, vote, contact=contact)[0]
    return out
