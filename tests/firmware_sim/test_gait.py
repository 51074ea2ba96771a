"""The pure generator: determinism, gait timing, participants, terrain differences that are not trivial."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from exo_daemon.config import default_config
from firmware_sim import SIGNAL_NAMES, load_scenario, participant, simulate
from firmware_sim.scenario import Scenario, Segment

CFG = default_config()
LO = np.array([s.min for s in CFG.montage.signals])
HI = np.array([s.max for s in CFG.montage.signals])


@cache
def run(
    p: int, scenario: str = "default", seed: int = 0, shuffle: bool = True
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    ticks = list(simulate(load_scenario(scenario), participant(p), CFG.terrains, seed=seed, shuffle=shuffle))
    return np.array([t.values for t in ticks]), np.array([t.terrain for t in ticks])


def test_montage_order_matches_config() -> None:
    assert CFG.montage.names == SIGNAL_NAMES


def test_deterministic_and_participants_differ() -> None:
    a, ya = run(0)
    again = simulate(load_scenario("default"), participant(0), CFG.terrains)
    assert np.array_equal(a[:300], np.array([next(again).values for _ in range(300)]))
    c, yc = run(1)
    assert not np.array_equal(ya, yc)  # each walks their own order and lengths of the segments
    _, ya = run(0, shuffle=False)
    _, yc = run(1, shuffle=False)
    assert np.array_equal(ya, yc)  # the scenario as written: same ground truth
    assert not np.allclose(a.mean(0), c.mean(0), rtol=0.05)
    p3, q3 = participant(3), participant(3)
    assert p3.stride_hz == q3.stride_hz and np.array_equal(p3.emg_gain, q3.emg_gain)
    assert p3.stride_hz != participant(4).stride_hz
    with pytest.raises(ValueError):
        participant(-1)


def test_values_stay_in_the_physical_ranges() -> None:
    v, _ = run(0)
    inside = (v >= LO) & (v <= HI)
    assert inside.mean() > 0.999


def test_gait_cycle_is_about_one_second() -> None:
    v, y = run(2)
    knee = v[y == CFG.terrains.index("even_ground"), CFG.montage.names.index("knee_l")]
    x = knee - knee.mean()
    ac = np.correlate(x, x, "full")[len(x) - 1 :]
    lag = int(np.argmax(ac[20:60])) + 20  # strongest repetition between 0.6 s and 1.8 s
    assert 0.75 <= lag / 33.0 <= 1.35


def test_terrains_change_the_signals_recognizably() -> None:
    v, y = run(0)
    knee = CFG.montage.names.index("knee_l")

    def peak(terrain: str) -> float:
        return float(np.percentile(v[y == CFG.terrains.index(terrain), knee], 95))

    assert peak("stairs_up") > peak("even_ground") + 15
    assert peak("stairs_down") > peak("even_ground") + 15
    means = np.array([v[y == k].mean(0) for k in range(len(CFG.terrains))])
    assert len({tuple(np.round(m, 3)) for m in means}) == 7


def _windows(
    v: NDArray[np.float64], y: NDArray[np.int64], w: int = 33
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    n = len(v) // w
    s = ((v - LO) / (HI - LO))[: n * w].reshape(n, w, -1)
    labels = np.array([np.bincount(y[i * w : (i + 1) * w]).argmax() for i in range(n)])
    return np.concatenate([s.mean(1), s.std(1)], axis=1), labels


def test_a_simple_classifier_is_neither_at_chance_nor_perfect() -> None:
    """Nearest centroid on 1 s windows, trained on participant 0, tested on participant 1."""
    xtr, ytr = _windows(*run(0))
    xte, yte = _windows(*run(1))
    centroids = np.array([xtr[ytr == k].mean(0) for k in range(7)])
    pred = ((xte[:, None] - centroids[None]) ** 2).sum(-1).argmin(1)
    acc = float((pred == yte).mean())
    assert 0.35 < acc < 0.95
    even, ramps, stairs = 0, (4, 5), (2, 3)
    to_ramps = np.isin(pred[yte == even], ramps).mean()
    to_stairs = np.isin(pred[yte == even], stairs).mean()
    assert to_ramps > to_stairs  # even ground is mistaken for ramps, as in the paper, not for stairs


def test_packaged_scenarios() -> None:
    default = load_scenario("default")
    assert 60 <= default.duration_s <= 120
    paper = load_scenario("paper")
    assert 14_000 <= paper.duration_s * 33 <= 16_000
    counts = {t: sum(s.terrain == t for s in paper.segments) for t in CFG.terrains}
    assert min(counts.values()) >= 3


def test_bad_scenarios_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no packaged scenario"):
        load_scenario("nope")
    bad = tmp_path / "bad.yaml"
    bad.write_text("segments:\n  - {terrain: even_ground, duration_s: -1}\n")
    with pytest.raises(ValueError, match=r"segments\[0\].duration_s"):
        load_scenario(str(bad))
    scen = Scenario("x", (Segment("moon_walk", 1.0),))
    with pytest.raises(ValueError, match="moon_walk"):
        next(simulate(scen, participant(0), CFG.terrains))
