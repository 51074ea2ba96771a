"""Offline population training: the standardization fold is exact, and a trained net generalizes."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from exo_daemon.config import packaged_config
from exo_daemon.config.schema import TrainingConfig
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.nets import build_net
from exo_daemon.training import SensedRecording, _fold_standardization, fill_replay, train


def small_config(net: str = "windowed_latent_gvf"):  # type: ignore[no-untyped-def]
    c = packaged_config("hugadb_acc_emg")
    return dataclasses.replace(
        c,
        skc=dataclasses.replace(c.skc, prototypes=300, active=(30, 10)),
        # one net: an ensemble's training is in tests/pipeline/test_pipeline_ensemble.py
        policy=dataclasses.replace(c.policy, net=net, windows=(4,), members=1),  # type: ignore[arg-type]
    )


def test_folding_the_standardization_is_exact() -> None:
    c = small_config()
    net = build_net("windowed_latent_gvf", 12, 5, 4, c.policy)
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(50, 12))
    p = rng.uniform(0, 1, size=(50, 5))
    mu, sd = x.mean(0), x.std(0) + 1e-6
    with torch.no_grad():
        before = net(torch.tensor((x - mu) / sd, dtype=torch.float32), torch.tensor(p, dtype=torch.float32))
    _fold_standardization(net, 12, mu, sd)
    with torch.no_grad():
        after = net(torch.tensor(x, dtype=torch.float32), torch.tensor(p, dtype=torch.float32))
    np.testing.assert_allclose(after.numpy(), before.numpy(), atol=1e-4)


def _recording(rng: np.random.Generator, pipe: Pipeline, n: int, shift: float) -> SensedRecording:
    """Terrain k puts the mean of signal k high; a per-recording offset plays a participant."""
    unit = pipe.policies[pipe.deployed]
    labels = rng.integers(0, 4, size=n)
    states = rng.uniform(0.2, 0.4, size=(n, 20)) + shift
    states[np.arange(n), labels] += 0.4
    windowed = np.concatenate([states, rng.normal(0, 0.01, size=(n, unit.net.n_signals - 20))], axis=1)
    return SensedRecording("x", states, rng.uniform(0, 1, size=(n, 20)), windowed, labels)


def test_trained_net_decides_a_recording_it_never_saw() -> None:
    c = small_config()
    pipe = Pipeline(c)
    rng = np.random.default_rng(1)
    recs = [_recording(rng, pipe, 1500, s) for s in (0.0, 0.05, -0.05)]
    steps = train(c, recs, pipe, TrainingConfig(epochs=30), seed=0)  # 18 minibatches an epoch
    unit = pipe.policies[pipe.deployed]
    assert steps[pipe.deployed] == unit.learner.updates > 0
    test = _recording(rng, pipe, 1000, 0.02)
    votes = unit.int8.logits_batch(test.windowed, test.predictions).argmax(axis=1)
    assert (votes == test.labels).mean() > 0.9
    assert pipe.model_version() >= 1  # the int8 net was built from the trained one


def test_replay_is_filled_class_balanced() -> None:
    c = small_config()
    pipe = Pipeline(c)
    unit = pipe.policies[pipe.deployed]
    rng = np.random.default_rng(2)
    labels = np.r_[np.zeros(5000, dtype=np.int64), np.ones(50, dtype=np.int64)]
    sig = rng.uniform(0, 1, size=(labels.size, unit.net.n_signals))
    fill_replay(unit, sig, rng.uniform(0, 1, size=(labels.size, 20)), labels, seed=0)
    counts = np.bincount(unit.learner.buffer.labels, minlength=2)
    assert len(unit.learner.buffer) == unit.learner.buffer.capacity
    assert abs(int(counts[1]) - int(counts[0])) <= 0.02 * counts.sum()  # 1 % of the ticks, half the buffer


def test_augmented_wearers_rotate_inertial_triplets_and_scale_emg() -> None:
    from exo_daemon.training import augment_states

    c = small_config()
    rng = np.random.default_rng(3)
    states = rng.uniform(0.4, 0.6, size=(50, 20))  # well inside the ±2 g range: no clipping
    aug = augment_states(
        states, c.montage, np.random.default_rng(4), TrainingConfig(rotate_deg=20.0, gain_sd=0.3)
    )
    lo = np.array([s.min for s in c.montage.signals])
    span = np.array([s.max - s.min for s in c.montage.signals])
    x, y = lo + states * span, lo + aug * span
    for k in range(6):  # each accelerometer's vector keeps its length, and turns
        tri = slice(3 * k, 3 * k + 3)
        np.testing.assert_allclose(
            np.linalg.norm(y[:, tri], axis=1), np.linalg.norm(x[:, tri], axis=1), rtol=1e-9
        )
        assert not np.allclose(y[:, tri], x[:, tri])
    ratio = y[:, 18:] / x[:, 18:]  # EMG: one gain per channel for the whole recording
    np.testing.assert_allclose(ratio, ratio[:1].repeat(50, axis=0), rtol=1e-9)
    assert not np.allclose(ratio, 1.0)


def test_training_is_reproducible_with_dropout_and_leaves_the_global_generator_alone() -> None:
    c = small_config()
    rng = np.random.default_rng(3)
    recs = [_recording(rng, Pipeline(c), 600, s) for s in (0.0, 0.05)]
    opts = TrainingConfig(epochs=2, dropout=0.3)
    weights = []
    for _ in range(2):
        torch.manual_seed(123)
        pipe = Pipeline(c)
        train(c, recs, pipe, opts, seed=0)
        weights.append(
            torch.cat([q.detach().flatten() for q in pipe.policies[pipe.deployed].net.parameters()])
        )
        after = torch.rand(1)
        torch.manual_seed(123)
        assert torch.equal(after, torch.rand(1))  # training drew nothing from the caller's generator
    assert torch.equal(weights[0], weights[1])
    pipe = Pipeline(c)
    train(c, recs, pipe, opts, seed=1)
    other = torch.cat([q.detach().flatten() for q in pipe.policies[pipe.deployed].net.parameters()])
    assert not torch.equal(weights[0], other)  # the seed matters
