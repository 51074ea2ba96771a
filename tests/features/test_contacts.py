"""The causal foot-contact detector against the simulator's true contacts, and on hand-built signals.

Tolerances (docs/method.md §11), on the paper montage's insoles, per simulated terrain: at least 99 %
of true contacts detected within 0.45 s after them, at most 1 % of detections matching no true
contact; on level, uneven, ramp and turning terrain 95 % of them within one tick (0.03 s), on stairs
up within 0.15 s (the heel bears little), on stairs down within 0.45 s (the simulator loads the
forefoot about 0.3 of a stride after the stance begins).
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from numpy.typing import NDArray

from exo_daemon.config import default_config, packaged_config
from exo_daemon.config.schema import MontageConfig, SignalSpec
from exo_daemon.features.contacts import ContactDetector, detect_contacts, foot_sources
from firmware_sim import load_scenario, participant, simulate
from firmware_sim.gait import values_by_name

CFG = default_config()
RATE = CFG.loop.rate_hz
WINDOW = round(0.45 * RATE)
#: Per terrain: (share that must lie within the bound, bound in ticks).
TIMING = {"stairs_up": (1.0, round(0.15 * RATE)), "stairs_down": (1.0, WINDOW)}
LEVEL = (0.95, 1)


@cache
def walked(pid: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.int64]]:
    ticks = list(simulate(load_scenario("paper"), participant(pid), CFG.terrains, RATE))
    values = np.array([values_by_name(t, CFG.montage.names) for t in ticks])
    got = detect_contacts(CFG.montage, values, RATE)
    assert got is not None
    return np.array([t.contacts for t in ticks]), got, np.array([t.terrain for t in ticks])


@pytest.mark.parametrize("pid", [1, 7])
def test_insole_contacts_match_the_simulators_true_ones(pid: int) -> None:
    truth, got, terrain = walked(pid)
    lags: dict[str, list[int | None]] = {name: [] for name in CFG.terrains}
    unmatched = 0
    for foot in range(2):
        detections = list(np.flatnonzero(got[:, foot]))
        used: set[int] = set()
        for c in np.flatnonzero(truth[:, foot]):
            near = [d for d in detections if c <= d <= c + WINDOW and d not in used]
            if near:
                used.add(near[0])
            lags[CFG.terrains[terrain[c]]].append(near[0] - c if near else None)
        unmatched += len(detections) - len(used)
    assert unmatched <= 0.01 * got.sum()
    for name, lag in lags.items():
        hits = np.array([x for x in lag if x is not None])
        assert hits.size >= 0.99 * len(lag) and len(lag) > 20, name
        share, bound = TIMING.get(name, LEVEL)
        assert np.mean(hits <= bound) >= share, (name, np.percentile(hits, [50, 95]))


def test_true_contacts_alternate_once_per_stride() -> None:
    truth, _, _ = walked(1)
    left, right = np.flatnonzero(truth[:, 0]), np.flatnonzero(truth[:, 1])
    assert left[0] == 0 and abs(left.size - right.size) <= 1
    # between two left contacts, exactly one right one (the legs are half a stride apart)
    between = np.searchsorted(right, left[1:]) - np.searchsorted(right, left[:-1])
    assert np.all(between == 1)
    assert 0.6 * RATE < np.median(np.diff(left)) < 1.6 * RATE  # a stride of about a second


def test_the_detector_is_causal() -> None:
    _, got, _ = walked(1)
    ticks = list(simulate(load_scenario("paper"), participant(1), CFG.terrains, RATE))[:700]
    values = np.array([values_by_name(t, CFG.montage.names) for t in ticks])
    values[400:] = np.nan  # what comes after tick 400 cannot change what was decided before it
    again = detect_contacts(CFG.montage, values, RATE)
    assert again is not None
    np.testing.assert_array_equal(again[:400], got[:400])
    assert not again[400:].any()  # a missing value is no load


def _imu_montage(kind: str, unit: str, segment: str = "s") -> MontageConfig:
    axes = [SignalSpec(f"{'gyro' if kind == 'gyroscope' else 'acc'}_l{segment}_{a}", kind, unit, -2000.0, 2000.0)
            for a in "xyz"]  # fmt: skip
    return MontageConfig("one_shank", (*axes, SignalSpec("emg_l", "emg", "raw", 0.0, 255.0)))


def _shank_gyro(strides: int, period: int, unit_scale: float = 1.0) -> tuple[NDArray[np.float64], list[int]]:
    """A shank's angular velocity: a swing at 350 deg/s, then rest (20 deg/s) from each contact."""
    out, contacts = [], []
    for k in range(strides):
        swing = 0.4 * period
        for i in range(period):
            w = 350.0 if i < swing else 20.0
            out.append([w * 0.8 * unit_scale, w * 0.6 * unit_scale, 0.0, 100.0])
        contacts.append(k * period + int(np.ceil(swing)))
    return np.array(out), contacts


