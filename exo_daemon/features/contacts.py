"""Causal foot-contact detection from the montage's own signals (docs/method.md §11).

One tick's values (montage order, physical units, as a :class:`~exo_daemon.sample_set.SampleSet` holds
them) go in; whether a foot made contact on this tick comes out. Nothing looks ahead, so the same
detector can run in the daemon's loop; :func:`detect_contacts` is that loop over a recording.

Per foot, the first source the montage has, in this order:

- **insole**: the foot's pressure zones (``insole_<l|r>_*``), each as a fraction of its range, averaged.
  A contact is the tick the load rises above :data:`INSOLE_ON` after at least :data:`MIN_SWING_S` below
  :data:`INSOLE_OFF` (hysteresis; every zone, not the heel alone, so that toe-first contacts in stair
  descent count).
- **inertial** (``gyro_<l|r><f|s>_*``, ``acc_<l|r><f|s>_*``: foot, else shank; gyroscope before
  accelerometer): the motion magnitude (``|ω|``, or ``| |a| − 1 g |``) must first exceed the swing level
  for :data:`MIN_SWING_S`; the contact is the tick on which it has stayed at the stance level for
  :data:`MIN_REST_S` (a magnitude passing through the stance level mid-swing is not a rest). This is the
  foot (or shank) coming to rest after the swing, a few ticks after the heel strike itself.

A foot's contacts are at least :data:`MIN_STRIDE_S` apart (one per stride). A montage with neither
source has no detector (:meth:`ContactDetector.from_montage` returns ``None``). A missing (NaN) value
counts as no load and no motion.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config.schema import MontageConfig

#: Insole load (mean zone fraction of full scale) that makes a contact, and that ends one.
INSOLE_ON = 0.025
INSOLE_OFF = 0.0125
#: A foot must be off the ground (or swinging) this long before a new contact counts.
MIN_SWING_S = 0.06
#: Inertial: the stance level must hold this long (the tick it is reached counts).
MIN_REST_S = 0.06
#: Two contacts of one foot are at least this far apart.
MIN_STRIDE_S = 0.45
#: Inertial levels, (swing, stance), in deg/s for a gyroscope and g for an accelerometer, per segment.
INERTIAL_LEVELS: dict[tuple[str, str], tuple[float, float]] = {
    ("gyroscope", "f"): (200.0, 60.0),
    ("gyroscope", "s"): (250.0, 100.0),
    ("accelerometer", "f"): (0.5, 0.1),
    ("accelerometer", "s"): (0.4, 0.1),
}
_UNIT_SCALE = {
    "deg/s": 1.0,
    "rad/s": 180.0 / math.pi,
    "g": 1.0,
    "m/s^2": 1.0 / 9.80665,
    "m/s2": 1.0 / 9.80665,
}
#: Terrain names with no steps (no contact marks a safe moment or counts a change's steps in them).
STEPLESS_MODES = frozenset({"standing", "sitting", "sitting_down", "standing_up"})
_INERTIAL_RE = re.compile(r"^(acc|gyro)_([lr])([fs])_[xyz]$")
SIDES = ("l", "r")


def stepless_indices(terrains: Sequence[str]) -> frozenset[int]:
    """The indices of the :data:`STEPLESS_MODES` in ``terrains``."""
    return frozenset(i for i, name in enumerate(terrains) if name in STEPLESS_MODES)


@dataclass(frozen=True, slots=True)
class FootSource:
    """Where one foot's contacts come from: montage columns, their scale and the two levels."""

    kind: str  # "insole" | "gyroscope" | "accelerometer"
    columns: tuple[int, ...]
    lo: tuple[float, ...]  # insole: each zone's range minimum; inertial: 0
    scale: tuple[float, ...]  # insole: 1 / range; inertial: unit → deg/s or g
    on: float  # insole: contact level; inertial: swing level
    off: float  # insole: unloaded level; inertial: stance level

    def level(self, values: NDArray[np.float64]) -> float:
        """Insole load, or inertial motion magnitude, of one tick (NaN → 0)."""
        v = np.nan_to_num(values[list(self.columns)], nan=0.0)
        x = (v - np.asarray(self.lo)) * np.asarray(self.scale)
        if self.kind == "insole":
            return float(np.mean(x))
        mag = float(np.sqrt(np.sum(x * x)))
        if self.kind == "accelerometer":
            return abs(mag - 1.0) if mag > 0.0 else 0.0
        return mag


