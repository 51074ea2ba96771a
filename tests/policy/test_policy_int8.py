"""int8 policy: agreement with the float net on held-out data, real integer dtypes, exactness of the
fast path against the literal int8/int32 scheme, checkpoints, immutability and bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import toy_terrains
from safetensors.numpy import load_file, save_file

from exo_daemon.config.schema import PolicyConfig
from exo_daemon.policy.backprop import BatchGradient
from exo_daemon.policy.int8 import Int8Policy
from exo_daemon.policy.learner import FlatAdam, flatten_parameters
from exo_daemon.policy.nets import NET_KINDS, PolicyNet, build_net, torch_logits
from exo_daemon.policy.replay import ReservoirBuffer

N_S, N_T, PRED_SCALE = 30, 7, 1 / (1 - 0.94)  # predictions as raw discounted sums: ~17x the signals
Data = tuple[np.ndarray, np.ndarray, np.ndarray]


def _n_pred(kind: str) -> int:
    return 2 * N_S if kind == "multiscale_gvf" else N_S  # multiscale: predictions at two timescales


def _for_kind(kind: str, data: Data) -> Data:
    """The toy data with the predictions ``kind`` takes (a second, damped timescale for multiscale)."""
    s, p, y = data
    return (s, np.concatenate((p, 0.5 * p), axis=1), y) if _n_pred(kind) > N_S else data


def _train(kind: str, train: Data) -> PolicyNet:
    """200 Adam steps on mini-batches of 300 (NumPy backprop: checked against autograd elsewhere)."""
    net = build_net(kind, N_S, _n_pred(kind), N_T, PolicyConfig())
    flat, grad = flatten_parameters(net)
    gradient, opt = BatchGradient(net, 300), FlatAdam(flat.numpy(), grad.numpy(), lr=1e-2)
    for step in range(200):
        rows = slice(300 * (step % 10), 300 * (step % 10 + 1))
        gradient.loss_and_grad(train[0][rows], train[1][rows], train[2][rows])
        opt.step()
    return net


@pytest.fixture(scope="module")
def trained() -> dict[str, tuple[PolicyNet, Int8Policy, Data]]:
    """Each kind trained on 3000 samples, quantized with scales calibrated on a 256-sample reservoir."""
    train = toy_terrains(3000, N_S, N_T, seed=0, noise=0.6, pred_scale=PRED_SCALE)
    held_out = toy_terrains(2000, N_S, N_T, seed=1, noise=0.6, pred_scale=PRED_SCALE)
    out = {}
    for kind in NET_KINDS:
        tr, ho = _for_kind(kind, train), _for_kind(kind, held_out)
        buf = ReservoirBuffer(256, N_S, _n_pred(kind), seed=0)
        for i in range(len(tr[2])):
            buf.add(tr[0][i], tr[1][i], int(tr[2][i]))
        net = _train(kind, tr)
        out[kind] = (net, Int8Policy.from_float(net, buf.signals, buf.predictions), ho)
    return out


@pytest.mark.parametrize("kind", NET_KINDS)
def test_int8_agrees_with_float_on_held_out_samples(kind: str, trained: dict) -> None:
    net, q, (s, p, y) = trained[kind]
    fl = torch_logits(net, s, p)
    ql = q.logits_batch(s, p)
    assert ql.dtype == np.float32 and ql.shape == (len(y), N_T)
    float_acc = (fl.argmax(1) == y).mean()
    assert 0.6 < float_acc < 1.0, float_acc  # trained, yet with borderline samples to disagree on
    agreement = (fl.argmax(1) == ql.argmax(1)).mean()
    logit_range = fl.max() - fl.min()
    max_err = float(np.abs(fl - ql).max() / logit_range)
    mean_err = float(np.abs(fl - ql).mean() / logit_range)
    print(
        f"{kind}: float acc {float_acc:.3f}, int8 top-1 agreement {agreement:.4f}, "
        f"|logit error| / logit range: max {max_err:.4f}, mean {mean_err:.5f}"
    )
    assert agreement >= 0.99
    assert mean_err < 0.005
    # Rows on which no code saturates carry rounding error only: the original bound holds there.
    inputs, _ = q.int8_activations_batch(s, p)
    saturated = np.any([(x == 127).any(axis=1) for x in inputs], axis=0)
    row_err = np.abs(fl - ql).max(axis=1) / logit_range
    print(f"  {saturated.sum()} rows saturate a code; max error elsewhere {row_err[~saturated].max():.4f}")
    assert saturated.mean() < 0.05 and row_err[~saturated].max() < 0.05
    # The tail is the saturated rows, held-out outliers beyond 1.2x the 256 calibration rows' range.
    # Measured: the worst, Input-GVF, 0.106 of the range on 3 of 2000 rows (multiscale 0.056 on 2), the
    # same with the previous quantizer (GPTQ, every refinement): range, not rounding. Hence 0.15 there.
    assert max_err < 0.15


@pytest.mark.parametrize("kind", NET_KINDS)
def test_logit_error_bound_within_the_calibrated_range(kind: str, trained: dict) -> None:
    """Calibrated on data that cover the evaluated samples, nothing saturates: the error is rounding only."""
    net, _, (s, p, _) = trained[kind]
    q = Int8Policy.from_float(net, s, p)
    fl, ql = torch_logits(net, s, p), q.logits_batch(s, p)
    max_err = float(np.abs(fl - ql).max() / (fl.max() - fl.min()))
    print(f"{kind}: calibrated on the evaluated set, max |logit error| / logit range {max_err:.4f}")
    assert max_err < 0.02


@pytest.mark.parametrize("kind", NET_KINDS)
def test_fast_single_path_is_bit_identical_to_the_literal_int8_scheme(kind: str, trained: dict) -> None:
    _, q, (s, p, _) = trained[kind]
    batch = q.logits_batch(s[:300], p[:300])
    single = np.stack([q.logits(s[i], p[i]) for i in range(300)])
    np.testing.assert_array_equal(single, batch)
    single64 = q.logits(s[0].astype(np.float64), p[0].astype(np.float64))  # dtype of the input is free
    np.testing.assert_array_equal(single64, batch[0])


def test_arrays_are_really_int8_and_int32(trained: dict) -> None:
    _, q, (s, p, _) = trained["latent_gvf"]
    st = q.state_arrays()
    n_layers = int(st["meta"][4])
    assert n_layers == 4  # encoder 64, 32; head 32; out
    for i in range(n_layers):
        assert st[f"layer{i}/weight_q"].dtype == np.int8
        assert st[f"layer{i}/bias_q"].dtype == np.int32
        top = np.abs(st[f"layer{i}/weight_q"].astype(int)).max(axis=1)
        assert top.max() <= 127
        if i < n_layers - 1:  # rint layers: the per-channel scale uses the whole range in every row
            assert (top == 127).all()
    inputs, acc = q.int8_activations_batch(s[:100], p[:100])
    assert [x.dtype for x in inputs] == [np.int8] * n_layers and acc.dtype == np.int32
    # non-negative inputs and post-ReLU activations: code offset 0, all 256 codes on [0, max]
    assert st["input_offsets"].tolist() == [0, 0]
    assert inputs[1].min() == -128 and inputs[1].max() > 100
    assert inputs[2].shape[1] == 32 + N_S  # latent: int8 predictions joined after the encoder
    s_step, p_step = st["signals/step"], st["predictions/step"]  # one step per column
    assert s_step.shape == (N_S,) and np.allclose(s_step, s[:256].max(axis=0) * 1.2 / 255)  # 20 % headroom
    assert (p_step > 10 * s_step).all()  # predictions (~17x the signals) have grids of their own
    code = np.clip(np.floor(p[:100] * (1.0 / p_step) + 0.5), 0, 255)  # x / step, as the forward does
    diff = inputs[2][:, 32:].astype(int) - (code - 128)
    assert np.abs(diff).max() <= 1 and (diff == 0).mean() > 0.99  # round half up (ties may flip by one)


def test_per_channel_weight_scales(trained: dict) -> None:
    """Weights are quantized per output channel after the input column steps are folded in."""
    net, q, _ = trained["control"]
    st = q.state_arrays()
    w = net.linear_layers()[0].weight.detach().numpy().astype(np.float64)
    acc_scale, in_step = st["layer0/acc_scale"], st["signals/step"]  # control: layer 0 takes the signals
    deq = st["layer0/weight_q"] * acc_scale[:, None] / in_step[None, :]
    assert np.all(np.abs(deq - w) <= 0.5 * acc_scale[:, None] / in_step[None, :] + 1e-12)
    assert len(np.unique(acc_scale)) > 1


def test_signed_inputs_get_a_code_offset(trained: dict) -> None:
    """Early GVF predictions can be negative: that segment's codes are offset to cover them."""
    net, _, (s, p, _) = trained["input_gvf"]
    signed = p - 0.25 * PRED_SCALE
    q = Int8Policy.from_float(net, s[:256], signed[:256])
    st = q.state_arrays()
    k = int(st["input_offsets"][1])
    assert st["input_offsets"][0] == 0 and 40 < k < 128  # about a quarter of the codes are negative
    inputs, _ = q.int8_activations_batch(s[:200], signed[:200])
    zero_code = k - 128  # the int8 value that stands for real 0
    assert inputs[0][:, N_S:].min() < zero_code < inputs[0][:, N_S:].max()
    batch = q.logits_batch(s[:200], signed[:200])
    np.testing.assert_array_equal(np.stack([q.logits(s[i], signed[i]) for i in range(200)]), batch)
    fl = torch_logits(net, s[:200], signed[:200])
    assert (fl.argmax(1) == batch.argmax(1)).mean() >= 0.97


