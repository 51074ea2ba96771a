"""What an operator's config holds for ``exo-daemon run``, and what a model brings (docs/models.md)."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from exo_daemon.config import Config, packaged_config
from exo_daemon.model import ModelError, apply_model, config_from_model, load_model, save_model
from exo_daemon.pipeline import Pipeline
from exo_daemon.sample_set import SampleSet

REPO = Path(__file__).resolve().parents[2]


def _run(config: Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO), "STATE_DIRECTORY": str(cwd / "state")}
    return subprocess.run(
        [sys.executable, "-m", "exo_daemon.cli", "run", "--config", str(config)],
        capture_output=True, text=True, timeout=180, env=env, cwd=cwd,
    )  # fmt: skip


def test_run_refuses_a_config_that_disables_fault_checks(tmp_path: Path) -> None:
    config = tmp_path / "device.yaml"
    config.write_text("safety:\n  disabled: [CHANNEL_STALE, VALUE_NAN]\n", encoding="utf-8")
    out = _run(config, tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"exo-daemon run: {config}: safety.disabled (CHANNEL_STALE, VALUE_NAN) is for replay and evaluation only"
    ]
    assert not (tmp_path / "state").exists()  # refused before anything started


def trained_config() -> Config:
    """Settings a training run chose, none of them the packaged defaults."""
    c = packaged_config("hugadb_acc_emg")
    return dataclasses.replace(
        c,
        skc=dataclasses.replace(c.skc, prototypes=200, active=(20, 5)),
        policy=dataclasses.replace(c.policy, windows=(3, 10), members=1),
        learner=dataclasses.replace(c.learner, lr=0.005),
        training=dataclasses.replace(c.training, epochs=2),
    )


@pytest.fixture(scope="module")
def model_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("model") / "m.safetensors"
    config = trained_config()
    pipe, rng = Pipeline(config), np.random.default_rng(0)
    for t in range(60):  # a few labelled ticks: the int8 build needs calibration rows
        values = rng.uniform(-1, 1, len(config.montage.signals))
        pipe.step(SampleSet.from_values(t / 33, values, None), int(rng.integers(0, len(config.terrains))))
    return save_model(path, pipe, {"trained_on": "hugadb"})


def test_a_model_brings_what_training_decided_and_leaves_the_operators_keys(model_path: Path) -> None:
    operator = packaged_config("hugadb_acc_emg")
    operator = dataclasses.replace(operator, can=dataclasses.replace(operator.can, channel="can1"))
    model = load_model(str(model_path))
    with pytest.raises(ModelError, match="other skc/gvf/policy"):
        apply_model(Pipeline(operator), model)  # as the operator's config alone says: refused
    got = config_from_model(
        operator, model, {"can": {"channel": "can1"}, "policy": {"init": str(model_path)}}
    )
    trained = trained_config()
    assert (got.skc, got.gvf, got.learner, got.training) == (
        trained.skc,
        trained.gvf,
        trained.learner,
        trained.training,
    )
    assert (got.policy.windows, got.policy.members) == ((3, 10), 1)
    assert got.can.channel == "can1" and got.safety == operator.safety and got.zenoh == operator.zenoh
    apply_model(Pipeline(got), model)  # the shaping digest now agrees


def test_a_key_the_config_sets_otherwise_is_refused_by_name(model_path: Path) -> None:
    model = load_model(str(model_path))
    operator = packaged_config("hugadb_acc_emg")
    with pytest.raises(ModelError, match=r"skc\.prototypes is decided by training \(200 in the model\)"):
        config_from_model(operator, model, {"skc": {"prototypes": operator.skc.prototypes}})
    same = dataclasses.replace(operator, skc=trained_config().skc)  # the model's own values: accepted
    assert config_from_model(same, model, {"skc": {"prototypes": 200, "active": [20, 5]}}).skc == same.skc
    fixed = dataclasses.replace(operator, learner=dataclasses.replace(operator.learner, fixed_layers=0))
    kept = config_from_model(fixed, model, {"learner": {"fixed_layers": 0}})
    assert kept.learner.fixed_layers == 0  # how a model goes on learning stays the operator's


def test_a_model_without_the_trained_settings_leaves_the_config(model_path: Path, tmp_path: Path) -> None:
    header = dict(load_model(str(model_path)).header)
    del header["trained_config"]
    old = tmp_path / "old.safetensors"
    save_file(load_file(str(model_path)), str(old), metadata={"header": json.dumps(header)})
    operator = packaged_config("hugadb_acc_emg")
    assert config_from_model(operator, load_model(str(old)), {}) == operator


def test_run_refuses_a_config_that_contradicts_its_model(model_path: Path, tmp_path: Path) -> None:
    config = tmp_path / "device.yaml"
    config.write_text(f"policy:\n  init: {model_path}\nlearner:\n  lr: 0.001\n", encoding="utf-8")
    out = _run(config, tmp_path)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"exo-daemon run: {config}: model {model_path}: learner.lr is decided by training (0.005 in the "
        "model), the config sets 0.001: leave it out of the config"
    ]
