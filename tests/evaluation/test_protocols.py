"""Held-out protocols: what is learned from never overlaps what is scored, end to end on small data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from exo_daemon.cli import main
from exo_daemon.config import config_from_dict, to_mapping
from exo_daemon.config.schema import TrainingConfig
from exo_daemon.evaluation import protocols, sources
from exo_daemon.training import sense_participant

SMALL = {"skc": {"prototypes": 300, "active": [30, 10]}, "learner": {"requantize_every": 50}}
NETS = ("latent_gvf", "windowed_latent_gvf")


def test_split_mask_puts_every_terrain_on_both_sides() -> None:
    y = np.array([0] * 30 + [1] * 10 + [0] * 20 + [2] * 9 + [1] * 12 + [0] * 15 + [-1] * 3)
    learn = protocols.split_mask(y)
    for c in (0, 1, 2):
        assert learn[y == c].any() and (~learn[y == c]).any(), c
    assert not learn[y == -1].any()
    # terrain 0 has three segments: the first two are learned, the last is held out
    assert learn[:30].all() and learn[40:60].all() and not learn[81:96].any()
    # terrain 2 has one segment: its first 2/3 (6 of 9 ticks)
    assert learn[60:69].tolist() == [True] * 6 + [False] * 3


def test_scores_ignore_masked_and_unlabelled_ticks() -> None:
    y = np.array([0, 0, 1, 1, -1])
    pred = np.array([0, 1, 1, 1, 0])
    s = protocols.scores(pred, y, 2, mask=np.array([True, False, True, True, True]))
    assert s["accuracy"] == 1.0 and s["balanced_accuracy"] == 1.0
    assert protocols.scores(pred, y, 2)["accuracy"] == 0.75
    assert "steady_state_accuracy" not in s


def test_scores_split_steady_state_from_transition_ticks() -> None:
    rate = 4.0  # Hz: the steady-state margin is 1 s = 4 ticks
    y = np.array([0] * 12 + [1] * 12)
    pred = y.copy()
    pred[8:16] = 1 - y[8:16]  # wrong only within 4 ticks of the change at 12
    pred[0] = 1  # and on one steady tick
    s = protocols.scores(pred, y, 2, rate_hz=rate)
    assert s["steady_state_accuracy"] == pytest.approx(15 / 16)
    assert s["transition_accuracy"] == 0.0
    assert s["accuracy"] == pytest.approx((15 + 0) / 24)
    # a mask scores fewer ticks, but steady state is still judged on the whole label stream
    masked = protocols.scores(pred, y, 2, mask=np.arange(24) >= 10, rate_hz=rate)
    assert masked["steady_state_accuracy"] == 1.0 and masked["transition_accuracy"] == 0.0


def test_lopo_fold_scores_the_held_out_participant_only() -> None:
    config = config_from_dict(SMALL)
    ticks = {p: sources.synthetic_ticks(p, config, max_steps=400) for p in ("11", "12", "13")}
    sensed = {p: sense_participant(config, t, p, t.steps) for p, t in ticks.items()}
    out = protocols.run_lopo(
        config, sensed["13"], [sensed["11"], sensed["12"]], NETS, seed=0, opts=TrainingConfig(epochs=2),
        adapted=ticks["13"],
    )  # fmt: skip
    assert out["participant"] == "13" and out["n_steps"] == 400
    assert "adapted" in out["nets"]["windowed_latent_gvf"] and "adapted" not in out["nets"]["latent_gvf"]
    for net in NETS:
        e = out["nets"][net]
        for part in ("heldout", "adapted") if net == "windowed_latent_gvf" else ("heldout",):
            assert 0.0 <= e[part]["accuracy"] <= 1.0
            assert len(e[part]["per_terrain"]) == len(config.terrains)
        assert set(e["gate"]) >= {"accuracy", "transition_latency_s_median", "false_switches_per_min"}
        assert e["int8_agreement"] > 0.8
    assert set(out["baselines"]) == {"majority", "lda", "lda_net_windows"}
    majority = np.bincount(np.r_[ticks["11"].labels, ticks["12"].labels]).argmax()
    assert out["baselines"]["majority"]["accuracy"] == pytest.approx(np.mean(ticks["13"].labels == majority))


def test_eval_cli_lopo_and_train_then_frozen(tmp_path: Path) -> None:
    cfg = tmp_path / "small.yaml"
    mapping = to_mapping(config_from_dict(SMALL))
    mapping.pop("montage")
    cfg.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    common = ["--dataset", "synthetic", "--config", str(cfg), "--max-steps", "300"]
    nets = ["--nets", ",".join(NETS)]
    out = tmp_path / "lopo"
    assert main(["eval", *common, *nets, "--participants", "11", "12", "13", "--protocol", "lopo",
                 "--seeds", "2", "--jobs", "1", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "report.json").read_text())
    assert report["protocol"] == "lopo" and report["deployed_net"] == "windowed_latent_gvf"
    for net in NETS:
        h = report["nets"][net]["heldout"]
        assert set(h["accuracy"]["per_participant"]) == {"11", "12", "13"}
        assert {"mean", "sd", "per_participant"} <= set(h["balanced_accuracy"])
        for part in ("steady_state_accuracy", "transition_accuracy"):
            assert set(h[part]["per_participant"]) == {"11", "12", "13"}
            assert 0.0 <= h[part]["mean"] <= 1.0
    assert "adapted" in report["nets"]["windowed_latent_gvf"]
    assert 0.0 <= report["baselines"]["lda"]["steady_state_accuracy"]["mean"] <= 1.0
    assert "| steady-state % | transitions % |" in (out / "report.md").read_text()
    assert {"majority", "lda"} <= set(report["baselines"])
    assert "friedman_p" in report["stats"]
    assert {p["b"] for p in report["stats"]["pairs"]} == {"no_gvf", "latent_gvf", "lda", "lda_net_windows"}
    assert len(list((out / "participants").glob("*.json"))) == 6  # 3 participants × 2 seeds
    (out / "participants" / "13_seed1.json").unlink()  # a rebuild re-renders from the files left
    assert main(["eval", "--dataset", "synthetic", "--protocol", "lopo", "--rebuild", "--out", str(out)]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["meta"]["rebuilt_from"] and len(again["meta"]["rebuilt_from"]) == 5
    assert again["nets"]["latent_gvf"]["heldout"]["accuracy"]["per_participant"]["11"] == pytest.approx(
        report["nets"]["latent_gvf"]["heldout"]["accuracy"]["per_participant"]["11"]
    )
    model = tmp_path / "m.safetensors"
    assert main(["train", *common, *nets, "--participants", "11", "12", "--out", str(model)]) == 0
    frozen = tmp_path / "frozen"
    assert main(["eval", *common, *nets, "--participants", "13", "--protocol", "frozen",
                 "--jobs", "1", "--init", str(model), "--out", str(frozen)]) == 0  # fmt: skip
    assert json.loads((frozen / "report.json").read_text())["nets"]["windowed_latent_gvf"]["heldout"]
    assert main(["eval", *common, "--participants", "13", "--protocol", "frozen", "--out", str(frozen)]) == 2


def test_a_report_from_results_without_steady_state_renders_a_dash() -> None:
    from exo_daemon.evaluation.heldout import GATE_FIELDS, build_heldout_report, render_heldout_markdown

    def result(pid: str, acc: float) -> dict[str, object]:
        score = {"accuracy": acc, "balanced_accuracy": acc, "per_terrain": [acc, acc]}  # an older result
        gate = dict.fromkeys(GATE_FIELDS, 0.5)
        return {"participant": pid, "seed": 0, "nets": {"n": {"heldout": score, "gate": gate,
                "int8_agreement": float("nan")}}, "baselines": {"lda": dict(score)}}  # fmt: skip

    report = build_heldout_report("lopo", [result("01", 0.9), result("02", 0.8)], "synthetic", ["a", "b"],
                                  ["n"], "n", {"wall_s": 1.0, "jobs": 1, "code_commit": "x"})  # fmt: skip
    assert report["nets"]["n"]["heldout"]["accuracy"]["mean"] == pytest.approx(0.85)
    assert np.isnan(report["nets"]["n"]["heldout"]["steady_state_accuracy"]["mean"])
    md = render_heldout_markdown(report)
    assert "| **n** (deployed) | 85.0 ± 7.1 | 85.0 ± 7.1 | — | — | 50.0 |" in md
    assert "| baseline: lda | 85.0 ± 7.1 | 85.0 ± 7.1 | — | — |" in md
    assert "| 0.50 | — (not measured online) |" in md  # split keeps no float votes: no int8 = float
    assert "nan" not in md
