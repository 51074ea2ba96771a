"""The 4th row of the evaluation: the ``multiscale_gvf`` net under its own config (docs/results/README.md, "The fourth net").

The paper's three nets run with the dataset's config (the paper's parameters). The variant differs in
config as well as in net (several GVF timescales), so it runs in a pipeline of its own on the same
ticks; its config is the dataset's config with an overlay laid over it (the packaged ``variant.yaml``,
or ``--variant-config FILE``): keys the overlay leaves out keep the dataset's values.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from exo_daemon.config import Config, ConfigError
from exo_daemon.config.loader import from_mapping, parse_yaml, read_yaml, to_mapping

VARIANT_NETS = ("multiscale_gvf",)  # nets that run under the variant config, not the dataset's


def _merge(base: Any, over: Any) -> Any:
    if isinstance(base, dict) and isinstance(over, dict):
        return {**base, **{k: _merge(base[k], v) if k in base else v for k, v in over.items()}}
    return over


def overlay(path: str | Path | None = None) -> dict[str, Any]:
    """The overlay mapping: the YAML file at ``path``, else the packaged ``variant.yaml``."""
    if path is None:
        text = resources.files(__package__).joinpath("variant.yaml").read_text(encoding="utf-8")
        data = parse_yaml(text, "<packaged variant.yaml>")
    else:
        data = read_yaml(path)
    if not isinstance(data, dict):
        raise ConfigError("", f"the variant config must be a YAML mapping, got {type(data).__name__}")
    if "montage" in data or "terrains" in data:
        raise ConfigError("montage", "the variant runs on the dataset's montage and terrains; leave them out")
    return data


def variant_config(base: Config, over: dict[str, Any], net: str = VARIANT_NETS[0]) -> Config:
    """``base`` with ``over`` laid over it and ``net`` deployed (so the variant pipeline trains only it)."""
    mapping = _merge(to_mapping(base), over)
    mapping["policy"] = {**mapping.get("policy", {}), "net": net}
    return from_mapping(Config, mapping)