@pytest.mark.parametrize(("unit", "scale"), [("deg/s", 1.0), ("rad/s", np.pi / 180.0)])
def test_a_shank_gyroscope_gives_one_contact_per_stride_when_it_comes_to_rest(
    unit: str, scale: float
) -> None:
    montage = _imu_montage("gyroscope", unit)
    left, right = foot_sources(montage)
    assert left is not None and left.kind == "gyroscope" and right is None
    values, contacts = _shank_gyro(12, 33, scale)
    got = detect_contacts(montage, values, RATE)
    assert got is not None and not got[:, 1].any()
    found = np.flatnonzero(got[:, 0])
    assert found.size == len(contacts)
    lag = found - np.array(contacts)
    assert np.all((lag >= 0) & (lag <= 2))  # the rest is confirmed after MIN_REST_S (2 ticks)


def test_an_accelerometer_passing_through_1g_mid_swing_is_not_a_contact() -> None:
    montage = _imu_montage("accelerometer", "g", "f")
    # |a|: 1 g at rest; in swing it swings 0.2 → 2.2 g and passes 1 g for a single tick mid-swing
    stride = [1.0] * 14 + [
        1.6,
        2.2,
        2.0,
        1.5,
        1.02,
        0.6,
        0.3,
        0.2,
        0.5,
        1.5,
        2.2,
        2.0,
        1.6,
        1.3,
        1.0,
        1.0,
        1.0,
        1.0,
        1.0,
    ]
    values = np.array([[a, 0.0, 0.0, 50.0] for a in stride * 6])
    got = detect_contacts(montage, values, RATE)
    assert got is not None
    found = np.flatnonzero(got[:, 0])
    assert found.tolist() == [k * len(stride) + 29 for k in range(6)]  # 28 rests, 29 confirms


def test_a_montage_without_usable_signals_has_no_detector() -> None:
    emg_only = MontageConfig("emg", (SignalSpec("emg_l", "emg", "raw", 0.0, 255.0),))
    assert ContactDetector.from_montage(emg_only, RATE) is None
    assert detect_contacts(emg_only, np.zeros((10, 1)), RATE) is None
    thigh = MontageConfig("thigh", tuple(SignalSpec(f"gyro_lt_{a}", "gyroscope", "deg/s", -2000.0, 2000.0)
                                         for a in "xyz"))  # fmt: skip
    assert ContactDetector.from_montage(thigh, RATE) is None  # a thigh is neither foot nor shank
    odd_unit = _imu_montage("gyroscope", "counts")
    assert ContactDetector.from_montage(odd_unit, RATE) is None


def test_the_packaged_montages_sources() -> None:
    assert [s and s.kind for s in foot_sources(CFG.montage)] == ["insole", "insole"]
    full = packaged_config("hugadb_full").montage
    assert [s and s.kind for s in foot_sources(full)] == ["gyroscope", "gyroscope"]  # the foot's
    acc = packaged_config("hugadb_acc_emg").montage
    assert [s and s.kind for s in foot_sources(acc)] == ["accelerometer", "accelerometer"]
    with pytest.raises(ValueError, match="rate_hz"):
        ContactDetector(foot_sources(CFG.montage), 0.0)
