"""The deployed net as an ensemble (``policy.members``, docs/method.md §4): its probabilities are the
mean of its members', each labelled tick trains one member in turn, and it trains, saves and restores."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.bench import synthetic_stream
from exo_daemon.config import ConfigError, config_from_dict, packaged_config
from exo_daemon.config.schema import TrainingConfig
from exo_daemon.evaluation.protocols import frozen_decisions
from exo_daemon.model import ModelError, apply_model, load_model, save_model
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.ensemble import softmax
from exo_daemon.sample_set import SampleSet
from exo_daemon.training import SensedRecording, train

MEMBERS = ("windowed_latent_gvf", "windowed_latent_gvf#1", "windowed_latent_gvf#2")


def config(members: int = 3):  # type: ignore[no-untyped-def]
    c = packaged_config("hugadb_acc_emg")
    return dataclasses.replace(
        c,
        skc=dataclasses.replace(c.skc, prototypes=200, active=(20, 5)),
        policy=dataclasses.replace(c.policy, windows=(4,), members=members),
    )


def stream(pipe: Pipeline, n: int, seed: int = 0, labels: bool = True) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for t in range(n):
        s = SampleSet.from_values(t / 33, rng.uniform(-1, 1, 20), None)
        out.append(pipe.step(s, int(rng.integers(0, 8)) if labels else None).probs)
    return out


def test_an_ensemble_decides_on_the_mean_of_its_members_probabilities() -> None:
    pipe = Pipeline(config(), nets=("control",))
    assert pipe.members["windowed_latent_gvf"] == MEMBERS and pipe.members["control"] == ("control",)
    assert tuple(pipe.policies) == (*MEMBERS, "control") and pipe.nets == ("windowed_latent_gvf", "control")
    first = [pipe.policies[k].net.encoder[0].weight.detach().numpy() for k in MEMBERS]
    assert not np.array_equal(first[0], first[1]) and not np.array_equal(first[1], first[2])  # own seeds
    stream(pipe, 40)
    r = pipe.infer(SampleSet.from_values(2.0, np.linspace(-1, 1, 20), None))
    sensed = pipe._last
    assert sensed is not None
    each = [softmax(pipe.policies[k].int8.logits(*sensed.inputs(pipe.policies[k]))) for k in MEMBERS]
    np.testing.assert_array_equal(r.probs, np.mean(each, axis=0))  # side by side: each member's own
    assert not np.allclose(each[0], each[1])  # the mean is not one member's vote
    assert set(r.net_probs) == {"windowed_latent_gvf", "control"}  # members are not nets of their own


def test_untrained_members_all_learn_and_from_a_model_they_take_turns() -> None:
    from exo_daemon.model import start_arrays

    c = config_from_dict({"skc": {"prototypes": 200, "active": [20, 5]}, "policy": {"members": 3}})
    n = 90
    sets, labels = synthetic_stream(c, n, seed=3)
    pipe = Pipeline(c)  # untrained: every layer learns, and every member on every labelled tick
    for s, y in zip(sets, labels, strict=True):
        pipe.step(s, y)
    units = [pipe.policies[k] for k in pipe.members[pipe.deployed]]
    # a step needs a full recent window and the replay's half (exo_daemon/policy/learner.py)
    ready = [t for t in range(n) if t + 1 >= c.learner.batch_recent and t >= c.learner.batch_replay]
    assert [u.learner.updates for u in units] == [len(ready)] * 3
    assert pipe.learner_updates() == 3 * len(ready) and pipe.model_version() == sum(u.version for u in units)
    assert {len(u.learner.buffer) for u in units} == {n}  # every member stored every labelled tick

    started = Pipeline(c)  # from a model (its first layer fixed): the labelled ticks are dealt in turn
    started.start_from(start_arrays(pipe.state_arrays()))
    before = [started.policies[k].learner.updates for k in started.members[started.deployed]]
    seen = started.policies[started.members[started.deployed][0]].learner.buffer.seen
    for t, (s, y) in enumerate(zip(sets, labels, strict=True)):
        started.step(s, y if t % 3 else None)  # labels on two ticks of three still reach every member
    after = [started.policies[k].learner.updates for k in started.members[started.deployed]]
    k = sum(1 for t in range(n) if t % 3)
    assert [b - a for a, b in zip(before, after, strict=True)] == [
        sum((seen + i) % 3 == m for i in range(k)) for m in range(3)
    ]


def test_an_ensemble_trains_each_member_on_its_own_wearers_and_decides_unseen_ticks() -> None:
    c = config()
    pipe = Pipeline(c)
    rng = np.random.default_rng(1)
    unit = pipe.policies[pipe.deployed]

    def recording(n: int, shift: float) -> SensedRecording:
        labels = rng.integers(0, 4, size=n)
        states = np.clip(rng.uniform(0.2, 0.4, size=(n, 20)) + shift, 0, 1)
        states[np.arange(n), labels] += 0.4
        windowed = np.concatenate([states, rng.normal(0, 0.01, size=(n, unit.net.n_signals - 20))], axis=1)
        return SensedRecording("x", states, rng.uniform(0, 1, size=(n, 20)), windowed, labels)

    recs = [recording(900, s) for s in (0.0, 0.05, -0.05)]
    steps = train(c, recs, pipe, TrainingConfig(epochs=20, augment=1), seed=0)
    assert set(steps) == set(MEMBERS) and all(v > 0 for v in steps.values())
    w = [pipe.policies[k].net.out.weight.detach().numpy() for k in MEMBERS]
    assert not np.allclose(w[0], w[1])
    test = recording(600, 0.02)
    probs, votes = frozen_decisions(pipe, test)
    each = [softmax(pipe.policies[k].int8.logits_batch(test.windowed, test.predictions)) for k in MEMBERS]
    np.testing.assert_allclose(probs[pipe.deployed], np.mean(each, axis=0), rtol=1e-6)
    assert (probs[pipe.deployed].argmax(axis=1) == test.labels).mean() > 0.9
    assert (votes[pipe.deployed] == test.labels).mean() > 0.9  # the float ensemble's votes


def test_an_ensemble_round_trips_through_checkpoints_and_models(tmp_path: Path) -> None:
    pipe = Pipeline(config())
    stream(pipe, 60)
    arrays = pipe.state_arrays()
    assert {k.split("/")[1] for k in arrays if k.startswith("policy/")} == set(MEMBERS)
    again = Pipeline(config())
    again.load_state_arrays(arrays)
    for key in MEMBERS:  # a restore builds each int8 net afresh: so does the original here
        pipe.requantize(key, full=True)
    rng = np.random.default_rng(5)
    rows = (rng.uniform(0, 1, (50, pipe.windows.size)), rng.uniform(0, 1, (50, pipe.gvfs.n_gvfs)))
    a, b = (p.batch_probs(p.deployed, lambda u: rows)[0] for p in (pipe, again))
    assert np.array_equal(a, b)
    path = save_model(tmp_path / "m.safetensors", pipe, {"trained_on": "hugadb"})
    model = load_model(str(path))
    assert model.header["members"] == 3 and model.header["nets"] == ["windowed_latent_gvf"]
    apply_model(Pipeline(config()), model)
    with pytest.raises(ModelError, match=r"ensemble of 3.*policy\.members = 1"):
        apply_model(Pipeline(config(members=1)), model)
    single = save_model(tmp_path / "one.safetensors", Pipeline(config(members=1)), {"trained_on": "hugadb"})
    with pytest.raises(ModelError, match=r"ensemble of 1.*policy\.members = 3"):
        apply_model(Pipeline(config()), load_model(str(single)))


def test_policy_members_out_of_range_is_a_config_error_naming_the_key() -> None:
    with pytest.raises(ConfigError, match=r"policy\.members"):
        config_from_dict({"policy": {"members": 0}})