def test_state_round_trip_through_a_file(tmp_path: Path, trained: dict) -> None:
    _, q, (s, p, _) = trained["latent_gvf"]
    save_file(q.state_arrays(), str(tmp_path / "int8.safetensors"))
    q2 = Int8Policy(load_file(str(tmp_path / "int8.safetensors")))
    np.testing.assert_array_equal(q2.logits_batch(s[:50], p[:50]), q.logits_batch(s[:50], p[:50]))
    np.testing.assert_array_equal(q2.logits(s[0], p[0]), q.logits(s[0], p[0]))


def test_immutable_after_build(trained: dict) -> None:
    _, q, (s, p, _) = trained["input_gvf"]
    before = q.logits(s[0], p[0])
    st = q.state_arrays()
    st["layer0/weight_q"][:] = 0  # a copy: the policy does not change
    np.testing.assert_array_equal(q.logits(s[0], p[0]), before)
    with pytest.raises(AttributeError):
        q.kind = "control"
    for layer in q.layers:
        for a in (layer.weight_q, layer.bias_q, layer.w, layer.b, layer.m):
            with pytest.raises(ValueError, match="read-only"):
                a[...] = 0
    with pytest.raises(AttributeError):
        q.layers[0].shift = 3  # type: ignore[misc]
    np.testing.assert_array_equal(q.logits(s[0], p[0]), before)


