"""Terrain changes as the measure (docs/method.md §6, §11): how soon, in seconds and in foot contacts.

A scored change is a tick ``t`` where the label turns from one terrain to another (both labelled) and
the new label then lasts at least :data:`MIN_NEW_LABEL_S`. It is decided on the first tick ``k ≥ t``
of that run on which the mode equals the new label (never reached: not within the run). Its latency
is ``(k − t) / rate``; its gait-event latency is the number of foot contacts (any foot, the causal
:mod:`exo_daemon.features.contacts` detector) on ticks ``t … k − 1``: the contacts made on the new
terrain before the controller decided it. Decided by the second contact means at most one such
contact. A change into a mode without steps (:data:`STEPLESS_MODES`), a montage with no contact
signal, or a new run in which the detector found fewer than :data:`MIN_CONTACT_RATE_HZ` contacts a
second (it is not seeing these steps, as in running at 33 Hz from an inertial sensor: the count would
flatter) has seconds only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from exo_daemon.config import Config
from exo_daemon.features.contacts import STEPLESS_MODES as STEPLESS_MODES  # a change into one: seconds only
from exo_daemon.features.contacts import detect_contacts
from exo_daemon.features.contacts import stepless_indices as stepless_indices
from exo_daemon.state.normalize import Normalizer

from . import metrics

MIN_NEW_LABEL_S = 1.0
WITHIN_S = 0.5  # the share of changes decided within this many seconds
BY_CONTACT = 2  # ... and by this foot contact on the new terrain
#: Both feet together make about two contacts a second in walking; below this the detector is blind.
MIN_CONTACT_RATE_HZ = 0.75
STEADY_STATE_S = 1.0  # a tick this close to a label change is a transition tick (docs/method.md §6)
#: The per-participant summary fields (:func:`transition_metrics`), in report order.
FIELDS = (
    "n_changes",
    "latency_s_median",
    "contacts_before_median",
    "by_second_contact",
    "within_0_5_s",
    "never_reached",
    "false_switches_per_min_steady",
    "false_switches_per_min_transition",
)


def recording_contacts(config: Config, states: ArrayLike) -> NDArray[np.bool_] | None:
    """Per tick, a contact of either foot, from a recording's normalized states; None without a signal."""
    phys = Normalizer(config.montage).to_physical(np.asarray(states, dtype=np.float64))
    feet = detect_contacts(config.montage, phys, config.loop.rate_hz)
    return None if feet is None else np.asarray(feet.any(axis=1), dtype=bool)


def scored_changes(
    labels: ArrayLike, rate_hz: float, mask: NDArray[np.bool_] | None = None
) -> list[tuple[int, int]]:
    """``(t, end)`` of every scored change: the change tick and the end (exclusive) of the new label's run.

    With ``mask``, only changes whose first new tick is in it.
    """
    y = np.asarray(labels, dtype=np.int64).ravel()
    need = max(1, round(MIN_NEW_LABEL_S * rate_hz))
    out: list[tuple[int, int]] = []
    for s, e in zip(*metrics.segments(y), strict=True):
        if s == 0 or y[s] == metrics.UNLABELED or y[s - 1] == metrics.UNLABELED or e - s < need:
            continue
        if mask is None or mask[s]:
            out.append((int(s), int(e)))
    return out


def transition_metrics(
    modes: ArrayLike, labels: ArrayLike, rate_hz: float, contacts: ArrayLike | None,
    stepless: frozenset[int] = frozenset(), mask: NDArray[np.bool_] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The change figures of one mode stream (raw votes or the gate) against its labels.

    ``contacts[T]``: per tick, a foot contact (None: no detector). ``mask``: the scored ticks (split's
    held-out ones); changes start in it and false switches are counted on it. The false switches
    (:func:`.metrics.false_switches_per_min`'s) are per minute of labelled steady-state ticks (at least
    :data:`STEADY_STATE_S` from every change) and per minute of the other labelled ticks.
    """
    if not rate_hz > 0.0:
        raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
    m = np.asarray(modes, dtype=np.int64).ravel()
    y = np.asarray(labels, dtype=np.int64).ravel()
    if m.shape != y.shape:
        raise ValueError(f"modes and labels differ in length: {m.size} vs {y.size}")
    c = None if contacts is None else np.asarray(contacts, dtype=bool).ravel()
    if c is not None and c.shape != y.shape:
        raise ValueError(f"contacts and labels differ in length: {c.size} vs {y.size}")
    changes = []
    for t, end in scored_changes(y, rate_hz, mask):
        hit = np.flatnonzero(m[t:end] == y[t])
        k = t + int(hit[0]) if hit.size else None
        before: float | None = None
        seen = c is not None and np.count_nonzero(c[t:end]) >= MIN_CONTACT_RATE_HZ * (end - t) / rate_hz
        if c is not None and int(y[t]) not in stepless and seen:
            before = float(np.count_nonzero(c[t:k])) if k is not None else math.nan
        changes.append({
            "tick": t, "from": int(y[t - 1]), "to": int(y[t]),
            "latency_s": (k - t) / rate_hz if k is not None else math.nan, "contacts_before": before,
        })  # fmt: skip
    lat = np.array([ch["latency_s"] for ch in changes], dtype=np.float64)
    gait = np.array([ch["contacts_before"] for ch in changes if ch["contacts_before"] is not None])
    reached = lat[np.isfinite(lat)]
    gait_reached = gait[np.isfinite(gait)]
    steady_fs, trans_fs = _false_switches(m, y, rate_hz, mask)
    return {
        "n_changes": len(changes),
        "n_changes_with_contacts": int(gait.size),
        "latency_s_median": float(np.median(reached)) if reached.size else math.nan,
        "contacts_before_median": float(np.median(gait_reached)) if gait_reached.size else math.nan,
        "by_second_contact": float(np.mean(gait <= BY_CONTACT - 1)) if gait.size else math.nan,
        "within_0_5_s": float(np.mean(lat <= WITHIN_S)) if lat.size else math.nan,
        "never_reached": float(np.mean(~np.isfinite(lat))) if lat.size else math.nan,
        "false_switches_per_min_steady": steady_fs,
        "false_switches_per_min_transition": trans_fs,
        "changes": changes,
    }


def _false_switches(
    m: NDArray[np.int64], y: NDArray[np.int64], rate_hz: float, mask: NDArray[np.bool_] | None
) -> tuple[float, float]:
    steady = metrics.steady_state_mask(y, round(STEADY_STATE_S * rate_hz))
    scored = y != metrics.UNLABELED
    if mask is not None:
        scored &= mask
    wrong = np.zeros(y.size, dtype=bool)
    wrong[1:] = (m[1:] != m[:-1]) & (m[1:] != y[1:])
    out = []
    for part in (steady, ~steady):
        n = int(np.count_nonzero(scored & part))
        out.append(float(np.count_nonzero(wrong & scored & part)) / (n / rate_hz / 60.0) if n else math.nan)
    return out[0], out[1]
