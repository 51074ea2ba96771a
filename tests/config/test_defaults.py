"""One default per key: the schema's dataclass defaults and the packaged default.yaml agree on every key."""

from __future__ import annotations

import dataclasses
from importlib import resources
from typing import Any

import pytest

from exo_daemon.config import Config, MontageConfig, PolicyConfig, to_mapping
from exo_daemon.config.loader import parse_yaml

YAML = parse_yaml(
    resources.files("exo_daemon.config").joinpath("default.yaml").read_text(encoding="utf-8"), "default.yaml"
)
SECTIONS = [f for f in dataclasses.fields(Config) if f.name != "montage"]


def _leaves(value: Any, path: str) -> dict[str, Any]:
    """Every key path of nested mappings → its value (lists are values)."""
    if isinstance(value, dict):
        return {k: v for key, sub in value.items() for k, v in _leaves(sub, f"{path}.{key}").items()}
    return {path: value}


def _disagreements(schema_default: Any, yaml_section: Any, name: str) -> dict[str, tuple[Any, Any]]:
    """Key → (schema default, default.yaml) where they differ; a key only one side has counts too."""
    schema, yaml = _leaves(to_mapping(schema_default), name), _leaves(yaml_section, name)
    missing = object()
    return {
        k: (schema.get(k, missing), yaml.get(k, missing))
        for k in sorted(set(schema) | set(yaml))
        if schema.get(k, missing) != yaml.get(k, missing)
    }


def _default(f: dataclasses.Field[Any]) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


@pytest.mark.parametrize("section", SECTIONS, ids=lambda f: f.name)
def test_every_key_of_the_schema_has_default_yamls_value(section: dataclasses.Field[Any]) -> None:
    assert _disagreements(_default(section), YAML[section.name], section.name) == {}


def test_the_montage_name_agrees_and_only_default_yaml_holds_signals() -> None:
    """A montage is a whole (a file's montage replaces the default one), so the schema lists no signals."""
    assert MontageConfig().name == YAML["montage"]["name"]
    assert MontageConfig().signals == () and len(YAML["montage"]["signals"]) == 30
    assert sorted(f.name for f in dataclasses.fields(Config)) == sorted(YAML)


def test_a_disagreement_and_a_key_default_yaml_leaves_out_are_found() -> None:
    one_member = dataclasses.replace(PolicyConfig(), members=1)
    assert _disagreements(one_member, YAML["policy"], "policy") == {"policy.members": (1, 3)}
    without_init = {k: v for k, v in YAML["policy"].items() if k != "init"}
    assert list(_disagreements(PolicyConfig(), without_init, "policy")) == ["policy.init"]
