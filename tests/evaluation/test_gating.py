"""The offline gate replay against the gate's documented behaviour (switch_ticks, dwell, confidence)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from exo_daemon.config import DecisionConfig
from exo_daemon.evaluation.gating import gate_modes

CONFIDENT_2 = [0.1, 0.1, 0.8]
CONFIDENT_1 = [0.1, 0.75, 0.15]
UNSURE_2 = [0.3, 0.25, 0.45]


def config(switch_ticks: int, min_dwell_s: float = 0.0) -> DecisionConfig:
    return replace(
        DecisionConfig(), confidence_threshold=0.6, switch_ticks=switch_ticks, min_dwell_s=min_dwell_s
    )


@pytest.mark.parametrize("switch_ticks", [1, 3, 5, 8])
def test_switches_after_exactly_switch_ticks(switch_ticks: int) -> None:
    modes = gate_modes(np.array([CONFIDENT_2] * 30), 33.0, config(switch_ticks), initial_mode=0)
    assert modes.dtype == np.int64 and modes.shape == (30,)
    expected = [0] * (switch_ticks - 1) + [2] * (31 - switch_ticks)
    assert modes.tolist() == expected


def test_second_switch_waits_for_the_dwell() -> None:
    # 32 Hz: 0.5 s is exactly 16 ticks. First switch at tick 2; the run for terrain 1 is complete at
    # tick 12 but the dwell holds until tick 18.
    probs = np.array([CONFIDENT_2] * 10 + [CONFIDENT_1] * 30)
    modes = gate_modes(probs, 32.0, config(3, min_dwell_s=0.5), initial_mode=0)
    assert modes[:2].tolist() == [0, 0]
    assert (modes[2:18] == 2).all()
    assert (modes[18:] == 1).all()


def test_unconfident_votes_never_switch() -> None:
    modes = gate_modes(np.array([UNSURE_2] * 200), 33.0, config(1), initial_mode=0)
    assert (modes == 0).all()
    # Unconfident ticks interleaved with confident ones break every run.
    mixed = np.array([CONFIDENT_2, CONFIDENT_2, UNSURE_2] * 50)
    assert (gate_modes(mixed, 33.0, config(3), initial_mode=1) == 1).all()


def test_non_finite_row_is_no_vote() -> None:
    nan_row = [np.nan, 0.1, 0.9]
    probs = np.array([CONFIDENT_2] * 4 + [nan_row] + [CONFIDENT_2] * 4)
    assert (gate_modes(probs, 33.0, config(5), initial_mode=0) == 0).all()
    probs = np.array([CONFIDENT_2] * 4 + [nan_row] + [CONFIDENT_2] * 5)
    assert gate_modes(probs, 33.0, config(5), initial_mode=0).tolist() == [0] * 9 + [2]


def test_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="initial_mode"):
        gate_modes(np.array([CONFIDENT_2]), 33.0, config(1), initial_mode=3)
    with pytest.raises(ValueError, match="probs"):
        gate_modes(np.array(CONFIDENT_2), 33.0, config(1), initial_mode=0)
    with pytest.raises(ValueError, match="rate_hz"):
        gate_modes(np.array([CONFIDENT_2]), 0.0, config(1), initial_mode=0)
    assert gate_modes(np.zeros((0, 3)), 33.0, config(1), initial_mode=0).shape == (0,)
