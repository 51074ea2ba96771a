"""Configuration: one YAML file → typed, immutable :class:`Config` (see ``default.yaml``)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

from .loader import ConfigError, digest, from_mapping, parse_yaml, read_yaml, to_mapping
from .schema import (
    FAULT_CODES,
    PAPER_TERRAINS,
    CANConfig,
    CheckpointConfig,
    Config,
    DecisionConfig,
    FaultRecovery,
    GVFConfig,
    GVFGroup,
    LearnerConfig,
    LoopConfig,
    MontageConfig,
    PolicyConfig,
    RecordingConfig,
    SafetyConfig,
    SignalSpec,
    SKCConfig,
    ZenohACLConfig,
    ZenohConfig,
    ZenohTLSConfig,
)

__all__ = [
    "FAULT_CODES",
    "PAPER_TERRAINS",
    "CANConfig",
    "CheckpointConfig",
    "Config",
    "ConfigError",
    "DecisionConfig",
    "FaultRecovery",
    "GVFConfig",
    "GVFGroup",
    "LearnerConfig",
    "LoopConfig",
    "MontageConfig",
    "PolicyConfig",
    "RecordingConfig",
    "SKCConfig",
    "SafetyConfig",
    "SignalSpec",
    "ZenohACLConfig",
    "ZenohConfig",
    "ZenohTLSConfig",
    "config_from_dict",
    "default_config",
    "digest",
    "load_config",
    "packaged_config",
    "to_mapping",
]


def _merge(base: Any, over: Any) -> Any:
    """Deep-merge ``over`` onto ``base`` (mappings merge key by key; anything else replaces)."""
    if isinstance(base, dict) and isinstance(over, dict):
        out = dict(base)
        for k, v in over.items():
            out[k] = _merge(base[k], v) if k in base else v
        return out
    return over


def _packaged_mapping(name: str) -> Any:
    """A packaged config as a mapping; any but ``default`` is laid over ``default`` (montage replaced)."""
    try:
        text = resources.files(__package__).joinpath(f"{name}.yaml").read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError("", f"no packaged config named {name!r}") from None
    data = parse_yaml(text, f"<packaged {name}.yaml>")
    if name == "default":
        return data
    base = _packaged_mapping("default")
    if "montage" in data:
        base.pop("montage")
    return _merge(base, data)


def config_from_dict(data: Any, base: str = "default") -> Config:
    """Validate a mapping laid over the packaged ``base`` config (keys left out keep their defaults)."""
    if data is not None and not isinstance(data, dict):
        raise ConfigError("", f"the config must be a YAML mapping, got {type(data).__name__}")
    return from_mapping(Config, _merge(_packaged_mapping(base), data or {}))


def packaged_config(name: str = "default") -> Config:
    """A config shipped with the package: ``default`` (paper, 30 signals), ``hugadb_full``, ``hugadb_acc_emg``."""
    return config_from_dict({}, base=name)


def default_config() -> Config:
    """The paper's configuration with the 30-signal montage."""
    return packaged_config("default")


def load_config(path: str | Path) -> Config:
    """Load a YAML config file over the packaged defaults. A montage given in the file replaces the default."""
    data = read_yaml(path)
    if isinstance(data, dict) and "montage" in data:
        # A montage is a whole: its signal list replaces the default one rather than merging into it.
        base = _packaged_mapping("default")
        base.pop("montage")
        if data.get("montage") is None:
            raise ConfigError("montage", "must be a mapping with a 'signals' list")
        return from_mapping(Config, _merge(base, data))
    return config_from_dict(data)
