"""Config loading: defaults hold the paper's parameters; bad input names the key and what is allowed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from exo_daemon.config import ConfigError, config_from_dict, default_config, digest, load_config, to_mapping


def test_default_holds_the_papers_parameters_and_30_signal_montage() -> None:
    c = default_config()
    kinds = [s.kind for s in c.montage.signals]
    assert (kinds.count("emg"), kinds.count("insole"), kinds.count("goniometer")) == (12, 16, 2)
    assert c.skc.prototypes == 5000 and c.skc.active == (500, 100, 25)
    assert c.gvf.groups[0].gamma == 0.94 and c.gvf.groups[0].lambda_ == 0.5
    assert (c.learner.buffer_capacity, c.learner.batch_recent, c.learner.batch_replay) == (1000, 16, 16)
    assert c.learner.lr == 0.001 and len(c.terrains) == 7 and c.loop.rate_hz == 33.0


def test_config_objects_are_immutable() -> None:
    c = default_config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.skc.prototypes = 10  # type: ignore[misc]


@pytest.mark.parametrize(
    ("data", "path", "allowed"),
    [
        ({"skc": {"prototype": 10}}, "skc.prototype", "allowed keys: prototypes, active, seed"),
        ({"skc": {"prototypes": "many"}}, "skc.prototypes", "expected an integer"),
        ({"skc": {"prototypes": 0}}, "skc.prototypes", "allowed: [1, 1000000]"),
        ({"gvf": {"groups": [{"gamma": 1.0}]}}, "gvf.groups[0].gamma", "allowed: [0.0, 1.0)"),
        ({"gvf": {"groups": [{"lambda": -0.1}]}}, "gvf.groups[0].lambda", "allowed: [0.0, 1.0]"),
        ({"policy": {"net": "big"}}, "policy.net", "allowed: 'control', 'input_gvf', 'latent_gvf'"),
        ({"skc": {"active": [100, 500]}}, "skc.active[1]", "strictly decrease"),
        ({"learner": {"lr": True}}, "learner.lr", "expected a number"),
        ({"terrains": ["a", "a"]}, "terrains[1]", "duplicate"),
        ({"bogus": 1}, "bogus", "unknown key"),
        ({"loop": {"warm_up_passes": 0}}, "loop.warm_up_passes", "allowed: [1, 8]"),
    ],
)
def test_bad_values_name_the_key_path_and_what_is_allowed(
    data: dict[str, object], path: str, allowed: str
) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(data)
    assert info.value.path == path
    assert allowed in str(info.value)


def test_a_montage_in_a_file_replaces_the_default(tmp_path: Path) -> None:
    f = tmp_path / "two.yaml"
    f.write_text(
        "montage:\n  name: two\n  signals:\n"
        "    - {name: a, kind: emg, unit: uV, min: 0, max: 1}\n"
        "    - {name: b, kind: other, unit: x, min: -1, max: 1}\n"
        "terrains: [flat, stairs]\n"
    )
    c = load_config(f)
    assert c.montage.names == ("a", "b") and c.terrains == ("flat", "stairs")
    assert c.skc.prototypes == 5000  # the rest keeps the paper's defaults


def test_signal_range_must_be_increasing(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("montage:\n  signals:\n    - {name: a, kind: emg, unit: uV, min: 5, max: 1}\n")
    with pytest.raises(ConfigError) as info:
        load_config(f)
    assert info.value.path == "montage.signals[0].max"


def test_broken_yaml_and_missing_files_are_config_errors(tmp_path: Path) -> None:
    f = tmp_path / "broken.yaml"
    f.write_text("skc: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(f)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_round_trip_and_digest_are_stable(tmp_path: Path) -> None:
    import yaml

    c = default_config()
    f = tmp_path / "rt.yaml"
    f.write_text(yaml.safe_dump(to_mapping(c)))
    c2 = load_config(f)
    assert c2 == c and digest(c2) == digest(c)
    assert digest(config_from_dict({"skc": {"seed": 1}})) != digest(c)
