"""Held-out reports a reader can trust: development participants, the adapted table, in-sample refusal."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.cli import main
from exo_daemon.evaluation import transitions
from exo_daemon.evaluation.heldout import GATE_FIELDS, build_heldout_report, render_heldout_markdown

META = {"wall_s": 1.0, "jobs": 1, "code_commit": "x"}


def _result(pid: str, acc: float, adapted: bool = False) -> dict[str, object]:
    score = {"accuracy": acc, "balanced_accuracy": acc - 0.1, "per_terrain": [acc, acc],
             "steady_state_accuracy": acc, "transition_accuracy": acc / 2}  # fmt: skip
    y = np.array([0] * 40 + [1] * 40)
    votes = y.copy()
    votes[40:45] = 0
    change = transitions.transition_metrics(votes, y, 10.0, np.arange(80) % 8 == 1)
    net: dict[str, object] = {
        "heldout": {**score, "transitions": change},
        "gate": {**dict.fromkeys(GATE_FIELDS, 0.5), "transitions": change},
        "int8_agreement": 1.0,
    }
    if adapted:
        net["adapted"] = {**score, "accuracy": 0.99, "transitions": change}
        net["adapted_gate"] = {**dict.fromkeys(GATE_FIELDS, 0.97), "transitions": change}
    return {"participant": pid, "seed": 0, "nets": {"n": net}, "baselines": {}}


def test_the_headline_gives_the_never_used_participants_beside_all() -> None:
    results = [_result("01", 0.9), _result("02", 0.8), _result("03", 0.6)]
    report = build_heldout_report("lopo", results, "synthetic", ["a", "b"], ["n"], "n", META, ["01", "02"])
    assert report["development"] == ["01", "02"]
    acc = report["nets"]["n"]["heldout"]["accuracy"]
    assert acc["mean"] == pytest.approx(0.7667, abs=1e-4) and acc["mean_never_used"] == pytest.approx(0.6)
    assert report["headline"]["never_used"] == ["03"]
    assert report["headline"]["balanced_accuracy"] == {"all": pytest.approx(0.6667, abs=1e-4),
                                                       "never_used": pytest.approx(0.5)}  # fmt: skip
    md = render_heldout_markdown(report)
    assert "accuracy 60.0 % over the 1 participant never used for any choice (03), 76.7 % over all 3" in md
    assert "Development participants (used for a choice of method, parameters or model): 01, 02." in md
    none = build_heldout_report("lopo", results, "synthetic", ["a", "b"], ["n"], "n", META)
    assert none["headline"]["accuracy"]["never_used"] == pytest.approx(none["headline"]["accuracy"]["all"])
    assert "none declared" in render_heldout_markdown(none)


def test_the_change_figures_are_summarised_and_rendered() -> None:
    report = build_heldout_report("lopo", [_result("01", 0.9), _result("02", 0.8)], "synthetic", ["a", "b"],
                                  ["n"], "n", META)  # fmt: skip
    t = report["nets"]["n"]["gate"]["transitions"]
    assert set(t) == set(transitions.FIELDS)
    # 0 → 1 at tick 40, decided at 45 (0.5 s); contacts on ticks 41 (one before): by the second contact
    assert t["latency_s_median"]["mean"] == pytest.approx(0.5) and t["by_second_contact"]["mean"] == 1.0
    md = render_heldout_markdown(report)
    assert "| n votes | 2 | 0.50 | 1.0 | 100.0 | 100.0 | 0.0 | 0.00 | 0.00 |" in md
    assert "| n gate | 2 |" in md


def test_adapted_leaves_the_heldout_table_for_its_own() -> None:
    report = build_heldout_report("lopo", [_result("01", 0.9, adapted=True), _result("02", 0.8, adapted=True)],
                                  "synthetic", ["a", "b"], ["n"], "n", META)  # fmt: skip
    md = render_heldout_markdown(report)
    main_table = md.split("\n\n")[3]
    assert (
        main_table.startswith("| row | accuracy %")
        and "adapted" not in main_table
        and "99.0" not in main_table
    )
    assert "Adapted (not held out)" in md
    assert "| n | 99.0 ± 0.0 | 75.0 ± 7.1 | 85.0 | 42.5 | 97.0 | 100.0 | 0.00 |" in md


def test_frozen_refuses_the_models_own_participants(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # the packaged paper model was trained on simulated participants 11-20 (its header's participants)
    common = ["eval", "--dataset", "synthetic", "--protocol", "frozen", "--init", "packaged:paper_synthetic",
              "--nets", "windowed_latent_gvf", "--max-steps", "120", "--jobs", "1"]  # fmt: skip
    out = tmp_path / "frozen"
    assert main([*common, "--participants", "03", "12", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "12" in err[0] and "03" not in err[0] and "trained on" in err[0]
    assert not (out / "report.json").exists()
    assert main([*common, "--participants", "03", "12", "--allow-in-sample", "--development", "03",
                 "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "report.json").read_text())
    assert report["in_sample"] == ["12"] and report["development"] == ["03"]
    assert report["headline"]["never_used"] == []  # 03 is development, 12 was trained on
    assert "**In-sample**: the model was trained on 12" in (out / "report.md").read_text()
    t = report["nets"]["windowed_latent_gvf"]["gate"]["transitions"]
    assert set(t["by_second_contact"]["per_participant"]) == {"03", "12"}
