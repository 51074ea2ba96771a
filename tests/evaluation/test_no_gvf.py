"""The no-GVF row: the deployed net trained and decided without its GVF inputs, under the same training."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from exo_daemon.config import config_from_dict
from exo_daemon.config.schema import TrainingConfig
from exo_daemon.evaluation import protocols, sources
from exo_daemon.evaluation.heldout import build_heldout_report, render_heldout_markdown
from exo_daemon.training import SensedRecording, sense_participant

SMALL = {"skc": {"prototypes": 300, "active": [30, 10]}, "learner": {"requantize_every": 50}}
NETS = ("windowed_latent_gvf",)
OPTS = TrainingConfig(epochs=2)


@pytest.fixture(scope="module")
def sensed() -> dict[str, SensedRecording]:
    config = config_from_dict(SMALL)
    ticks = {p: sources.synthetic_ticks(p, config, max_steps=400) for p in ("11", "12", "13")}
    return {p: sense_participant(config, t, p, t.steps) for p, t in ticks.items()}


def test_without_gvf_inputs_it_is_the_deployed_net_under_the_same_training(
    sensed: dict[str, SensedRecording],
) -> None:
    """On recordings whose predictions are already zero the two rows must be the same net."""
    config = config_from_dict(SMALL)
    bare = {p: protocols.without_gvfs(r) for p, r in sensed.items()}
    assert not bare["13"].predictions.any() and sensed["13"].predictions.any()
    out = protocols.run_lopo(config, bare["13"], [bare["11"], bare["12"]], NETS, 0, OPTS, baselines=False)
    row, deployed = out["nets"][protocols.NO_GVF], out["nets"]["windowed_latent_gvf"]
    for part in ("heldout", "gate", "int8_agreement"):  # NaN-aware: the figures as JSON text
        assert json.dumps(row[part], sort_keys=True) == json.dumps(deployed[part], sort_keys=True), part
    assert "no_gvf" in out["timing_s"]


def test_the_no_gvf_row_reads_no_prediction(sensed: dict[str, SensedRecording]) -> None:
    """Other GVF predictions change the deployed net's probabilities, never the no-GVF row's."""
    config = config_from_dict(SMALL)
    rng = np.random.default_rng(5)

    def noisy(r: SensedRecording) -> SensedRecording:
        return dataclasses.replace(r, predictions=rng.uniform(0, 1, r.predictions.shape))

    train_recs = [sensed["11"], sensed["12"]]
    p0, f0 = protocols.no_gvf_lopo(config, sensed["13"], train_recs, 0, OPTS)
    p1, f1 = protocols.no_gvf_lopo(config, noisy(sensed["13"]), [noisy(r) for r in train_recs], 0, OPTS)
    np.testing.assert_array_equal(p0, p1)
    np.testing.assert_array_equal(f0, f1)
    assert p0.shape == (400, len(config.terrains))


def test_split_reports_the_no_gvf_row_on_the_held_out_ticks() -> None:
    config = config_from_dict(SMALL)
    ticks = sources.synthetic_ticks("12", config, max_steps=300)
    out = protocols.run_split(config, ticks, NETS, seed=0)
    row = out["nets"][protocols.NO_GVF]
    assert 0.0 <= row["heldout"]["accuracy"] <= 1.0 and "transitions" in row["gate"]
    probs = protocols.no_gvf_prequential(config, ticks, protocols.split_mask(sources.stream_labels(ticks)))
    votes = probs.argmax(axis=1)
    y = sources.stream_labels(ticks)
    test = ~protocols.split_mask(y) & (y >= 0)
    assert row["heldout"]["accuracy"] == pytest.approx(np.mean(votes[test] == y[test]))


def test_the_report_pairs_the_deployed_net_with_its_no_gvf_row_first(
    sensed: dict[str, SensedRecording],
) -> None:
    config = config_from_dict(SMALL)
    results = [
        protocols.run_lopo(config, sensed[p], [sensed[q] for q in sensed if q != p], NETS, 0, OPTS)
        for p in ("11", "12")
    ]
    report = build_heldout_report(
        "lopo", results, "synthetic", config.terrains, list(NETS), "windowed_latent_gvf", {}
    )
    assert list(report["nets"]) == ["windowed_latent_gvf", protocols.NO_GVF]
    first = report["stats"]["pairs"][0]
    assert (first["a"], first["b"]) == ("windowed_latent_gvf", protocols.NO_GVF)
    assert {p["b"] for p in report["stats"]["pairs"]} == {protocols.NO_GVF, "lda", "lda_net_windows"}
    t = report["nets"][protocols.NO_GVF]["gate"]["transitions"]
    assert set(t["by_second_contact"]["per_participant"]) == {"11", "12"}
    md = render_heldout_markdown(report)
    assert "| no_gvf (`windowed_latent_gvf`, GVF inputs zeroed) |" in md
    assert "| no_gvf gate |" in md
    frozen = build_heldout_report(
        "frozen", [{**r, "protocol": "frozen", "nets": {n: r["nets"][n] for n in NETS}} for r in results],
        "synthetic", config.terrains, list(NETS), "windowed_latent_gvf", {},
    )  # fmt: skip
    assert protocols.NO_GVF not in frozen["nets"]
    assert protocols.NO_GVF_ABSENT["frozen"] in render_heldout_markdown(frozen)
