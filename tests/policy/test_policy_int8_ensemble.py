"""int8 ensemble (:class:`Int8Ensemble`, docs/method.md §4): K builds of one net side by side give
each member's own logits bit for bit, also after a member's build is swapped, and refuse builds of
different nets."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import toy_terrains

from exo_daemon.config.schema import PolicyConfig
from exo_daemon.policy.ensemble import Int8Ensemble
from exo_daemon.policy.int8 import Int8Policy
from exo_daemon.policy.nets import NET_KINDS, PolicyNet, build_net

N_S, N_T = 30, 7


def _members(kind: str, k: int = 3) -> tuple[list[PolicyNet], tuple[Int8Policy, ...], np.ndarray, np.ndarray]:
    """``k`` nets of ``kind`` from their own seeds, each quantized on its own slice of the toy rows."""
    s, p, _ = toy_terrains(1200, N_S, N_T, seed=0, noise=0.6, pred_scale=1 / (1 - 0.94))
    n_p = 2 * N_S if kind == "multiscale_gvf" else N_S
    p = np.concatenate((p, 0.5 * p), axis=1) if n_p > N_S else p
    nets = [build_net(kind, N_S, n_p, N_T, PolicyConfig(seed=m)) for m in range(k)]
    builds = tuple(
        Int8Policy.from_float(net, s[200 * m : 200 * m + 200], p[200 * m : 200 * m + 200])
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
    later = builds[1].requantized(nets[1])  # the same grids, new weights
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
