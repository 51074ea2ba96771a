"""Scores of one participant's stream (docs/method.md §6); pure NumPy, deterministic.

Label arrays use ``-1`` for an unlabeled tick (no manual mode selection yet); such ticks are not scored.
A prediction of ``-1`` (:data:`NO_DECISION`, e.g. a baseline with nothing to go on yet) is a wrong one.
Accuracies are fractions in [0, 1]; a quantity with nothing to score is NaN.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import lfilter

UNLABELED = -1
NO_DECISION = -1
#: A GVF is scored where the return's truncated tail weighs less than this (γ^h < tol).
RETURN_TAIL_TOL = 1e-3

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def _pair(pred: ArrayLike, labels: ArrayLike) -> tuple[IntArray, IntArray]:
    p = np.asarray(pred, dtype=np.int64).ravel()
    y = np.asarray(labels, dtype=np.int64).ravel()
    if p.shape != y.shape:
        raise ValueError(f"predictions and labels differ in length: {p.size} vs {y.size}")
    keep = y != UNLABELED
    return p[keep], y[keep]


def accuracy(pred: ArrayLike, labels: ArrayLike) -> float:
    """Fraction of labeled ticks whose decision equals the label.

    Applied to the decisions made during the stream (each before learning on its tick) this is the
    prequential, test-then-train accuracy; applied to the final net's decisions over the whole
    recording it is the paper's end-of-training accuracy (§Results).
    """
    p, y = _pair(pred, labels)
    return float(np.mean(p == y)) if y.size else math.nan


def confusion_matrix(pred: ArrayLike, labels: ArrayLike, n_classes: int) -> IntArray:
    """Counts ``[true, predicted]`` over labeled ticks (paper Fig. 3)."""
    p, y = _pair(pred, labels)
    if y.size and (min(p.min(), y.min()) < 0 or max(p.max(), y.max()) >= n_classes):
        raise ValueError(f"class index outside [0, {n_classes})")
    cm = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(cm, (y, p), 1)
    return cm


def per_class_accuracy(pred: ArrayLike, labels: ArrayLike, n_classes: int) -> FloatArray:
    """Per-terrain accuracy (recall: correct / ticks of that terrain), NaN for an absent terrain (Table 1).

    A tick predicted :data:`NO_DECISION` counts in its terrain's support, never as correct.
    """
    p, y = _pair(pred, labels)
    decided = p != NO_DECISION
    cm = confusion_matrix(p[decided], y[decided], n_classes)
    if y.size and (y.min() < 0 or y.max() >= n_classes):
        raise ValueError(f"class index outside [0, {n_classes})")
    support = np.bincount(y, minlength=n_classes)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(support > 0, np.diag(cm) / support, math.nan)


def convergence_curve(
    pred: ArrayLike, labels: ArrayLike, window: int = 500, stride: int = 50
) -> tuple[IntArray, FloatArray]:
    """Accuracy against steps (paper Fig. 2): the trailing-window mean over the last ``window`` ticks.

    Returns ``(steps, accuracy)`` sampled every ``stride`` ticks (step = number of ticks seen); a point
    whose window holds no labeled tick is NaN.
    """
    if window < 1 or stride < 1:
        raise ValueError("window and stride must be >= 1")
    p = np.asarray(pred, dtype=np.int64).ravel()
    y = np.asarray(labels, dtype=np.int64).ravel()
    if p.shape != y.shape:
        raise ValueError(f"predictions and labels differ in length: {p.size} vs {y.size}")
    labeled = (y != UNLABELED).astype(np.int64)
    correct = ((p == y) & (y != UNLABELED)).astype(np.int64)
    c_cum = np.concatenate(([0], np.cumsum(correct)))
    n_cum = np.concatenate(([0], np.cumsum(labeled)))
    steps = np.arange(stride, y.size + 1, stride, dtype=np.int64)
    lo = np.maximum(steps - window, 0)
    n = n_cum[steps] - n_cum[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(n > 0, (c_cum[steps] - c_cum[lo]) / n, math.nan)
    return steps, acc.astype(np.float64)


def agreement(a: ArrayLike, b: ArrayLike) -> float:
    """Fraction of ticks on which two decision streams agree (int8 versus float net)."""
    x = np.asarray(a, dtype=np.int64).ravel()
    z = np.asarray(b, dtype=np.int64).ravel()
    if x.shape != z.shape:
        raise ValueError(f"decision streams differ in length: {x.size} vs {z.size}")
    return float(np.mean(x == z)) if x.size else math.nan


def discounted_return(cumulants: ArrayLike, gamma: float) -> FloatArray:
    """The true return a GVF predicts, ``G_t = Z_{t+1} + γ G_{t+1}``, computed backwards, ``G_{T-1} = 0``.

    ``cumulants`` is ``[T]`` or ``[T, n]``. The recursion runs as one IIR filter over the time-reversed
    signal (docs/method.md §3: V estimates the discounted sum of the cumulant following each state).
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1); got {gamma}")
    z = np.asarray(cumulants, dtype=np.float64)
    if z.ndim not in (1, 2):
        raise ValueError(f"cumulants must be [T] or [T, n]; got shape {z.shape}")
    out = np.zeros_like(z)
    if z.shape[0] > 1:
        # H_t = Z_t + γ H_{t+1} over t = 1..T-1, then G_t = H_{t+1}.
        h = lfilter([1.0], [1.0, -gamma], z[:0:-1], axis=0)[::-1]
        out[:-1] = h
    return out


