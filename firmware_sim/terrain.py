"""Per-terrain gait profiles: how each of the paper's 7 terrains bends the level-walking pattern.

Shapes follow textbook gait biomechanics (Winter; stair/ramp studies): stairs need large knee flexion
and quadriceps effort, descent loads the forefoot first, ramps shift stance flexion and heel/forefoot
load only a little — so ramps overlap level walking as in the paper's confusions (Table 1) — and turns
are an asymmetry between the legs. Numbers are multipliers on the level pattern unless stated.

:data:`PROFILES` is the population's typical pattern; :func:`perturb` gives one person's version of a
terrain, since people differ in how they adapt to each terrain, not only by a global scale: gait
kinematics and EMG timing vary between individuals per task (Winter 1991, The Biomechanics and Motor
Control of Human Gait; Hof et al. 2002, "Speed dependence of averaged EMG profiles in walking"). Those
per-terrain differences are what a classifier trained on other people has to generalize over.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

MUSCLES = ("ta", "gm", "sol", "vl", "rf", "bf")


@dataclass(frozen=True, slots=True)
class TerrainProfile:
    """Gait pattern of one terrain (phase 0 = heel strike of that leg, stance ends at ``stance``)."""

    cadence: float = 1.0  # stride-frequency factor
    variability: float = 1.0  # stride-to-stride jitter factor
    knee_stance: float = 18.0  # deg, loading-response flexion peak
    knee_stance_at: float = 0.12  # phase of that peak
    knee_swing: float = 60.0  # deg, swing flexion peak
    knee_swing_at: float = 0.72
    stance: float = 0.62  # stance fraction of the stride
    heel: float = 1.0  # insole zone-group weights
    mid: float = 1.0
    met: float = 1.0
    toe: float = 1.0
    contact_at: float = 0.08  # phase of first loading (heel strike; forefoot in stair descent)
    emg: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    emg_at: tuple[float, float, float, float, float, float] = (0.0,) * 6  # phase shift of each burst
    emg_width: tuple[float, float, float, float, float, float] = (1.0,) * 6  # burst-width factors
    vl_at: float = 0.08  # phase of the vastus lateralis burst
    asym: float = 0.0  # turning: left leg (outer) × (1 + asym), right leg (inner) × (1 − asym)
    co_contraction: float = 0.0  # µV added to every muscle (uneven ground stiffens the joints)
    load_at: tuple[float, float, float, float] = (0.0,) * 4  # heel, mid, met, toe loading-time shifts


PROFILES: dict[str, TerrainProfile] = {
    "even_ground": TerrainProfile(),
    "uneven_ground": TerrainProfile(
        cadence=0.95,
        variability=2.2,
        knee_stance=21.0,
        knee_swing=64.0,
        mid=1.1,
        emg=(1.2, 1.1, 1.15, 1.15, 1.05, 1.15),
        co_contraction=25.0,
    ),
    "stairs_up": TerrainProfile(
        cadence=0.8,
        knee_stance=58.0,
        knee_stance_at=0.02,
        knee_swing=92.0,
        knee_swing_at=0.7,
        stance=0.65,
        heel=0.35,
        mid=0.9,
        met=1.3,
        toe=1.2,
        contact_at=0.12,
        emg=(1.2, 1.5, 1.6, 2.8, 1.5, 1.3),
        vl_at=0.12,
    ),
    "stairs_down": TerrainProfile(
        cadence=0.85,
        knee_stance=70.0,
        knee_stance_at=0.45,
        knee_swing=88.0,
        knee_swing_at=0.75,
        stance=0.6,
        heel=0.4,
        met=1.35,
        toe=1.3,
        contact_at=0.3,
        emg=(1.4, 1.2, 1.4, 2.2, 1.2, 1.0),
        vl_at=0.28,
    ),
    "ramp_up": TerrainProfile(
        cadence=0.96,
        knee_stance=24.0,
        knee_stance_at=0.08,
        knee_swing=63.0,
        heel=0.85,
        met=1.12,
        toe=1.1,
        emg=(1.05, 1.25, 1.25, 1.25, 1.05, 1.1),
    ),
    "ramp_down": TerrainProfile(
        cadence=1.0,
        knee_stance=25.0,
        knee_stance_at=0.16,
        knee_swing=58.0,
        heel=1.15,
        met=0.92,
        toe=0.92,
        emg=(1.2, 0.9, 0.95, 1.3, 1.1, 1.0),
        vl_at=0.14,
    ),
    "turn": TerrainProfile(cadence=0.92, variability=1.3, knee_swing=57.0, asym=0.16),
}


def profile(terrain: str) -> TerrainProfile:
    """The profile of a terrain name; unknown names are a clear error."""
    try:
        return PROFILES[terrain]
    except KeyError:
        raise ValueError(f"unknown terrain {terrain!r}; known: {', '.join(PROFILES)}") from None


@dataclass(frozen=True, slots=True)
class Spread:
    """Standard deviations of one person's deviations from a terrain's typical pattern.

    Log-normal for factors (``*_log``), normal for phases (fractions of the stride) and degrees.
    """

    cadence_log: float = 0.03
    knee_log: float = 0.07
    knee_at: float = 0.015
    stance: float = 0.01
    zone_log: float = 0.11
    contact_at: float = 0.012
    load_at: float = 0.012
    emg_log: float = 0.18
    emg_at: float = 0.02
    emg_width_log: float = 0.11
    co_contraction_log: float = 0.25
    asym: float = 0.025


def _clip(x: float, lo: float, hi: float) -> float:
    return float(min(hi, max(lo, x)))


def perturb(p: TerrainProfile, rng: np.random.Generator, spread: Spread) -> TerrainProfile:
    """One person's version of the terrain pattern ``p``: every group of signals shifted on its own.

    Draws a fixed number of variates in a fixed order, so a generator seeded per (person, terrain)
    always gives the same person the same pattern. Phases and fractions stay inside the stride.
    """
    s = spread

    def fac(sd: float, size: int | None = None) -> NDArray[np.float64]:
        return np.exp(rng.normal(0.0, sd, size=size))

    cad = float(fac(s.cadence_log))
    knee = fac(s.knee_log, 2)
    knee_at = rng.normal(0.0, s.knee_at, size=2)
    stance = float(rng.normal(0.0, s.stance))
    zones = fac(s.zone_log, 4)
    contact = float(rng.normal(0.0, s.contact_at))
    load_at = rng.normal(0.0, s.load_at, size=4)
    emg = fac(s.emg_log, 6)
    emg_at = rng.normal(0.0, s.emg_at, size=6)
    emg_w = fac(s.emg_width_log, 6)
    vl_at = float(rng.normal(0.0, s.emg_at))
    cc = float(fac(s.co_contraction_log))
    asym = float(rng.normal(0.0, s.asym)) if p.asym else 0.0
    return dataclasses.replace(
        p,
        cadence=p.cadence * cad,
        knee_stance=p.knee_stance * float(knee[0]),
        knee_stance_at=_clip(p.knee_stance_at + float(knee_at[0]), 0.0, 0.5),
        knee_swing=p.knee_swing * float(knee[1]),
        knee_swing_at=_clip(p.knee_swing_at + float(knee_at[1]), 0.6, 0.85),
        stance=_clip(p.stance + stance, 0.55, 0.7),
        heel=p.heel * float(zones[0]),
        mid=p.mid * float(zones[1]),
        met=p.met * float(zones[2]),
        toe=p.toe * float(zones[3]),
        contact_at=_clip(p.contact_at + contact, 0.02, 0.35),
        load_at=tuple(float(a + d) for a, d in zip(p.load_at, load_at, strict=True)),  # type: ignore[arg-type]
        emg=tuple(float(a * f) for a, f in zip(p.emg, emg, strict=True)),  # type: ignore[arg-type]
        emg_at=tuple(float(a + d) for a, d in zip(p.emg_at, emg_at, strict=True)),  # type: ignore[arg-type]
        emg_width=tuple(float(a * f) for a, f in zip(p.emg_width, emg_w, strict=True)),  # type: ignore[arg-type]
        vl_at=_clip(p.vl_at + vl_at, 0.0, 0.35),
        co_contraction=p.co_contraction * cc,
        asym=max(0.0, p.asym + asym),
    )
