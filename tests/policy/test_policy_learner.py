"""CLEAR continual learner: batching, Adam equivalence, determinism, learning, checkpoints, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import predictions_for, timescales, toy_terrains
from safetensors.numpy import load_file, save_file

from exo_daemon.config import ConfigError, config_from_dict
from exo_daemon.config.schema import LearnerConfig, PolicyConfig
from exo_daemon.policy.backprop import BatchGradient
from exo_daemon.policy.int8 import Int8Policy
from exo_daemon.policy.learner import ContinualLearner, FlatAdam, flatten_parameters
from exo_daemon.policy.nets import NET_KINDS, PolicyNet, build_net, torch_logits

N_S, N_T = 10, 4


def _learner(kind: str, seed: int = 0, lr: float = 1e-3) -> ContinualLearner:
    net = build_net(kind, N_S, timescales(kind) * N_S, N_T, PolicyConfig(seed=seed))
    return ContinualLearner(net, LearnerConfig(lr=lr))


def _feed(lrn: ContinualLearner, n: int, seed: int) -> list[float | None]:
    s, p, y = toy_terrains(n, N_S, N_T, seed)
    p = predictions_for(lrn.net.kind, p)
    return [lrn.observe(s[i], p[i], int(y[i])) for i in range(n)]


def _weights(net: PolicyNet) -> list[torch.Tensor]:
    return [v.clone() for v in net.state_dict().values()]


def test_first_step_when_the_recent_window_and_the_replay_draw_are_full() -> None:
    """16 recent samples, and 16 in the reservoir before the 17th arrives (the replayed half is drawn
    from the reservoir as it was before the tick's own sample)."""
    lrn = _learner("latent_gvf")
    losses = _feed(lrn, 20, seed=0)
    assert losses[:16] == [None] * 16
    assert all(isinstance(v, float) and v > 0 for v in losses[16:])
    assert lrn.updates == 4 and lrn.buffer.seen == 20


def test_the_replayed_half_never_holds_the_current_sample() -> None:
    """CLEAR draws the replayed half before the current sample enters the reservoir. Drawn after, each
    of the 184 steps here would replay the sample just added with probability 16/n (about 40 times)."""
    lrn = _learner("latent_gvf")
    s, p, y = toy_terrains(200, N_S, N_T, seed=3)
    n_r, stepped = lrn.cfg.batch_recent, 0
    for i in range(200):
        if lrn.observe(s[i], p[i], int(y[i])) is None:
            continue
        stepped += 1
        replayed = lrn._sig[n_r:]
        assert not (replayed == s[i]).all(axis=1).any(), i
        seen_before = {row.tobytes() for row in s[:i]}
        assert all(row.tobytes() in seen_before for row in replayed)  # all from earlier ticks
    assert stepped == 200 - 16


@pytest.mark.parametrize("fixed", [0, 1])
def test_flat_adam_is_torch_adam(fixed: int) -> None:
    """``fixed`` = 1: ``FlatAdam.start`` past the first layer (ContinualLearner.fix_layers) is torch's Adam
    on the other parameters, and leaves the first layer's weights and moments as they were."""
    ref = build_net("latent_gvf", N_S, N_S, N_T, PolicyConfig())
    mine = build_net("latent_gvf", N_S, N_S, N_T, PolicyConfig())
    flat, grad = flatten_parameters(mine)
    kept = {id(q) for m in ref.linear_layers()[:fixed] for q in (m.weight, m.bias)}
    opt_ref = torch.optim.Adam([q for q in ref.parameters() if id(q) not in kept], lr=0.01, foreach=False)
    opt = FlatAdam(flat.numpy(), grad.numpy(), lr=0.01)  # numpy views of the net's flat storage
    opt.start = sum(m.weight.numel() + m.bias.numel() for m in mine.linear_layers()[:fixed])
    before = flat[: opt.start].clone()
    s, p, y = (torch.from_numpy(a) for a in toy_terrains(32, N_S, N_T, seed=1))
    for _ in range(5):
        opt_ref.zero_grad()
        torch.nn.functional.cross_entropy(ref(s, p), y).backward()
        opt_ref.step()
        grad.zero_()
        torch.nn.functional.cross_entropy(mine(s, p), y).backward()  # a fixed layer's grad is ignored
        opt.step()
    for a, b in zip(ref.parameters(), mine.parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-7)
    assert not torch.equal(ref.out.weight, build_net("latent_gvf", N_S, N_S, N_T, PolicyConfig()).out.weight)
    assert torch.equal(flat[: opt.start], before) and not opt.exp_avg[: opt.start].any()


@pytest.mark.parametrize("first", [0, 1])
@pytest.mark.parametrize("kind", NET_KINDS)
def test_numpy_backprop_matches_autograd(kind: str, first: int) -> None:
    """``first`` > 0 (layers fixed: ContinualLearner.fix_layers): backpropagation stops at that layer,
    the fixed layers' gradients are never written."""
    n_p = timescales(kind) * N_S
    ref = build_net(kind, N_S, n_p, N_T, PolicyConfig(seed=3))
    mine = build_net(kind, N_S, n_p, N_T, PolicyConfig(seed=3))
    flatten_parameters(mine)
    s, p, y = toy_terrains(32, N_S, N_T, seed=4, pred_scale=17.0)
    p = predictions_for(kind, p)
    grad = BatchGradient(mine, 32)
    grad.first = first
    loss = grad.loss_and_grad(s, p, y)
    ref_loss = torch.nn.functional.cross_entropy(
        ref(torch.from_numpy(s), torch.from_numpy(p)), torch.from_numpy(y)
    )
    ref_loss.backward()
    assert loss == pytest.approx(ref_loss.item(), rel=1e-6)
    fixed = {id(q) for m in mine.linear_layers()[:first] for q in (m.weight, m.bias)}
    for (name, a), b in zip(ref.named_parameters(), mine.parameters(), strict=True):
        assert a.grad is not None and b.grad is not None
        if id(b) in fixed:
            assert not b.grad.any(), name  # as allocated by flatten_parameters
            continue
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-4, atol=1e-6, msg=name)
        assert b.grad.abs().sum() > 0, name