def scored_span(n_steps: int, gamma: float, tol: float = RETURN_TAIL_TOL) -> int:
    """Number of leading ticks whose return is known to within ``tol`` of its weight (γ^h ≤ tol)."""
    horizon = 0 if gamma == 0.0 else math.ceil(math.log(tol) / math.log(gamma))
    return max(n_steps - horizon, 0)


def gvf_nrmse(
    predictions: ArrayLike, cumulants: ArrayLike, gammas: ArrayLike, tol: float = RETURN_TAIL_TOL
) -> FloatArray:
    """Normalized RMSE of each GVF against the true return of its cumulant, computed offline.

    ``predictions[t, i]`` is GVF i's prediction in signal units, ``(1−γ)V(S_t)``; it is compared with
    ``(1−γ)G_t`` (docs/method.md §3). The RMSE is divided by the standard deviation of ``(1−γ)G``: 0 is
    perfect, 1 is no better than predicting the mean. Ticks near the end, whose return the recording
    truncates, are left out (:func:`scored_span`). NaN where the return is (nearly) constant or nothing
    is scored.
    """
    v = np.asarray(predictions, dtype=np.float64)
    z = np.asarray(cumulants, dtype=np.float64)
    g = np.asarray(gammas, dtype=np.float64).ravel()
    if v.ndim != 2 or v.shape != z.shape or g.size != v.shape[1]:
        raise ValueError(
            f"predictions {v.shape} and cumulants {z.shape} must both be [T, n], n = len(gammas) = {g.size}"
        )
    out = np.full(g.size, math.nan)
    for gamma in np.unique(g):
        cols = np.flatnonzero(g == gamma)
        span = scored_span(v.shape[0], float(gamma), tol)
        if span < 2:
            continue
        target = (1.0 - gamma) * discounted_return(z[:, cols], float(gamma))[:span]
        rmse = np.sqrt(np.mean((v[:span, cols] - target) ** 2, axis=0))
        sd = target.std(axis=0)
        # Spread below the truncation error (tol of the return's scale) is no spread at all.
        floor = tol * np.abs(target).max(axis=0) + 1e-12
        with np.errstate(invalid="ignore", divide="ignore"):
            out[cols] = np.where(sd > floor, rmse / sd, math.nan)
    return out


def per_class_recall(pred: ArrayLike, labels: ArrayLike, n_classes: int) -> FloatArray:
    """Per-class recall, TP / (TP + FN) over labeled ticks; NaN for an absent class.

    The same quantity as :func:`per_class_accuracy` (the paper's name for it), under its usual name.
    """
    return per_class_accuracy(pred, labels, n_classes)


def balanced_accuracy(pred: ArrayLike, labels: ArrayLike, n_classes: int) -> float:
    """Mean recall over the classes present in the labels (Brodersen et al. 2010, balanced accuracy).

    Unlabeled ticks are ignored; NaN when no tick is labeled.
    """
    recall = per_class_accuracy(pred, labels, n_classes)
    present = np.isfinite(recall)
    return float(recall[present].mean()) if present.any() else math.nan


def segments(labels: ArrayLike) -> tuple[IntArray, IntArray]:
    """Start and end (exclusive) of every maximal run of one label, in order, unlabelled runs included."""
    y = np.asarray(labels, dtype=np.int64).ravel()
    if not y.size:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, y[1:] != y[:-1]])
    return starts, np.r_[starts[1:], y.size].astype(np.int64)


