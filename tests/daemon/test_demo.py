"""The demo and the real-time benchmark, short: real loop, virtual CAN bus, real Zenoh on loopback."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from exo_daemon import cli
from exo_daemon.bench import run_realtime
from exo_daemon.config import default_config
from exo_daemon.daemon.demo import WITHHELD_CHANGES, SimRig, demo_phases
from exo_daemon.evaluation.transitions import scored_changes

DEMO_KEYS = {"ticks", "deadline_misses", "accuracy", "mode_samples_received", "mode_switches", "faults"}
#: The demo's documented run (README, generated from this file by ``exo-daemon report``).
DOCUMENTED = Path(__file__).resolve().parents[2] / "docs" / "results" / "demo.json"
# Tolerances around the documented figures, for the same run (default seconds and warm-up, participant
# 0): on an idle host two runs give the same figures; a few late ticks on a busy host move a few of the
# ~1000 scored decisions, so ±4 points (about 40 ticks). A busy host only lowers them: the int8 votes
# may fall 8 points (86.2 % against 92.0 % measured under load average 6-11), and where the loop missed
# deadlines long enough to raise DEADLINE_MISSES the gate holds the safe mode, as designed, so the gate
# is held to its figure only when no such fault came. Both must beat the scored window's majority share
# (a constant answer's best) by a margin: the votes by 25 points, the gate by 10.
TOLERANCE, LOAD_LOSS, VOTES_MARGIN, GATE_MARGIN = 0.04, 0.08, 0.25, 0.10


def test_demo_runs_the_loop_and_a_subscriber_receives_every_mode(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--seconds", "9", "--warmup-seconds", "30", "--json", str(out)]) == 0
    s = json.loads(out.read_text(encoding="utf-8"))
    assert set(s) >= DEMO_KEYS
    assert s["restore"] == "initial_model" and s["init"] == "packaged:paper_synthetic"
    w = s["warmup"]  # 30 simulated seconds learned in lockstep before the live run, on top of the model
    assert w["learner_updates_before"] > 1000  # the shipped model's optimizer steps
    assert w["ticks"] == 990 and 990 - 32 <= w["learner_updates"] <= 990
    assert 0.0 <= w["prequential_accuracy"] <= 1.0
    assert s["learner_updates"] > w["learner_updates_before"] + w["learner_updates"] + 100  # and live
    assert 0.0 <= s["policy_accuracy_withheld"] <= 1.0
    assert 250 <= s["ticks"] <= 320  # 9 s at 33 Hz
    # a sample published every tick; the subscriber may connect a tick late, never lose one after
    assert s["ticks"] - 3 <= s["mode_samples_received"] <= s["ticks"]
    assert 0.0 <= s["accuracy"] <= 1.0
    assert s["model_version"] > 0  # the int8 net was rebuilt and swapped while it learned
    printed = capsys.readouterr().out
    assert "warm-up:" in printed and "truth" in printed and "summary:" in printed
    wh = s["withheld"]  # 9 s is too short for four changes: the selections stop at two thirds
    assert wh["labels_until_s"] == 6.0 and wh["scored_from_s"] > 6.0 + 2.5
    assert wh["changes"] == 0 and wh["ticks"] < 33 and 0 <= wh["switches_at_contact"] <= wh["switches"]
    assert "false switches per minute" in printed and "second foot contact" in printed


@pytest.mark.long  # the documented run is 1 min 37 s of real time: CI runs it, --quick leaves it out
def test_the_documented_demo_run_reaches_its_figures(tmp_path: Path) -> None:
    doc = json.loads(DOCUMENTED.read_text(encoding="utf-8"))
    out = tmp_path / "demo.json"
    assert cli.main(["demo", "--json", str(out)]) == 0
    s = json.loads(out.read_text(encoding="utf-8"))
    wh, majority = s["withheld"], s["withheld"]["majority_share"]
    assert wh["changes"] >= 4 and wh["ticks"] > 600  # the withheld part holds four changes
    votes = s["policy_accuracy_withheld"]
    assert votes >= majority + VOTES_MARGIN, (votes, majority)
    assert doc["policy_accuracy_withheld"] - LOAD_LOSS <= votes <= doc["policy_accuracy_withheld"] + TOLERANCE
    if "DEADLINE_MISSES" not in s["faults"]:
        assert s["accuracy"] >= majority + GATE_MARGIN, (s["accuracy"], majority)
        assert s["accuracy"] == pytest.approx(doc["accuracy"], abs=TOLERANCE), s["timing"]


def test_a_long_enough_demo_withholds_four_changes_scored_after_the_hold_and_the_label_age() -> None:
    config = default_config()
    rate = config.loop.rate_hz
    # a walk with a new terrain every 9.5 s for 90 s: ten changes
    truth = [int(k / rate // 9.5) % len(config.terrains) for k in range(round(90.0 * rate))]
    until, start = demo_phases(truth, config, 1.0)
    assert start == pytest.approx(until + max(config.decision.manual_hold_s, 1.0) + 1.0 / rate)
    scored = truth[round(start * rate) :]
    assert len(scored_changes(scored, rate)) == WITHHELD_CHANGES
    assert until >= 90.0 / 3.0
    assert demo_phases(truth[: round(40.0 * rate)], config, 1.0)[0] == pytest.approx(40.0 * 2.0 / 3.0)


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
