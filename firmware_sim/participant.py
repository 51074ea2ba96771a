"""Simulated participants: seeded per-person gait parameters and per-person terrain patterns.

A person differs from the population in global factors (stride frequency, body weight, knee range,
electrode gains) and, per terrain, in how each group of signals changes: EMG burst amplitude, timing and
width, insole loading weights and timing, knee-flexion amplitude and phase, cadence
(:func:`firmware_sim.terrain.perturb`). The per-terrain part is a domain shift that no per-signal
normalization removes, so a classifier trained on other people meets patterns it has not seen
(leave-one-participant-out evaluation measures generalization, not only recalibration).
"""

from __future__ import annotations

import dataclasses
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from .terrain import MUSCLES, PROFILES, Spread, TerrainProfile, perturb, profile

SPREAD = Spread()
"""How far one person's terrain patterns lie from the typical ones (the default for :func:`participant`)."""

_PERSON_SHARE = 0.5
"""Part of each deviation's variance that is the person's own style on every terrain (the rest is drawn
per terrain): people keep a style across tasks, and adapt to each task in their own way."""


@dataclass(frozen=True, slots=True)
class Participant:
    """One person: stride frequency, body-weight and knee-range factors, EMG gains per muscle and side,
    and the person's own pattern of every terrain (``profiles``; empty: the typical patterns)."""

    number: int
    stride_hz: float  # strides per second on level ground (≈ 1 s gait cycles)
    weight: float  # insole pressure factor
    knee_range: float  # knee flexion factor
    knee_offset: float  # deg, goniometer mounting offset
    emg_gain: NDArray[np.float64]  # shape (2, 6): side × muscle (electrode placement, tissue)
    speed_sd: float  # stride-to-stride speed variation
    emg_noise: float  # relative envelope noise
    seed: int
    profiles: Mapping[str, TerrainProfile] = field(default_factory=lambda: MappingProxyType({}))

    def profile(self, terrain: str) -> TerrainProfile:
        """This person's pattern of ``terrain`` (the typical one if the person has none of their own)."""
        own = self.profiles.get(terrain)
        return own if own is not None else profile(terrain)


def _scaled(spread: Spread, k: float) -> Spread:
    return Spread(**{f.name: getattr(spread, f.name) * k for f in dataclasses.fields(spread)})


def terrain_profiles(number: int, spread: Spread = SPREAD) -> dict[str, TerrainProfile]:
    """Participant ``number``'s pattern of every terrain, deterministic in ``number``.

    Each deviation is the sum of a person-wide part (the same variates on every terrain) and a
    per-terrain part, each of half the variance of ``spread``; a terrain's variates come from a
    generator seeded by (number, terrain name), so adding a terrain changes no other.
    """
    person = _scaled(spread, _PERSON_SHARE**0.5)
    own = _scaled(spread, (1.0 - _PERSON_SHARE) ** 0.5)
    out = {}
    for name, base in PROFILES.items():
        styled = perturb(base, np.random.default_rng([number, 0x57E]), person)
        out[name] = perturb(styled, np.random.default_rng([number, 0x7E4, zlib.crc32(name.encode())]), own)
    return out


def participant(number: int, spread: Spread | None = SPREAD) -> Participant:
    """Participant ``number`` (any int ≥ 0): the same number always gives the same person.

    ``spread=None`` gives the person the typical terrain patterns (only the global factors differ).
    """
    if number < 0:
        raise ValueError(f"participant number must be >= 0, got {number}")
    rng = np.random.default_rng([number, 0x5E7])
    profiles = {} if spread is None else terrain_profiles(number, spread)
    return Participant(
        number=number,
        stride_hz=float(rng.uniform(0.85, 1.1)),
        weight=float(rng.uniform(0.8, 1.25)),
        knee_range=float(rng.uniform(0.88, 1.12)),
        knee_offset=float(rng.normal(0.0, 2.0)),
        emg_gain=np.exp(rng.normal(0.0, 0.3, size=(2, len(MUSCLES)))),
        speed_sd=float(rng.uniform(0.03, 0.07)),
        emg_noise=float(rng.uniform(0.2, 0.35)),
        seed=int(rng.integers(0, 2**31)),
        profiles=MappingProxyType(profiles),
    )
