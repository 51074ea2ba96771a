"""The daemon starts from ``policy.init`` when it has no checkpoint, and says when it cannot."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.config import Config, config_from_dict
from exo_daemon.daemon.checkpoint import CheckpointStore
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.service import Daemon
from exo_daemon.model import save_model
from exo_daemon.pipeline import Pipeline
from exo_daemon.sample_set import SampleSet

SMALL = {"skc": {"prototypes": 300, "active": [30, 10]}, "learner": {"requantize_every": 25}}


class NoFrames:
    def drain(self) -> None:
        return None

    def poll(self, t: float) -> SampleSet:  # pragma: no cover - the tests do not tick
        raise StopIteration


def model_file(tmp_path: Path, config: Config, trained_on: str) -> Path:
    pipe = Pipeline(config)
    rng = np.random.default_rng(0)
    n = len(config.montage.signals)
    for t in range(80):
        pipe.step(SampleSet.from_values(t / 33, rng.uniform(0, 500, n), None), int(rng.integers(0, 7)))
    return save_model(tmp_path / "lab.safetensors", pipe, {"trained_on": trained_on, "participants": ["01"]})


def start(config: Config, tmp_path: Path) -> Daemon:
    d = Daemon(config, NoFrames(), None, VirtualClock(), store=CheckpointStore(tmp_path / "ckpt", keep=2))
    d.restore()
    return d


def test_without_a_checkpoint_the_daemon_starts_from_the_model(tmp_path: Path) -> None:
    config = config_from_dict(SMALL)
    path = model_file(tmp_path, config, "logs")
    d = start(
        dataclasses.replace(config, policy=dataclasses.replace(config.policy, init=str(path))), tmp_path
    )
    assert d.restore_status == "initial_model"
    assert d.pipeline.learner_updates() > 0  # the model's learner state, not a fresh one


def test_an_empty_init_starts_untrained_and_says_so(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING):
        d = start(config_from_dict(SMALL), tmp_path)
    assert d.restore_status == "fresh_start"
    assert "policy.init is empty" in caplog.text
    assert d.pipeline.learner_updates() == 0


def test_a_simulator_model_is_refused_on_a_real_bus(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    config = config_from_dict(SMALL)
    path = model_file(tmp_path, config, "synthetic")
    real = dataclasses.replace(
        config,
        can=dataclasses.replace(config.can, interface="socketcan", channel="can0"),
        policy=dataclasses.replace(config.policy, init=str(path)),
    )
    with caplog.at_level(logging.ERROR):
        d = start(real, tmp_path)
    assert d.restore_status == "fresh_start" and "simulated" in caplog.text
    assert d.pipeline.learner_updates() == 0
    allowed = dataclasses.replace(real, policy=dataclasses.replace(real.policy, init_allow_simulated=True))
    assert start(allowed, tmp_path).restore_status == "initial_model"
