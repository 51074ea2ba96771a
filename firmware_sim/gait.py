"""The pure signal generator: per-tick physical values of the 30-signal montage plus ground truth.

Deterministic given (scenario, participant, seed). Both legs follow one stride phase, half a stride
apart; each stride draws a speed change (AR(1)) and amplitude jitter. Knee flexion is a stance and a
swing bump; insole zones load heel → midfoot → metatarsals → toes through stance; EMG envelopes burst at
their gait phases (TA at heel strike and swing, GM/SOL at push-off, VL/RF in loading, BF in late swing).
At a terrain change the pattern blends from the old to the new profile over the scenario's transition.
Each participant walks with their own version of every terrain's profile (burst timing and widths,
loading weights and timing, knee amplitudes and phases, cadence: :mod:`firmware_sim.participant`) and,
by default, their own order and lengths of the scenario's segments.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .participant import Participant
from .scenario import Scenario
from .terrain import MUSCLES, TerrainProfile

SIDES = ("l", "r")
ZONES = ("hallux", "toes", "met1", "met3", "met5", "midfoot", "heel_med", "heel_lat")
MEDIAL = np.array([1.0, 0.0, 1.0, 0.0, -1.0, 0.0, 1.0, -1.0])  # +1 medial, −1 lateral
EMG_PEAK_UV = np.array([170.0, 210.0, 180.0, 130.0, 80.0, 110.0])
SIGNAL_NAMES: tuple[str, ...] = (
    *(f"emg_{s}_{m}" for s in SIDES for m in MUSCLES),
    *(f"insole_{s}_{z}" for s in SIDES for z in ZONES),
    "knee_l",
    "knee_r",
)


@dataclass(frozen=True, slots=True)
class Tick:
    """One 33 Hz tick: physical values in :data:`SIGNAL_NAMES` order and the true terrain index."""

    step: int
    t: float
    values: NDArray[np.float64]
    terrain: int
    phase: float  # left-leg stride phase in [0, 1)
    #: (left, right): that foot's initial contact (phase 0 of its stride, the start of its stance)
    #: fell in the interval since the previous tick; the ground truth of a foot-contact detector
    contacts: tuple[bool, bool] = (False, False)


def _bump(phase: float, center: float, width: float) -> float:
    d = (phase - center + 0.5) % 1.0 - 0.5
    return float(np.exp(-0.5 * (d / width) ** 2))


def _leg(
    p: TerrainProfile, who: Participant, side: int, phase: float, amp: NDArray[np.float64]
) -> list[float]:
    """EMG (6), insole (8) and knee (1) of one leg; ``amp`` = per-stride factors (speed, emg, press, knee)."""
    sign = 1.0 - 2.0 * side  # left +1 (outer leg in the turn), right −1
    lean = 1.0 + sign * p.asym
    speed, emg_j, press_j, knee_j = amp
    b = _bump
    at, wd = p.emg_at, p.emg_width
    emg_shape = (
        b(phase, 0.02 + at[0], 0.06 * wd[0]) + 0.8 * b(phase, 0.75 + at[0], 0.1 * wd[0]),
        b(phase, 0.45 + at[1], 0.08 * wd[1]),
        b(phase, 0.42 + at[2], 0.1 * wd[2]),
        b(phase, p.vl_at + at[3], 0.08 * wd[3]),
        0.7 * b(phase, 0.08 + at[4], 0.06 * wd[4]) + 0.6 * b(phase, 0.6 + at[4], 0.06 * wd[4]),
        b(phase, 0.9 + at[5], 0.07 * wd[5]) + 0.5 * b(phase, 0.05 + at[5], 0.06 * wd[5]),
    )
    emg = [
        (EMG_PEAK_UV[m] * p.emg[m] * who.emg_gain[side, m] * emg_shape[m] * lean**0.5 * speed**1.5 + 8.0)
        * emg_j
        + p.co_contraction
        for m in range(len(MUSCLES))
    ]
    in_stance = phase < p.stance
    load = who.weight * speed**0.5 * press_j * (1.0 + 0.5 * sign * p.asym)
    c, la = p.contact_at, p.load_at
    groups = {
        "heel": 230.0 * p.heel * b(phase, c + la[0], 0.06),
        "mid": 90.0 * p.mid * b(phase, c + 0.17 + la[1], 0.08),
        "met": 200.0 * p.met * b(phase, c + 0.33 + la[2], 0.07),
        "toe": 150.0 * p.toe * b(phase, c + 0.44 + la[3], 0.05),
    }
    zone_group = ("toe", "toe", "met", "met", "met", "mid", "heel", "heel")
    ml = 0.35 * sign * p.asym
    insole = [
        load * groups[g] * (1.0 + ml * MEDIAL[i]) if in_stance else 0.0 for i, g in enumerate(zone_group)
    ]
    knee = who.knee_offset + who.knee_range * knee_j * (
        3.0
        + p.knee_stance * b(phase, p.knee_stance_at, 0.09)
        + p.knee_swing * lean * speed**0.5 * b(phase, p.knee_swing_at, 0.1)
    )
    return [*emg, *insole, knee]


def _values(
    p: TerrainProfile, who: Participant, phase: float, amp: NDArray[np.float64]
) -> NDArray[np.float64]:
    left = _leg(p, who, 0, phase, amp[0])
    right = _leg(p, who, 1, (phase + 0.5) % 1.0, amp[1])
    return np.array([*left[:6], *right[:6], *left[6:14], *right[6:14], left[14], right[14]])


def simulate(
    scenario: Scenario,
    who: Participant,
    terrains: Sequence[str],
    rate_hz: float = 33.0,
    seed: int = 0,
    *,
    shuffle: bool = True,
) -> Iterator[Tick]:
    """Ticks of ``scenario`` walked by ``who``; ``terrain`` indexes ``terrains`` (the config's list).

    With ``shuffle`` (the default) the person walks their own version of the scenario
    (:meth:`Scenario.shuffled`, seeded by the participant): the segments of each repeat in another
    order and of other lengths, so that participants do not share one terrain timeline. ``shuffle=False``
    walks the scenario as written. ``seed`` draws the noise and the stride-to-stride variation.
    """
    index = {t: i for i, t in enumerate(terrains)}
    for seg in scenario.segments:
        if seg.terrain not in index:
            raise ValueError(
                f"scenario {scenario.name!r}: terrain {seg.terrain!r} is not in {list(terrains)}"
            )
        who.profile(seg.terrain)  # unknown terrain names fail here, before the first tick
    if shuffle:
        scenario = scenario.shuffled(who.seed)
    rng = np.random.default_rng([who.seed, seed])
    dt = 1.0 / rate_hz
    phase, speed = 0.0, 0.0
    struck = (True, False)  # the recording opens on the left foot's contact
    amp = np.ones((2, 4))
    step = 0
    prev = who.profile(scenario.segments[0].terrain)
    for seg in scenario.segments:
        cur = who.profile(seg.terrain)
        seg_steps = round(seg.duration_s * rate_hz)
        blend_steps = max(1, round(scenario.transition_s * rate_hz))
        for k in range(seg_steps):
            w = min(1.0, (k + 1) / blend_steps) if prev is not cur else 1.0
            vals = _values(cur, who, phase, amp)
            if w < 1.0:
                vals = w * vals + (1.0 - w) * _values(prev, who, phase, amp)
            noise = rng.normal(0.0, 1.0, size=vals.shape)
            vals[:12] *= np.maximum(0.0, 1.0 + who.emg_noise * noise[:12])
            vals[12:28] = np.maximum(0.0, vals[12:28] + 3.0 * noise[12:28])
            vals[28:] += 0.8 * noise[28:]
            yield Tick(step, step * dt, vals, index[seg.terrain], phase, struck)
            step += 1
            cadence = w * cur.cadence + (1.0 - w) * prev.cadence
            before = phase
            phase += dt * who.stride_hz * cadence * (1.0 + speed)
            # the right leg runs half a stride behind: its phase 0 is the left's 0.5
            struck = (phase >= 1.0, before < 0.5 <= phase)
            if phase >= 1.0:
                phase -= 1.0
                var = w * cur.variability + (1.0 - w) * prev.variability
                speed = 0.8 * speed + rng.normal(0.0, who.speed_sd)
                jitter = np.exp(rng.normal(0.0, 0.06 * var, size=(2, 3)))
                amp = np.concatenate([np.full((2, 1), 1.0 + speed), jitter], axis=1)
        prev = cur


def values_by_name(tick: Tick, names: Sequence[str]) -> NDArray[np.float64]:
    """The tick's values reordered to ``names`` (a montage); names the simulator lacks are an error."""
    pos = {n: i for i, n in enumerate(SIGNAL_NAMES)}
    missing = [n for n in names if n not in pos]
    if missing:
        raise ValueError(f"the simulator does not generate {missing}")
    return tick.values[[pos[n] for n in names]]