@pytest.mark.parametrize("kind", NET_KINDS)
def test_same_seed_same_weights_bit_for_bit(kind: str) -> None:
    a, b = _learner(kind), _learner(kind)
    la, lb = _feed(a, 120, seed=5), _feed(b, 120, seed=5)
    assert la == lb
    for x, y in zip(_weights(a.net), _weights(b.net), strict=True):
        assert torch.equal(x, y)
    c = ContinualLearner(
        build_net(kind, N_S, timescales(kind) * N_S, N_T, PolicyConfig()), LearnerConfig(seed=1)
    )
    _feed(c, 120, seed=5)  # another replay seed draws other batches
    assert not all(torch.equal(x, y) for x, y in zip(_weights(a.net), _weights(c.net), strict=True))


@pytest.mark.parametrize("kind", NET_KINDS)
def test_learns_a_separable_problem(kind: str) -> None:
    lrn = _learner(kind, lr=5e-3)
    losses = _feed(lrn, 500, seed=0)
    s, p, y = toy_terrains(500, N_S, N_T, seed=99, noise=0.1)
    p = predictions_for(kind, p)
    with torch.no_grad():
        acc = (lrn.net(torch.from_numpy(s), torch.from_numpy(p)).argmax(1).numpy() == y).mean()
    assert acc >= 0.95, acc
    first = np.mean([v for v in losses[15:65] if v is not None])
    last = np.mean([v for v in losses[-50:] if v is not None])
    assert last < 0.3 * first


def test_gvf_nets_use_predictions_the_control_net_cannot() -> None:
    """Labels that only the predictions reveal: GVF nets learn them, the control net stays near chance."""
    rng = np.random.default_rng(0)
    n = 900
    y = rng.integers(0, 2, n)
    s = rng.random((n, N_S)).astype(np.float32)
    p = (0.3 * rng.random((n, N_S)) + 0.6 * y[:, None]).astype(np.float32)
    acc = {}
    for kind in NET_KINDS:
        net = build_net(kind, N_S, timescales(kind) * N_S, 2, PolicyConfig())
        lrn, pk = ContinualLearner(net, LearnerConfig(lr=5e-3)), predictions_for(kind, p)
        for i in range(400):
            lrn.observe(s[i], pk[i], int(y[i]))
        with torch.no_grad():
            out = lrn.net(torch.from_numpy(s[400:]), torch.from_numpy(pk[400:]))
        acc[kind] = (out.argmax(1).numpy() == y[400:]).mean()
    assert acc["latent_gvf"] > 0.95 and acc["input_gvf"] > 0.95, acc
    assert acc["control"] < 0.65, acc


