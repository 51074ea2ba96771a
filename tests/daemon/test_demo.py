"""The demo and the real-time benchmark, short: real loop, virtual CAN bus, real Zenoh on loopback."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from exo_daemon import cli
from exo_daemon.bench import run_realtime
from exo_daemon.config import default_config
from exo_daemon.daemon.demo import SimRig, demo_scenario

DEMO_KEYS = {"ticks", "deadline_misses", "accuracy", "mode_samples_received", "mode_switches", "faults"}


# The README's run (60 s live, the default 180 s warm-up, participant 0) and its figures while the user's
# selections are withheld (the last 20 s): the published mode (the gate) right 89.3 %, the int8 net's
# raw votes 92.0 %, on an idle host, reproducibly (two runs gave the same). ±4 points around them (26 of
# the ~660 withheld ticks): a few late ticks move a few decisions. A busy host costs more, and only
# lowers them: on this 2-core host shared with other runs (load average 6-11) four runs gave the votes
# 86.2, 90.7, 90.8 % and, where the loop missed deadlines long enough to raise DEADLINE_MISSES (the
# gate then holds the safe mode, as designed), the gate 77.1 and 88.0 %. So the votes may fall 8 points
# below their figure, and the gate is held to its figure and to 10 points over the withheld window's
# majority share (a constant answer's best, 56.5 % here) only when no such fault came; the votes beat
# that share by 25 points always.
DEMO_SECONDS = 60.0
DOCUMENTED_GATE, DOCUMENTED_VOTES, TOLERANCE, LOAD_LOSS = 0.893, 0.920, 0.04, 0.08
GATE_MARGIN, VOTES_MARGIN = 0.10, 0.25


def _withheld_majority_share(seconds: float) -> float:
    """The commonest terrain's share of the demo's last third: the simulated walk, as the rig runs it."""
    from firmware_sim.gait import simulate
    from firmware_sim.participant import participant

    config = default_config()
    rate, terrains = config.loop.rate_hz, config.terrains
    walk = simulate(demo_scenario(seconds, terrains), participant(0), terrains, rate)
    labels = np.array([tick.terrain for _, tick in zip(range(round(seconds * rate)), walk, strict=False)])
    withheld = labels[round(seconds * 2 / 3 * rate) :]
    return float(np.bincount(withheld).max() / withheld.size)


def test_demo_runs_the_loop_a_subscriber_receives_every_mode_and_it_reaches_its_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--seconds", str(DEMO_SECONDS), "--json", str(out)]) == 0
    s = json.loads(out.read_text(encoding="utf-8"))
    assert set(s) >= DEMO_KEYS
    assert s["restore"] == "initial_model" and s["init"] == "packaged:paper_synthetic"
    w = s["warmup"]  # 180 simulated seconds learned in lockstep before the live run, on top of the model
    assert w["learner_updates_before"] > 1000  # the shipped model's optimizer steps
    assert w["ticks"] == 5940 and 5940 - 32 <= w["learner_updates"] <= 5940
    assert s["learner_updates"] > w["learner_updates_before"] + w["learner_updates"] + 100  # and live
    assert 1700 <= s["ticks"] <= 2000  # 60 s at 33 Hz; a busy host skips a few periods
    # a sample published every tick; the subscriber may connect a tick late, never lose one after
    assert s["ticks"] - 3 <= s["mode_samples_received"] <= s["ticks"]
    assert s["model_version"] > 0  # the int8 net was rebuilt and swapped while it learned
    majority = _withheld_majority_share(DEMO_SECONDS)
    votes = s["policy_accuracy_withheld"]
    assert votes >= majority + VOTES_MARGIN, (votes, majority)
    assert DOCUMENTED_VOTES - LOAD_LOSS <= votes <= DOCUMENTED_VOTES + TOLERANCE, (votes, s["timing"])
    if "DEADLINE_MISSES" not in s["faults"]:
        assert s["accuracy"] >= majority + GATE_MARGIN, (s["accuracy"], majority)
        assert s["accuracy"] == pytest.approx(DOCUMENTED_GATE, abs=TOLERANCE), s["timing"]
    printed = capsys.readouterr().out
    assert "warm-up:" in printed and "truth" in printed and "summary:" in printed


def test_realtime_run_measures_end_to_end_latency_at_a_subscriber_in_another_process() -> None:
    r = run_realtime(4.0, loaded=False, probe_samples=60)
    assert r["ticks"] >= 120 and r["learner_updates"] > 0 and r["int8_swaps"] > 0
    e2e = r["e2e_ms"]
    assert e2e["samples"] == 60
    assert 0.0 < e2e["p50"] <= e2e["p99"] < 1000.0  # ages since tick start: positive, finite


def test_realtime_run_runs_the_given_config() -> None:
    base = default_config()
    slow = dataclasses.replace(base, loop=dataclasses.replace(base.loop, rate_hz=20.0))
    r = run_realtime(3.0, loaded=False, init="", config=slow)
    assert 50 <= r["ticks"] <= 64  # 3 s at 20 Hz, not at the packaged 33 Hz


def test_node_phase_is_a_fraction_of_the_period() -> None:
    with pytest.raises(ValueError, match="node_phase"):
        SimRig(1.0, node_phase=1.0)