def foot_sources(montage: MontageConfig) -> tuple[FootSource | None, FootSource | None]:
    """The (left, right) foot's source in this montage (the module docstring's order), or None."""
    sig = montage.signals
    out: list[FootSource | None] = []
    for side in SIDES:
        zones = [i for i, s in enumerate(sig) if s.kind == "insole" and s.name.startswith(f"insole_{side}_")]
        if zones:
            out.append(
                FootSource("insole", tuple(zones), tuple(sig[i].min for i in zones),
                           tuple(1.0 / (sig[i].max - sig[i].min) for i in zones), INSOLE_ON, INSOLE_OFF)
            )  # fmt: skip
            continue
        out.append(_inertial(montage, side))
    return out[0], out[1]


def _inertial(montage: MontageConfig, side: str) -> FootSource | None:
    for segment in ("f", "s"):
        for kind in ("gyroscope", "accelerometer"):
            cols = [
                i
                for i, s in enumerate(montage.signals)
                if s.kind == kind
                and (m := _INERTIAL_RE.match(s.name))
                and m.group(2) == side
                and m.group(3) == segment
            ]
            units = {montage.signals[i].unit for i in cols}
            if len(cols) == 3 and len(units) == 1 and (unit := units.pop()) in _UNIT_SCALE:
                swing, stance = INERTIAL_LEVELS[(kind, segment)]
                return FootSource(kind, tuple(cols), (0.0,) * 3, (_UNIT_SCALE[unit],) * 3, swing, stance)
    return None


class ContactDetector:
    """Tick-by-tick foot contacts (the module docstring's rules); :meth:`update` once per tick."""

    def __init__(self, sources: Sequence[FootSource | None], rate_hz: float) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0; got {rate_hz}")
        self.sources = tuple(sources)
        self._min_swing = max(1, round(MIN_SWING_S * rate_hz))
        self._min_stride = max(1, round(MIN_STRIDE_S * rate_hz))
        self._min_rest = max(1, round(MIN_REST_S * rate_hz))
        self.reset()

    @staticmethod
    def from_montage(montage: MontageConfig, rate_hz: float) -> ContactDetector | None:
        """The montage's detector; None when no foot has a usable signal."""
        sources = foot_sources(montage)
        return None if all(s is None for s in sources) else ContactDetector(sources, rate_hz)

    def reset(self) -> None:
        n = len(self.sources)
        self._swing = [0] * n  # consecutive ticks off the ground / swinging
        self._rest = [0] * n  # consecutive ticks at the stance level (inertial)
        self._armed = [False] * n  # a swing long enough has happened since the last contact
        self._since = [self._min_stride] * n  # ticks since the foot's last contact

    def update(self, values: NDArray[np.float64]) -> tuple[bool, ...]:
        """Per foot (left, right): a contact on this tick."""
        out = []
        for i, src in enumerate(self.sources):
            self._since[i] += 1
            if src is None:
                out.append(False)
                continue
            x = src.level(values)
            swinging = x < src.off if src.kind == "insole" else x > src.on
            self._swing[i] = self._swing[i] + 1 if swinging else 0
            if self._swing[i] >= self._min_swing:
                self._armed[i] = True
            if src.kind == "insole":
                landed = x > src.on
            else:
                self._rest[i] = self._rest[i] + 1 if x < src.off else 0
                landed = self._rest[i] >= self._min_rest
            hit = self._armed[i] and landed and self._since[i] >= self._min_stride
            if hit:
                self._armed[i], self._since[i] = False, 0
            out.append(hit)
        return tuple(out)


def detect_contacts(
    montage: MontageConfig, values: NDArray[np.float64], rate_hz: float
) -> NDArray[np.bool_] | None:
    """``[T, 2]`` per-foot contacts of a recording (``values[T, n]``, montage units), by the causal
    :class:`ContactDetector` tick after tick; None when the montage has no usable signal."""
    det = ContactDetector.from_montage(montage, rate_hz)
    if det is None:
        return None
    v = np.asarray(values, dtype=np.float64)
    return np.array([det.update(row) for row in v], dtype=bool).reshape(v.shape[0], 2)
