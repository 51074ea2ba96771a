"""Fixed leading layers (``learner.fixed_layers``; the gradient and Adam against torch:
test_policy_learner.py): untouched weights on the fixed layers, checkpoints, and int8 rebuilds that give
a fresh quantization's arrays while a layer stays fixed and after it moves."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import predictions_for, timescales, toy_terrains

from exo_daemon.config.schema import LearnerConfig, PolicyConfig
from exo_daemon.policy.int8 import Int8Policy
from exo_daemon.policy.learner import ContinualLearner
from exo_daemon.policy.nets import build_net
from exo_daemon.policy.quantize import calibrate, quantize

N_S, N_T = 10, 4


def _learner(kind: str = "latent_gvf", fixed: int = 1) -> ContinualLearner:
    net = build_net(kind, N_S, timescales(kind) * N_S, N_T, PolicyConfig(seed=1))
    lrn = ContinualLearner(net, LearnerConfig(lr=0.01))
    lrn.fix_layers(fixed)
    return lrn


def _feed(lrn: ContinualLearner, n: int, seed: int) -> None:
    s, p, y = toy_terrains(n, N_S, N_T, seed)
    p = predictions_for(lrn.net.kind, p)
    for i in range(n):
        lrn.observe(s[i], p[i], int(y[i]))


def test_a_learner_with_a_fixed_layer_keeps_it_and_learns_the_rest() -> None:
    lrn = _learner(fixed=1)
    layers = lrn.net.linear_layers()
    start = [m.weight.detach().clone() for m in layers]
    _feed(lrn, 80, seed=2)
    assert lrn.updates > 0
    assert torch.equal(layers[0].weight, start[0])
    assert all(not torch.equal(m.weight, w) for m, w in zip(layers[1:], start[1:], strict=True))
    lrn.fix_layers(0)  # every layer learns again
    _feed(lrn, 20, seed=3)
    assert not torch.equal(layers[0].weight, start[0])


def test_fixed_layers_out_of_range_name_the_key() -> None:
    lrn = _learner(fixed=0)
    n = len(lrn.net.linear_layers())
    for bad in (-1, n, n + 3):
        with pytest.raises(ValueError, match=r"learner\.fixed_layers"):
            lrn.fix_layers(bad)


def test_checkpoints_keep_the_fixed_layers() -> None:
    a = _learner(fixed=2)
    _feed(a, 40, seed=2)
    arrays = a.state_arrays()
    b = _learner(fixed=0)
    b.load_state_arrays(arrays)
    assert b.fixed_layers == 2
    old = {k: v for k, v in arrays.items() if k != "learner/fixed_layers"}  # a checkpoint from before
    b.load_state_arrays(old)
    assert b.fixed_layers == 0
    for bad in (np.array([9]), np.array([1, 1]), np.array([0.5])):
        with pytest.raises(ValueError, match="fixed_layers"):
            b.load_state_arrays({**arrays, "learner/fixed_layers": bad})


def test_int8_rebuilds_of_a_fixed_layer_net_are_fresh_quantizations() -> None:
    lrn = _learner(fixed=1)
    net = lrn.net
    _feed(lrn, 40, seed=5)
    rows = lrn.calibration_arrays(200)
    cal = calibrate(net, *rows)  # what from_float calibrates on: the same grids
    built = Int8Policy.from_float(net, *rows)
    _feed(lrn, 10, seed=6)  # layer 0 fixed: its arrays stay, the later ones move
    again = built.requantized(net)
    np.testing.assert_array_equal(again.layers[0].weight_q, built.layers[0].weight_q)
    assert not np.array_equal(again.layers[1].weight_q, built.layers[1].weight_q)
    unfixed = built.requantized(net)
    kept = built.requantized(net, keep=1)  # the ensemble's rebuild of a fixed-layer net
    assert kept.layers[0] is built.layers[0] and kept.layers[1] is not built.layers[1]
    expected = quantize(net, cal)[0]
    for build in (again, unfixed, kept):
        got = build.state_arrays()
        assert sorted(got) == sorted(expected)
        assert all(np.array_equal(got[k], v) and got[k].dtype == v.dtype for k, v in expected.items())
    got = again.state_arrays()
    with torch.no_grad():  # layer 0 changed after all: quantized again, not taken over
        net.linear_layers()[0].weight[0, 0] += 0.25
    moved = again.requantized(net).state_arrays()
    fresh = quantize(net, cal)[0]
    assert not np.array_equal(moved["layer0/weight_q"], got["layer0/weight_q"])
    assert all(np.array_equal(moved[k], v) for k, v in fresh.items())
    _feed(lrn, 10, seed=7)
    cal2 = calibrate(net, *lrn.calibration_arrays(200))
    newer = again.requantized(net, cal2, keep=1)  # another calibration: every layer on its grids
    assert not np.array_equal(newer.state_arrays()["layer0/bias_q"], moved["layer0/bias_q"])
    assert all(np.array_equal(newer.state_arrays()[k], v) for k, v in quantize(net, cal2)[0].items())
    x = rows[0][:20]
    p = rows[1][:20]
    assert all(np.array_equal(newer.logits(x[i], p[i]), Int8Policy(quantize(net, cal2)[0]).logits(x[i], p[i]))
               for i in range(20))  # fmt: skip
