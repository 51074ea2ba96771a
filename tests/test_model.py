"""Model files: round trip through safetensors, refusal with a named reason, no pickle."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from exo_daemon.config import packaged_config
from exo_daemon.model import ModelError, apply_model, load_model, save_model
from exo_daemon.pipeline import Pipeline
from exo_daemon.sample_set import SampleSet


def config(**policy: object):  # type: ignore[no-untyped-def]
    c = packaged_config("hugadb_acc_emg")
    return dataclasses.replace(
        c,
        skc=dataclasses.replace(c.skc, prototypes=200, active=(20, 5)),
        policy=dataclasses.replace(c.policy, net="windowed_latent_gvf", **policy),  # type: ignore[arg-type]
    )


def trained_pipeline() -> Pipeline:
    pipe = Pipeline(config())
    rng = np.random.default_rng(0)
    for t in range(60):
        pipe.step(SampleSet.from_values(t / 33, rng.uniform(-1, 1, 20), None), int(rng.integers(0, 8)))
    return pipe


def test_round_trip_gives_the_same_decisions(tmp_path: Path) -> None:
    pipe = trained_pipeline()
    path = save_model(tmp_path / "m.safetensors", pipe, {"trained_on": "hugadb", "participants": ["01"]})
    model = load_model(str(path))
    assert model.trained_on == "hugadb" and model.header["nets"] == ["windowed_latent_gvf"]
    fresh = Pipeline(config())
    apply_model(fresh, model)
    unit_a, unit_b = pipe.policies["windowed_latent_gvf"], fresh.policies["windowed_latent_gvf"]
    for a, b in zip(unit_a.net.parameters(), unit_b.net.parameters(), strict=True):
        assert np.array_equal(a.detach().numpy(), b.detach().numpy())
    np.testing.assert_array_equal(fresh.gvfs.groups[0].w, pipe.gvfs.groups[0].w)
    assert not fresh.gvfs.groups[0].e.any()  # a model starts a new stream: no eligibility trace
    assert unit_b.learner.updates == unit_a.learner.updates


def test_other_montage_or_settings_are_refused_by_name(tmp_path: Path) -> None:
    path = save_model(tmp_path / "m.safetensors", trained_pipeline(), {"trained_on": "hugadb"})
    model = load_model(str(path))
    other = Pipeline(config(windows=(5,)))
    with pytest.raises(ModelError, match="other skc/gvf/policy"):
        apply_model(other, model)
    paper = packaged_config("default")
    with pytest.raises(ModelError, match="montage"):
        apply_model(
            Pipeline(
                dataclasses.replace(paper, skc=dataclasses.replace(paper.skc, prototypes=200, active=(20, 5)))
            ),
            model,
        )


def test_a_simulated_model_is_refused_on_real_sensors(tmp_path: Path) -> None:
    path = save_model(tmp_path / "m.safetensors", trained_pipeline(), {"trained_on": "synthetic"})
    model = load_model(str(path))
    with pytest.raises(ModelError, match="simulated"):
        apply_model(Pipeline(config()), model, real_sensors=True)
    apply_model(Pipeline(config()), model, real_sensors=False)  # the virtual bus may use it
    # forcing it is possible, but only by saying so in the config
    allowed = config(init_allow_simulated=True)
    from exo_daemon.model import check_compatible

    check_compatible(model, allowed, real_sensors=True)  # the flag is not part of the shaping digest


def test_corrupt_and_foreign_files_are_refused(tmp_path: Path) -> None:
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x00" * 64)
    with pytest.raises(ModelError, match=r"bad\.safetensors"):
        load_model(str(bad))
    with pytest.raises(ModelError, match="no such file"):
        load_model(str(tmp_path / "missing.safetensors"))
    with pytest.raises(ModelError, match="no packaged model"):
        load_model("packaged:nope")
    from safetensors.numpy import save_file

    save_file({"a": np.zeros(2)}, str(tmp_path / "foreign.safetensors"), metadata={"header": "{}"})
    with pytest.raises(ModelError, match="not an exo-daemon-model"):
        load_model(str(tmp_path / "foreign.safetensors"))


def test_a_model_start_keeps_the_fixed_layers_through_learning_and_checkpoints(tmp_path: Path) -> None:
    """learner.fixed_layers applies where a pipeline starts from a model: those layers keep the model's
    weights while the user's selections train the rest, also after a checkpoint restore; the key is
    no part of what the model means (the shaping digest)."""
    path = save_model(tmp_path / "m.safetensors", trained_pipeline(), {"trained_on": "hugadb"})
    model = load_model(str(path))
    c = config()
    assert c.learner.fixed_layers == 1
    pipe = Pipeline(c)
    apply_model(pipe, model)
    unit = pipe.policies["windowed_latent_gvf"]
    assert unit.learner.fixed_layers == 1
    layers = unit.net.linear_layers()
    start = [m.weight.detach().clone() for m in layers]
    rng = np.random.default_rng(1)
    for t in range(40):
        pipe.step(SampleSet.from_values(t / 33, rng.uniform(-1, 1, 20), None), int(rng.integers(0, 8)))
    assert torch.equal(layers[0].weight, start[0]) and not torch.equal(layers[1].weight, start[1])
    restored = Pipeline(c)
    restored.load_state_arrays(pipe.state_arrays())
    assert restored.policies["windowed_latent_gvf"].learner.fixed_layers == 1
    untrained = Pipeline(c)
    assert untrained.policies["windowed_latent_gvf"].learner.fixed_layers == 0  # no model: all layers learn
    every = dataclasses.replace(c, learner=dataclasses.replace(c.learner, fixed_layers=0))
    apply_model(every_pipe := Pipeline(every), model)  # the same model loads under another fixed_layers
    assert every_pipe.policies["windowed_latent_gvf"].learner.fixed_layers == 0
    too_many = dataclasses.replace(c, learner=dataclasses.replace(c.learner, fixed_layers=4))
    with pytest.raises(ModelError, match=r"learner\.fixed_layers"):
        apply_model(Pipeline(too_many), model)
