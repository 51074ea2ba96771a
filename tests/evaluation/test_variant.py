"""The 4th row: the multiscale_gvf net under its own config, next to the paper's nets (docs/results/README.md, "The fourth net")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from exo_daemon.config import ConfigError, config_from_dict
from exo_daemon.evaluation import runner, sources, variant
from exo_daemon.policy.nets import build_net

SMALL = {
    "skc": {"prototypes": 400, "active": [40, 8, 2]},
    "learner": {"requantize_every": 40},
    "policy": {"net": "latent_gvf"},
}
THREE = {"gvf": {"groups": [{"gamma": g} for g in (0.94, 0.8, 0.5)]}}


def test_variant_config_lays_the_overlay_over_the_dataset_config() -> None:
    base = config_from_dict(SMALL)
    cfg = variant.variant_config(base, variant.overlay())
    assert cfg.policy.net == "multiscale_gvf"
    assert len(cfg.gvf.groups) >= 2 and cfg.gvf.groups[0].gamma == base.gvf.groups[0].gamma
    assert cfg.skc == base.skc and cfg.montage == base.montage and cfg.terrains == base.terrains
    assert base.policy.net == "latent_gvf" and len(base.gvf.groups) == 1  # the baseline is untouched


def test_variant_overlay_errors_name_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("gvf: {groups: [{gamma: 1.5}]}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="gamma"):
        variant.variant_config(config_from_dict(SMALL), variant.overlay(bad))
    bad.write_text("montage: {name: x}\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="montage"):
        variant.overlay(bad)
    bad.write_text("- a list\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="mapping"):
        variant.overlay(bad)


def test_multiscale_net_needs_several_timescales() -> None:
    cfg = config_from_dict(SMALL).policy
    with pytest.raises(ValueError, match="timescales"):
        build_net("multiscale_gvf", 30, 30, 7, cfg)
    with pytest.raises(ValueError, match="timescales"):
        build_net("multiscale_gvf", 30, 75, 7, cfg)
    net = build_net("multiscale_gvf", 30, 90, 7, cfg)
    assert net.linear_layers()[0].in_features == 120  # predictions join at the input


def test_several_gvf_groups_stream_group_major() -> None:
    config = config_from_dict({**SMALL, **THREE})
    ticks = sources.synthetic_ticks("01", config, max_steps=300)
    rec = runner.stream(config, ticks, ("input_gvf",))
    assert rec.predictions.shape == (300, 90)
    np.testing.assert_array_equal(rec.gammas, np.repeat([0.94, 0.8, 0.5], 30))
    # the γ = 0.5 GVFs track their signal more closely than the γ = 0.94 ones (over 270 ticks: at 30 the
    # two were within 2 % of each other, a near-tie that depended on the scenario's first terrain)
    err = np.abs(rec.predictions[30:] - np.tile(rec.states[30:], 3)).reshape(270, 3, 30).mean(axis=(0, 2))
    assert err[2] < err[0]


def test_variant_runs_beside_the_paper_nets_without_changing_them() -> None:
    config = config_from_dict(SMALL)
    var = variant.variant_config(config, THREE)
    ticks = sources.synthetic_ticks("02", config, max_steps=90)
    alone = runner.stream(config, ticks, ("control", "latent_gvf"))
    both = runner.stream(config, ticks, ("control", "latent_gvf", "multiscale_gvf"), variant=var)
    for net in ("control", "latent_gvf"):
        np.testing.assert_array_equal(alone.decisions[net], both.decisions[net])
        np.testing.assert_array_equal(alone.final_decisions[net], both.final_decisions[net])
    np.testing.assert_array_equal(alone.predictions, both.predictions)  # GVF scores: the paper's bank
    assert both.final_decisions["multiscale_gvf"].shape == (90,)
    assert set(both.decisions) == {"control", "latent_gvf", "multiscale_gvf"}
    with pytest.raises(ValueError, match="variant config"):
        runner.stream(config, ticks, ("multiscale_gvf",))
