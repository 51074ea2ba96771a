"""Model files: a trained pipeline's learned state, one safetensors file, no pickle (docs/models.md).

A model holds the arrays of :meth:`Pipeline.state_arrays` (prototypes, GVF weights, every policy net's
weights, optimizer and replay buffer) with the GVF traces cleared, plus a JSON header: the format, the
montage (signal names, kinds, units, ranges), the terrains, the digest of the config sections that
shape the learned arrays (``montage``, ``terrains``, ``skc``, ``gvf``, ``policy`` without ``net`` and ``init``),
the full config digest, the nets, where it was trained (``trained_on``: synthetic, hugadb, logs,
csv; participants; ticks) and ``trained_config``: the config keys only training decides
(:func:`trained_sections`). :func:`config_from_model` takes those from the header, so an operator's
config need not repeat them; :func:`apply_model` refuses a model whose montage, terrains or shaping
digest differ from the pipeline's config, naming what differs.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from exo_daemon.config import Config, ConfigError, digest, to_mapping
from exo_daemon.config.loader import from_mapping

FORMAT = "exo-daemon-model/1"
PACKAGED_PREFIX = "packaged:"
#: Shipped models (``exo_daemon/models/<name>.safetensors``): what each was trained on is in its header.
PACKAGED_MODELS = ("paper_synthetic", "hugadb_acc_emg")
#: The shipped paper-montage model (trained on simulated participants): the demo and the benchmark start from it.
PAPER_MODEL = "packaged:paper_synthetic"
SIMULATED = "synthetic"


class ModelError(ValueError):
    """A model file that cannot be used here; the message names the file and the reason."""


@dataclass(frozen=True, slots=True)
class Model:
    """A loaded model file: its header and its arrays."""

    path: str
    header: dict[str, Any]
    arrays: dict[str, NDArray[np.generic]]

    @property
    def trained_on(self) -> str:
        return str(self.header.get("trained_on", ""))


def shaping_digest(config: Config) -> str:
    """Digest of what fixes the learned arrays' meaning: montage, terrains, SKC, GVFs, the nets' shape."""
    # which net is deployed, and where a model comes from, do not change what the arrays mean
    policy = dataclasses.replace(config.policy, net="latent_gvf", init="", init_allow_simulated=False)
    # an ensemble's size is checked on its own (apply_model), with a message that names it
    policy_map = {k: v for k, v in to_mapping(policy).items() if k != "members"}
    # how a model goes on learning from its user, not what its arrays are
    learner = {k: v for k, v in to_mapping(config.learner).items() if not k.startswith("fixed_")}
    return digest({"montage": config.montage, "terrains": config.terrains, "skc": config.skc,
                   "gvf": config.gvf, "policy": policy_map, "learner": learner})  # fmt: skip


def trained_sections(config: Config) -> dict[str, dict[str, Any]]:
    """The config keys only training decides: ``skc``, ``gvf``, ``policy``, ``learner``, ``training``.

    An operator's config keeps the rest (bus, montage, terrains, Zenoh, safety, checkpoints, the loop,
    the decision gate) and, of these sections, ``policy.net`` (which of the model's nets to deploy),
    ``policy.init`` / ``policy.init_allow_simulated`` (where the model comes from) and
    ``learner.fixed_*`` (how the model goes on learning from its user).
    """
    operator_policy = ("net", "init", "init_allow_simulated")
    return {
        "skc": to_mapping(config.skc),
        "gvf": to_mapping(config.gvf),
        "policy": {k: v for k, v in to_mapping(config.policy).items() if k not in operator_policy},
        "learner": {k: v for k, v in to_mapping(config.learner).items() if not k.startswith("fixed_")},
        "training": to_mapping(config.training),
    }


def _leaves(value: Any, path: str = "") -> dict[str, Any]:
    """Key paths of nested mappings (``skc.prototypes``) → their values; a list is one value."""
    if isinstance(value, Mapping):
        return {k: v for key, sub in value.items() for k, v in _leaves(sub, f"{path}{key}.").items()}
    return {path[:-1]: value}


def config_from_model(config: Config, model: Model, operator: Mapping[str, Any]) -> Config:
    """``config`` with the keys only training decides taken from ``model``'s header (docs/models.md).

    ``operator`` is the mapping the operator's file holds: a key of those sections it sets to another
    value than the model's is refused (:class:`ModelError` naming the key); keys it leaves out take the
    model's values. A model whose header carries no ``trained_config`` (written by older code) leaves
    ``config`` as it is: :func:`apply_model` then checks the shaping digest alone.
    """
    trained = model.header.get("trained_config")
    if not isinstance(trained, dict):
        return config
    mapping = to_mapping(config)
    for section, values in trained.items():
        mapping[section] = {**mapping.get(section, {}), **values}
    try:
        resolved = from_mapping(Config, mapping)
    except ConfigError as err:
        raise ModelError(f"model {model.path}: its trained_config is not a valid config: {err}") from None
    ours, theirs = _leaves(to_mapping(config)), _leaves(to_mapping(resolved))
    for key in sorted(_leaves(operator)):
        if key.split(".")[0] in trained and key in theirs and ours.get(key) != theirs[key]:
            raise ModelError(
                f"model {model.path}: {key} is decided by training ({theirs[key]!r} in the model), "
                f"the config sets {ours.get(key)!r}: leave it out of the config"
            )
    return resolved


def montage_header(config: Config) -> list[dict[str, Any]]:
    return list(to_mapping(config.montage)["signals"])


def start_arrays(arrays: dict[str, NDArray[np.generic]]) -> dict[str, NDArray[np.generic]]:
    """A pipeline's state arrays as a model starts a new stream from them: no GVF trace, no pending
    transition, the normalizer's hold at mid-range, counters at zero (learned weights kept)."""
    out = dict(arrays)
    for key in list(out):
        if key.startswith("gvf/") and key.rsplit("/", 1)[-1] in ("e", "v", "v_old"):
            out[key] = np.zeros_like(out[key])
    out["gvf/x"] = np.zeros(0, dtype=np.int64)
    out["state/last"] = np.full_like(out["state/last"], 0.5)
    out["pipeline/counters"] = np.zeros(2, dtype=np.int64)
    return out


def save_model(path: str | Path, pipeline: Any, info: dict[str, Any]) -> Path:
    """Write ``pipeline``'s learned state and ``info`` (trained_on, participants, ...) to ``path``."""
    arrays = start_arrays(pipeline.state_arrays())
    config: Config = pipeline.config
    header = {
        "format": FORMAT,
        "montage_name": config.montage.name,
        "montage": montage_header(config),
        "terrains": list(config.terrains),
        "shaping_digest": shaping_digest(config),
        "config_digest": digest(config),
        "nets": list(pipeline.nets),
        "deployed": pipeline.deployed,
        "members": config.policy.members,
        "trained_config": trained_sections(config),
        **info,
    }
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    contiguous = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    save_file(contiguous, str(tmp), metadata={"header": json.dumps(header, sort_keys=True)})
    tmp.replace(out)
    return out


def resolve(spec: str) -> Path:
    """A model path, or ``packaged:NAME`` for a shipped model."""
    if spec.startswith(PACKAGED_PREFIX):
        name = spec[len(PACKAGED_PREFIX) :]
        if name not in PACKAGED_MODELS:
            raise ModelError(f"no packaged model {name!r}; shipped: {', '.join(PACKAGED_MODELS)}")
        return Path(str(resources.files("exo_daemon").joinpath("models", f"{name}.safetensors")))
    return Path(spec)


def load_model(spec: str) -> Model:
    """Read a model file (no pickle: safetensors arrays and a JSON header); errors name the file."""
    path = resolve(spec)
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="numpy") as f:
            meta = f.metadata() or {}
        arrays = load_file(str(path))
    except FileNotFoundError:
        raise ModelError(f"model {spec}: no such file ({path})") from None
    except (SafetensorError, OSError, ValueError) as err:
        raise ModelError(f"model {spec}: not a readable safetensors file ({err})") from None
    try:
        header = json.loads(meta.get("header", ""))
    except json.JSONDecodeError:
        raise ModelError(f"model {spec}: its header is not JSON") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        raise ModelError(f"model {spec}: not an {FORMAT} file")
    return Model(str(path), header, arrays)