def test_out_of_range_inputs_saturate(trained: dict) -> None:
    _, q, (s, p, _) = trained["latent_gvf"]
    big = q.logits(s[0] * 1e6, p[0] * 1e6)
    neg = q.logits(-s[0], -p[0])
    assert np.isfinite(big).all() and np.isfinite(neg).all()
    inputs, _ = q.int8_activations_batch(s[:1] * 1e6, p[:1] * 1e6)
    assert inputs[0].max() == 127 and inputs[0].dtype == np.int8


def test_bad_input_is_a_clear_error(trained: dict) -> None:
    _, q, (s, p, _) = trained["latent_gvf"]
    with pytest.raises(ValueError, match="shape"):
        q.logits(s[0][:-1], p[0])
    with pytest.raises(ValueError, match="shape"):
        q.logits(s[:2], p[:2])
    nan = s[0].copy()
    nan[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        q.logits(nan, p[0])
    with pytest.raises(ValueError, match="finite"):
        q.logits(s[0], np.full(N_S, np.inf, np.float32))
    with pytest.raises(ValueError, match="finite"):
        q.logits_batch(nan[None, :], p[:1])
    with pytest.raises(ValueError, match="shape"):
        q.logits_batch(s[:3], p[:3, :5])


def test_malformed_arrays_are_refused(trained: dict) -> None:
    net, q, (s, p, _) = trained["latent_gvf"]
    st = q.state_arrays()
    st["layer1/weight_q"] = st["layer1/weight_q"].astype(np.int16)
    with pytest.raises(ValueError, match="int8"):
        Int8Policy(st)
    st = q.state_arrays()
    del st["layer3/dequant"]
    with pytest.raises(ValueError, match="incomplete"):
        Int8Policy(st)
    with pytest.raises(ValueError, match="calib_signals"):
        Int8Policy.from_float(net, s[:, :5], p)
    with pytest.raises(ValueError, match="finite"):
        Int8Policy.from_float(net, np.full_like(s[:4], np.nan), p[:4])


def test_huge_bias_codes_keep_the_fast_path_exact(trained: dict) -> None:
    """A hidden layer whose bias dwarfs its weights gets bias codes at their limit 2**30 and a tiny
    requantization ratio, so the shift reaches its cap (40) and ``acc·M`` lies far beyond float32's exact
    integers: the fast path's float64 registers must still equal the literal int8/int32 scheme (for
    from_float and requantized)."""
    net, _, (s, p, _) = trained["control"]
    layer = net.linear_layers()[1]
    saved = layer.weight.detach().clone(), layer.bias.detach().clone()
    try:
        with torch.no_grad():
            layer.weight.mul_(1e-6)
            layer.bias.copy_(torch.linspace(0.5, 1.0, layer.bias.numel()))
        q = Int8Policy.from_float(net, s[:256], p[:256])
        for build in (q, q.requantized(net)):
            st = build.state_arrays()
            bq, mult = st["layer1/bias_q"].astype(np.int64), st["layer1/multiplier"]
            assert np.abs(bq).max() > 2**25  # the bias dominates the accumulator
            assert int(st["layer1/shift"][0]) == 40 and 2**40 < int((np.abs(bq) * mult).max()) < 2**53
            batch = build.logits_batch(s[:50], p[:50])
            single = np.stack([build.logits(s[i], p[i]) for i in range(50)])
            np.testing.assert_array_equal(single, batch)
    finally:
        with torch.no_grad():
            layer.weight.copy_(saved[0])
            layer.bias.copy_(saved[1])


@pytest.mark.parametrize("kind", NET_KINDS)
def test_bias_correction_centres_the_logits_on_the_calibration_rows(kind: str, trained: dict) -> None:
    """Empirical bias correction: on the rows it was calibrated on, each logit's mean error is at most
    the rounding of its bias code, half an accumulator unit (plain rounding leaves several units)."""
    net, _, (s, p, _) = trained[kind]
    q = Int8Policy.from_float(net, s[:256], p[:256])
    units = (q.logits_batch(s[:256], p[:256]) - torch_logits(net, s[:256], p[:256])) / q.state_arrays()[
        f"layer{len(net.linear_layers()) - 1}/dequant"
    ]
    print(f"{kind}: mean logit error in accumulator units {np.abs(units.mean(axis=0)).max():.3f}")
    assert np.abs(units.mean(axis=0)).max() <= 0.5 + 1e-3


def test_layers_that_could_overflow_or_lose_exactness_are_refused(trained: dict) -> None:
    """A layer's multiplier, shift and bias codes are checked against the bounds that keep the int32
    accumulator and the float64 registers exact (module docstring of quantize), naming the layer."""
    _, q, _ = trained["latent_gvf"]
    for key, bad in (
        ("layer0/multiplier", lambda a: a.astype(np.int32)),
        ("layer0/multiplier", lambda a: a + 2**22),
        ("layer1/shift", lambda a: a * 0),
        ("layer2/bias_q", lambda a: np.full_like(a, 2**31 - 1)),
    ):
        st = q.state_arrays()
        st[key] = bad(st[key])
        with pytest.raises(ValueError, match=key.split("/")[0]):
            Int8Policy(st)
