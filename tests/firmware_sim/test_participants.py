"""Participants differ in more than global scalings: own terrain patterns, own scenario order and lengths."""

from __future__ import annotations

from collections import Counter
from functools import cache

import numpy as np
import pytest
from numpy.typing import NDArray

from exo_daemon.config import default_config
from firmware_sim import load_scenario, participant, simulate
from firmware_sim.participant import Participant
from firmware_sim.scenario import DURATION_JITTER, Scenario
from firmware_sim.terrain import PROFILES

CFG = default_config()


def _rounds(scen: Scenario) -> list[tuple[tuple[str, float], ...]]:
    size = len(scen.segments) // scen.repeat
    return [
        tuple((s.terrain, s.duration_s) for s in scen.segments[r * size : (r + 1) * size])
        for r in range(scen.repeat)
    ]


def test_each_participant_walks_the_rounds_in_their_own_order_and_lengths() -> None:
    paper = load_scenario("paper")
    assert paper.repeat == 3
    a, b = paper.shuffled(participant(11).seed), paper.shuffled(participant(12).seed)
    terrains = [[s.terrain for s in x.segments] for x in (paper, a, b)]
    assert terrains[1] != terrains[0] and terrains[2] != terrains[0] and terrains[1] != terrains[2]
    durations = [[s.duration_s for s in x.segments] for x in (paper, a, b)]
    assert sorted(durations[1]) != sorted(durations[0]) and sorted(durations[1]) != sorted(durations[2])
    lo, hi = DURATION_JITTER
    for shuffled in (a, b):
        assert shuffled.repeat == paper.repeat and shuffled.transition_s == paper.transition_s
        for orig, new in zip(_rounds(paper), _rounds(shuffled), strict=True):
            # every round keeps each of its segments, only reordered and of jittered length
            assert Counter(t for t, _ in orig) == Counter(t for t, _ in new)
            assert lo * sum(d for _, d in orig) <= sum(d for _, d in new) <= hi * sum(d for _, d in orig)
            for terrain in set(t for t, _ in orig):
                want = sorted(d for t, d in orig if t == terrain)
                got = sorted(d for t, d in new if t == terrain)
                assert lo * min(want) <= min(got) and max(got) <= hi * max(want)
    # the round order is a permutation per round, not one order repeated
    assert len({tuple(t for t, _ in r) for r in _rounds(a)}) > 1


@cache
def _ticks(number: int, shuffle: bool = True, typical: bool = False) -> tuple[NDArray[np.float64], ...]:
    who = participant(number, None) if typical else participant(number)
    ticks = list(simulate(load_scenario("default"), who, CFG.terrains, shuffle=shuffle))
    return (
        np.array([t.values for t in ticks]),
        np.array([t.terrain for t in ticks]),
        np.array([t.phase for t in ticks]),
    )


@pytest.mark.parametrize("number", [0, 11, 20, 12_345])
def test_the_simulated_walk_is_shuffled_by_default_and_keeps_every_terrain(number: int) -> None:
    _, y, _ = _ticks(number)
    _, y_plain, _ = _ticks(number, shuffle=False)
    assert set(y.tolist()) == set(y_plain.tolist()) == set(range(len(CFG.terrains)))
    assert not np.array_equal(y[: len(y_plain)], y_plain[: len(y)])
    # the order of first appearance differs from the scenario as written
    assert list(dict.fromkeys(y.tolist())) != list(dict.fromkeys(y_plain.tolist()))


def test_same_number_same_person_and_same_walk() -> None:
    p, q = participant(17), participant(17)
    assert dict(p.profiles) == dict(q.profiles) and set(p.profiles) == set(PROFILES)
    scen = load_scenario("paper")
    assert scen.shuffled(p.seed) == scen.shuffled(q.seed)
    a = list(simulate(scen, p, CFG.terrains))[:2000]
    b = list(simulate(scen, q, CFG.terrains))[:2000]
    assert all(
        np.array_equal(x.values, y.values) and x.terrain == y.terrain for x, y in zip(a, b, strict=True)
    )
    assert dict(participant(18).profiles) != dict(p.profiles)


def test_participant_numbers_are_any_non_negative_int() -> None:
    people = [participant(n) for n in (*range(21), 1000, 2**40)]
    assert len({p.seed for p in people}) == len(people)
    with pytest.raises(ValueError):
        participant(-1)


def _emg_ratios(a: Participant, b: Participant) -> NDArray[np.float64]:
    """log(a's EMG factor / b's) per terrain and muscle: a global gain would be the same on every terrain."""
    return np.log(
        np.array([np.divide(a.profile(t).emg, b.profile(t).emg) for t in PROFILES], dtype=np.float64)
    )


def test_terrain_patterns_differ_per_terrain_not_by_one_scale() -> None:
    a, b = participant(11), participant(12)
    assert _emg_ratios(a, b).std(axis=0).min() > 0.03  # every muscle: the ratio changes with the terrain
    knee = np.array([a.profile(t).knee_swing / b.profile(t).knee_swing for t in PROFILES])
    assert knee.std() > 0.01
    timing = np.array([a.profile(t).emg_at for t in PROFILES]) - np.array(
        [b.profile(t).emg_at for t in PROFILES]
    )
    assert np.abs(timing).max() > 0.01  # bursts move within the gait cycle, differently per terrain
    typical = participant(11, None)
    assert all(typical.profile(t) == PROFILES[t] for t in PROFILES)


def _phase_profiles(number: int, typical: bool = False) -> NDArray[np.float64]:
    """Per terrain, the mean of every signal in 10 gait-phase bins, after the participant's own z-scoring."""
    v, y, phase = _ticks(number, shuffle=False, typical=typical)
    z = (v - v.mean(0)) / v.std(0)
    bins = np.minimum((phase * 10).astype(int), 9)
    return np.array(
        [[z[(y == k) & (bins == j)].mean(0) for j in range(10)] for k in range(len(CFG.terrains))]
    )


@pytest.mark.parametrize(("first", "second"), [(11, 12), (3, 4)])
def test_normalized_per_terrain_profiles_still_differ_between_participants(first: int, second: int) -> None:
    """Z-scoring each participant's signals removes global gains and offsets; what is left of the
    difference between two people's per-terrain gait-cycle profiles is their own terrain patterns."""
    own = np.sqrt(((_phase_profiles(first) - _phase_profiles(second)) ** 2).mean())
    global_only = np.sqrt(((_phase_profiles(first, True) - _phase_profiles(second, True)) ** 2).mean())
    assert own > 1.5 * global_only