def check_compatible(model: Model, config: Config, real_sensors: bool = False) -> None:
    """Raise :class:`ModelError` naming the first thing that makes ``model`` unusable under ``config``."""
    h, name = model.header, model.path
    if h.get("montage") != montage_header(config):
        theirs = [s.get("name") for s in h.get("montage", []) if isinstance(s, dict)]
        raise ModelError(
            f"model {name}: trained on montage {h.get('montage_name')!r} {theirs}, "
            f"not this config's {config.montage.name!r} {list(config.montage.names)}"
        )
    if h.get("terrains") != list(config.terrains):
        raise ModelError(f"model {name}: terrains {h.get('terrains')} differ from {list(config.terrains)}")
    if h.get("shaping_digest") != shaping_digest(config):
        raise ModelError(
            f"model {name}: trained with other skc/gvf/policy/learner settings than this config's "
            "(see docs/models.md: train a model for this config)"
        )
    if real_sensors and model.trained_on == SIMULATED and not config.policy.init_allow_simulated:
        raise ModelError(
            f"model {name}: trained on simulated participants; refused on real sensors "
            "(set policy.init_allow_simulated: true to force it)"
        )


def check_members(model: Model, config: Config) -> None:
    """Raise :class:`ModelError` unless the model's deployed net is ``config``'s ``policy.net``, an
    ensemble of ``policy.members`` (with one member, any deployed net: the config names the one run)."""
    members, ours = model.header.get("members", 1), config.policy.members
    if members != ours or (model.header.get("deployed") != config.policy.net and ours > 1):
        raise ModelError(
            f"model {model.path}: its deployed net {model.header.get('deployed')!r} is an ensemble of "
            f"{members}, not this config's {config.policy.net!r} of policy.members = {ours}"
        )


def check_init(spec: str, config: Config, real_sensors: bool = False) -> Model:
    """Read the model ``spec`` names and check it against ``config`` as :func:`apply_model` will: an
    explicit ``--init`` is refused here, before a run starts, rather than started untrained."""
    model = load_model(spec)
    check_compatible(model, config, real_sensors)
    check_members(model, config)
    return model


def apply_model(pipeline: Any, model: Model, real_sensors: bool = False) -> None:
    """Start ``pipeline`` from ``model`` (every net the pipeline runs must be in it, the deployed one
    with as many ensemble members as ``policy.members``)."""
    check_compatible(model, pipeline.config, real_sensors)
    missing = [n for n in pipeline.nets if n not in model.header.get("nets", [])]
    if missing:
        raise ModelError(f"model {model.path}: holds no {missing} net (it has {model.header.get('nets')})")
    check_members(model, pipeline.config)
    try:
        pipeline.start_from(model.arrays)
    except ValueError as err:
        raise ModelError(f"model {model.path}: {err}") from None
