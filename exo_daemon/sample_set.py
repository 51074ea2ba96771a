"""The sample set: one tick's snapshot of every sensor channel, as the ingest hands it to the pipeline.

Ingest keeps the latest value per channel (sample-and-hold) and the health of the bus; once per tick it
freezes both into a :class:`SampleSet`. The pipeline reads ``values``; the safety layer reads the rest.
Values are in the montage's physical units, in montage order; NaN means "no valid value yet".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

LABEL_MAX_AGE_S = 1.0
"""A selection older than this is no label: the daemon does not learn from it, nor does training."""


@dataclass(frozen=True, slots=True)
class BusHealth:
    """CAN-side counters since the previous tick (deltas), plus the bus state now."""

    counter_gaps: int = 0  # frames missed, from rolling-counter jumps
    duplicates: int = 0  # frames whose counter repeated the previous one
    checksum_errors: int = 0
    decode_errors: int = 0  # unknown id, wrong length, undecodable payload
    error_frames: int = 0  # CAN error frames seen
    out_of_range: int = 0  # decoded values outside the signal's physical range (dropped)
    node_resets: int = 0  # heartbeat says a node restarted
    bus_state: str = "active"  # "active" | "passive" | "bus_off" | "down"
    dropped_rx: int = 0  # frames dropped because the bounded receive queue was full
    invalid_values: int = 0  # values a node sent as "invalid" (its NaN; dropped, the channel holds)
    frames_rx: int = 0  # frames received (any id, valid or not)


@dataclass(frozen=True, slots=True)
class SampleSet:
    """One tick of sensor data.

    ``values[i]`` and ``age_s[i]`` belong to montage signal ``i``; ``age_s`` is the time since that channel
    last received a valid value (``inf`` if never). ``mode_selection`` is the index (into the config's
    terrains) of the user's latest manual selection, ``None`` if there has been none.
    """

    t: float
    values: NDArray[np.float64]
    age_s: NDArray[np.float64]
    mode_selection: int | None = None
    mode_selection_age_s: float = math.inf
    health: BusHealth = field(default_factory=BusHealth)
    unchanged_s: NDArray[np.float64] | None = None  # per channel: time since its value last changed

    @staticmethod
    def from_values(
        t: float, values: NDArray[np.float64] | list[float], label: int | None = None
    ) -> SampleSet:
        """A fresh, healthy sample set (every channel just updated) — for replay, evaluation and tests."""
        v = np.asarray(values, dtype=np.float64)
        return SampleSet(
            t=t,
            values=v,
            age_s=np.zeros_like(v),
            mode_selection=label,
            mode_selection_age_s=0.0 if label is not None else math.inf,
        )
