"""int8 ensemble (:class:`Int8Ensemble`, docs/method.md §4): K builds of one net side by side give
each member's own logits bit for bit, also after a member's build is swapped, and refuse builds of
different nets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import toy_terrains

from exo_daemon.config.schema import PolicyConfig
from exo_daemon.policy.int8 import Int8Ensemble, Int8Policy
from exo_daemon.policy.nets import NET_KINDS, PolicyNet, build_net

N_S, N_T = 30, 7


def _members(kind: str, k: int = 3) -> tuple[list[PolicyNet], tuple[Int8Policy, ...], np.ndarray, np.ndarray]:
    """``k`` nets of ``kind`` from their own seeds, each quantized on its own slice of the toy rows."""
    s, p, _ = toy_terrains(1200, N_S, N_T, seed=0, noise=0.6, pred_scale=1 / (1 - 0.94))
    n_p = 2 * N_S if kind == "multiscale_gvf" else N_S
    p = np.concatenate((p, 0.5 * p), axis=1) if n_p > N_S else p
    nets = [build_net(kind, N_S, n_p, N_T, PolicyConfig(seed=m)) for m in range(k)]
    builds = tuple(
        Int8Policy.from_float(net, s[200 * m : 200 * m + 200], p[200 * m : 200 * m + 200], fixed=1)
        for m, net in enumerate(nets)
    )
    return nets, builds, s[800:], p[800:]


@pytest.mark.parametrize("kind", NET_KINDS)
def test_side_by_side_logits_are_each_members_own(kind: str) -> None:
    _, builds, s, p = _members(kind)
    stack = Int8Ensemble(builds)
    for i in range(100):
        own = np.stack([b.logits(s[i], p[i]) for b in builds])
        got = stack.logits(s[i], p[i])
        assert got.dtype == np.float32 and got.shape == (3, N_T)
        np.testing.assert_array_equal(got, own)
    assert not np.array_equal(own[0], own[1])  # the members are different nets


def test_swapped_members_decide_with_their_new_builds() -> None:
    nets, builds, s, p = _members("windowed_latent_gvf")
    stack = Int8Ensemble(builds)
    with torch.no_grad():
        nets[1].linear_layers()[-1].weight.mul_(1.5)  # a later layer learns; the first stays fixed
        nets[2].linear_layers()[0].weight.mul_(0.5)
    later = builds[1].requantized(nets[1], fixed=1)  # takes over the first layer's arrays
    recalibrated = Int8Policy.from_float(nets[2], s[:200], p[:200])  # every layer and grid new
    stack.swap(1, later)
    stack.swap(2, recalibrated)
    now = (builds[0], later, recalibrated)
    assert stack.members == list(now)
    for i in range(50):
        own = np.stack([b.logits(s[i], p[i]) for b in now])
        np.testing.assert_array_equal(stack.logits(s[i], p[i]), own)
    assert not np.array_equal(own[1], builds[1].logits(s[i], p[i]))  # the swaps changed the votes
    assert not np.array_equal(own[2], builds[2].logits(s[i], p[i]))


def test_builds_of_different_nets_are_refused() -> None:
    _, wide, _, _ = _members("windowed_latent_gvf", k=2)
    _, other, _, _ = _members("control", k=1)
    with pytest.raises(ValueError, match="one net"):
        Int8Ensemble((*wide, *other))
    stack = Int8Ensemble(wide)
    with pytest.raises(ValueError, match="one net"):
        stack.swap(0, other[0])
    assert stack.members == list(wide)


def test_an_ensemble_checks_its_input() -> None:
    _, builds, s, p = _members("latent_gvf")
    stack = Int8Ensemble(builds)
    nan = s[0].copy()
    nan[2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        stack.logits(nan, p[0])
    with pytest.raises(ValueError, match="shape"):
        stack.logits(s[0][:-1], p[0])


def test_a_first_layer_beyond_float32_runs_in_float64_alone_and_stacked() -> None:
    """The first layer's integer products run in float32 where ``Σ_j |Wq_ij|·255 + |Bq_i| < 2^24`` (exact),
    else in float64: one build of each kind gives the literal int8 scheme's logits, and stacks of mixed
    members (a float32 stack given a float64 build is stacked again) give each member's own."""
    _, builds, s, p = _members("windowed_latent_gvf")
    arrays = builds[1].state_arrays()
    arrays["layer0/bias_q"] = arrays["layer0/bias_q"] + np.int32(2**25)  # one bound past 2^24
    wide = Int8Policy(arrays)
    assert builds[1]._layers[0][0].dtype == np.float32 and wide._layers[0][0].dtype == np.float64
    for i in range(50):
        np.testing.assert_array_equal(
            wide.logits(s[i], p[i]), wide.logits_batch(s[i : i + 1], p[i : i + 1])[0]
        )
    stack = Int8Ensemble(builds)
    assert stack._stacks[0][0].dtype == np.float32
    stack.swap(1, wide)
    assert stack._stacks[0][0].dtype == np.float64 and stack.members == [builds[0], wide, builds[2]]
    mixed = Int8Ensemble((builds[0], wide, builds[2]))
    for got in (stack, mixed):
        for i in range(50):
            own = np.stack([b.logits(s[i], p[i]) for b in got.members])
            np.testing.assert_array_equal(got.logits(s[i], p[i]), own)
    stack.swap(1, builds[1])  # a float32 build into a float64 stack: exact, no restack
    assert stack._stacks[0][0].dtype == np.float64
    for i in range(50):
        np.testing.assert_array_equal(
            stack.logits(s[i], p[i]), np.stack([b.logits(s[i], p[i]) for b in builds])
        )