def steady_state_mask(labels: ArrayLike, margin: int) -> NDArray[np.bool_]:
    """True on the labelled ticks whose label holds from ``margin`` ticks before to ``margin`` after.

    The window is clipped at the recording's ends (an end is not a change); a change to or from an
    unlabelled tick counts as a change. The other labelled ticks are the transition ticks. This is the
    steady state of the locomotion-mode literature, which scores it apart from the transitions
    (Huang et al. 2011; docs/method.md §6).
    """
    if margin < 0:
        raise ValueError(f"margin must be >= 0 ticks; got {margin}")
    y = np.asarray(labels, dtype=np.int64).ravel()
    steady = np.zeros(y.size, dtype=bool)
    for s, e in zip(*segments(y), strict=True):
        if y[s] == UNLABELED:
            continue
        lo = s if s == 0 else s + margin
        hi = e if e == y.size else e - margin
        steady[lo : max(lo, hi)] = True
    return steady


def _streams(modes: ArrayLike, labels: ArrayLike) -> tuple[IntArray, IntArray]:
    m = np.asarray(modes, dtype=np.int64).ravel()
    y = np.asarray(labels, dtype=np.int64).ravel()
    if m.shape != y.shape:
        raise ValueError(f"modes and labels differ in length: {m.size} vs {y.size}")
    return m, y


def _true_changes(y: IntArray) -> IntArray:
    """Ticks t > 0 with ``y[t-1] != y[t]``, both labeled."""
    prev, cur = y[:-1], y[1:]
    return np.flatnonzero((prev != cur) & (prev != UNLABELED) & (cur != UNLABELED)) + 1


def transition_latencies_s(modes: ArrayLike, labels: ArrayLike, rate_hz: float) -> FloatArray:
    """Per true terrain change, the seconds from the change until the mode first equals the new terrain.

    A true change is a tick t with ``labels[t-1] != labels[t]``, both labeled. The search for tick
    ``k >= t`` with ``modes[k] == labels[t]`` runs up to (not including) the next tick labeled with a
    different terrain (the next true change, or a relabel across unlabeled ticks); the latency is
    ``(k - t) / rate_hz``, NaN if the mode never reaches the terrain within that span.
    """
    if not rate_hz > 0.0:
        raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
    m, y = _streams(modes, labels)
    changes = _true_changes(y)
    out = np.full(changes.size, math.nan)
    for i, t in enumerate(changes):
        rest = y[t:]
        other = np.flatnonzero((rest != y[t]) & (rest != UNLABELED))
        end = t + (int(other[0]) if other.size else rest.size)
        hit = np.flatnonzero(m[t:end] == y[t])
        if hit.size:
            out[i] = hit[0] / rate_hz
    return out


def median_transition_latency_s(modes: ArrayLike, labels: ArrayLike, rate_hz: float) -> float:
    """Median of :func:`transition_latencies_s` over the transitions reached; NaN if none was reached."""
    lat = transition_latencies_s(modes, labels, rate_hz)
    lat = lat[np.isfinite(lat)]
    return float(np.median(lat)) if lat.size else math.nan


def transitions_reached(modes: ArrayLike, labels: ArrayLike) -> float:
    """Fraction of true terrain changes whose new terrain the mode reaches before the next change
    (:func:`transition_latencies_s` finite); NaN if the labels never change."""
    lat = transition_latencies_s(modes, labels, 1.0)
    return float(np.mean(np.isfinite(lat))) if lat.size else math.nan


def false_switches_per_min(modes: ArrayLike, labels: ArrayLike, rate_hz: float) -> float:
    """Switches into a wrong terrain per minute: ticks t > 0 with ``modes[t] != modes[t-1]`` and
    ``modes[t] != labels[t]``, over the recording length ``T / rate_hz / 60``.

    Only labeled ticks are judged, and only labeled ticks count toward the length (for a fully labeled
    recording the length is ``T / rate_hz / 60`` exactly); NaN when no tick is labeled.
    """
    if not rate_hz > 0.0:
        raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
    m, y = _streams(modes, labels)
    labeled = y != UNLABELED
    n_labeled = int(labeled.sum())
    if n_labeled == 0:
        return math.nan
    wrong = (m[1:] != m[:-1]) & (m[1:] != y[1:]) & labeled[1:]
    return float(wrong.sum()) / (n_labeled / rate_hz / 60.0)