def test_checkpoint_round_trip_continues_bit_for_bit(tmp_path: Path) -> None:
    a = _learner("latent_gvf")
    _feed(a, 80, seed=2)
    path = str(tmp_path / "learner.safetensors")
    save_file(a.state_arrays(), path)  # arrays only: no pickle anywhere
    b = _learner("latent_gvf", seed=42)
    b.load_state_arrays(load_file(path))
    assert b.updates == a.updates
    la, lb = _feed(a, 40, seed=3), _feed(b, 40, seed=3)
    assert la == lb
    for x, y in zip(_weights(a.net), _weights(b.net), strict=True):
        assert torch.equal(x, y)


def test_checkpoint_of_another_net_is_refused() -> None:
    a = _learner("latent_gvf")
    _feed(a, 20, seed=2)
    other = ContinualLearner(build_net("input_gvf", N_S, N_S, N_T, PolicyConfig()), LearnerConfig())
    with pytest.raises(ValueError, match="shape"):
        other.load_state_arrays(a.state_arrays())
    with pytest.raises(ValueError, match="incomplete"):
        other.load_state_arrays({})


def test_bad_input_is_a_clear_error_and_stores_nothing() -> None:
    lrn = _learner("latent_gvf")
    _feed(lrn, 20, seed=0)
    before = _weights(lrn.net)
    good = np.zeros(N_S, np.float32)
    bad_cases = [
        (np.zeros(N_S + 1), good, 0, "shapes"),
        (good, np.zeros((1, N_S)), 0, "shapes"),
        (np.full(N_S, np.nan), good, 0, "finite"),
        (good, np.full(N_S, np.inf), 0, "finite"),
        (good, good, N_T, "terrain index"),
        (good, good, -1, "terrain index"),
        (good, good, 1.5, "terrain index"),
    ]
    for s, p, y, msg in bad_cases:
        with pytest.raises(ValueError, match=msg):
            lrn.observe(s, p, y)  # type: ignore[arg-type]
    assert lrn.buffer.seen == 20 and lrn.updates == 4
    for x, y2 in zip(before, _weights(lrn.net), strict=True):
        assert torch.equal(x, y2)


def test_encoder_sizes_must_decrease_in_the_config() -> None:
    with pytest.raises(ConfigError, match=r"policy\.encoder\[1\].*strictly decrease"):
        config_from_dict({"policy": {"encoder": [32, 64]}})
    assert config_from_dict({"policy": {"encoder": [48, 24, 12]}}).policy.encoder == (48, 24, 12)


@pytest.mark.parametrize(
    ("kind", "encoder", "head"), [("latent_gvf", (16,), ()), ("input_gvf", (24, 12, 6), (8, 8))]
)
def test_other_layer_layouts(kind: str, encoder: tuple[int, ...], head: tuple[int, ...]) -> None:
    """Backprop and int8 handle any depth, including predictions joining the output layer directly."""
    cfg = PolicyConfig(encoder=encoder, head=head)
    ref, mine = build_net(kind, N_S, N_S, N_T, cfg), build_net(kind, N_S, N_S, N_T, cfg)
    flatten_parameters(mine)
    s, p, y = toy_terrains(32, N_S, N_T, seed=8, pred_scale=17.0)
    BatchGradient(mine, 32).loss_and_grad(s, p, y)
    torch.nn.functional.cross_entropy(
        ref(torch.from_numpy(s), torch.from_numpy(p)), torch.from_numpy(y)
    ).backward()
    for a, b in zip(ref.parameters(), mine.parameters(), strict=True):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-4, atol=1e-6)
    lrn = ContinualLearner(mine, LearnerConfig(lr=5e-3))
    _feed(lrn, 300, seed=0)
    q = Int8Policy.from_float(mine, *lrn.calibration_arrays(256))
    s2, p2, _ = toy_terrains(200, N_S, N_T, seed=9)
    batch = q.logits_batch(s2, p2)
    np.testing.assert_array_equal(np.stack([q.logits(s2[i], p2[i]) for i in range(200)]), batch)
    assert (batch.argmax(1) == torch_logits(mine, s2, p2).argmax(1)).mean() >= 0.97


def test_calibration_arrays_come_from_the_reservoir() -> None:
    lrn = _learner("latent_gvf")
    _feed(lrn, 40, seed=0)
    s, p = lrn.calibration_arrays(256)
    assert s.shape == (40, N_S) and p.shape == (40, N_S)
    np.testing.assert_array_equal(s, lrn.buffer.signals[:40])
    s[:] = -1  # a copy
    assert lrn.buffer.signals.min() >= 0
