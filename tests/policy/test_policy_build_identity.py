"""The cheaper int8 build and Adam step give today's numbers bit for bit (docs/method.md §4).

The references below are the earlier implementations, verbatim: the validating constructor on
:func:`quantize`'s arrays (kept for checkpoints and model files), the quantizer's helpers as they were
(allocating NumPy expressions, torch's float64 conversion, the int64 fusing of :func:`.int8._fused`), and
the all-float32 Adam step. Every comparison is on the bits (``array_equal`` on integer views)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch
from conftest import predictions_for, timescales, toy_terrains

from exo_daemon.config.schema import LearnerConfig, PolicyConfig
from exo_daemon.policy import quantize as build
from exo_daemon.policy.int8 import Int8Policy, _fused, _fused_built, _own
from exo_daemon.policy.learner import ContinualLearner, FlatAdam
from exo_daemon.policy.nets import NET_KINDS, PolicyNet, build_net

N_S, N_T = 30, 7


def _bits(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a.view(np.uint8).reshape(-1) if a.dtype.itemsize == 1 else a.view(f"u{a.dtype.itemsize}")


def _same(a: Any, b: Any, what: str = "") -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    assert np.array_equal(_bits(a), _bits(b)), what


# --- the earlier helpers, verbatim -------------------------------------------------------------------


def _ref_input_codes(x: np.ndarray, inv_step: np.ndarray, k: int) -> np.ndarray:
    return np.clip(np.floor(x * inv_step + (k + 0.5)), 0, build.CODES)


def _ref_weight_codes(w: np.ndarray, step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w_eff = w * step
    scale = np.abs(w_eff).max(axis=1) / build.QMAX
    scale[scale == 0] = 1.0 / build.QMAX
    return np.rint(w_eff / scale[:, None]), scale


def _ref_weights(net: PolicyNet) -> list[tuple[np.ndarray, np.ndarray]]:
    return [
        (m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in net.linear_layers()
    ]


def _ref_adam_step(opt: FlatAdam) -> None:
    """FlatAdam.step as it was: every operation in float32."""
    b1, b2 = opt.betas
    m, v, g, tmp = opt.exp_avg, opt.exp_avg_sq, opt.grad, opt._tmp
    opt.step_count += 1
    bc1 = 1.0 - b1**opt.step_count
    bc2_sqrt = math.sqrt(1.0 - b2**opt.step_count)
    m *= b1
    np.multiply(g, 1.0 - b1, out=tmp)
    m += tmp
    v *= b2
    np.multiply(g, g, out=tmp)
    tmp *= 1.0 - b2
    v += tmp
    np.sqrt(v, out=tmp)
    tmp /= bc2_sqrt
    tmp += opt.eps
    np.divide(m, tmp, out=tmp)
    tmp *= -opt.lr / bc1
    opt.param += tmp


# --- fixtures ----------------------------------------------------------------------------------------


def _data(kind: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s, p, y = toy_terrains(n, N_S, N_T, seed=seed, noise=0.4, pred_scale=16.7)
    if kind == "windowed_latent_gvf":  # 600 signed inputs, as the deployed net's windowed features
        rng = np.random.default_rng(seed)
        s = (np.repeat(s, 20, axis=1) * rng.uniform(-0.5, 2.0, 20 * N_S)).astype(np.float32)
    return s, predictions_for(kind, p), y


@pytest.fixture(scope="module")
def nets() -> dict[str, tuple[PolicyNet, Any]]:
    """Each kind after 400 CLEAR updates on its toy stream (random init for a fresh seed per kind)."""
    out = {}
    for j, kind in enumerate(NET_KINDS):
        s, p, y = _data(kind, 420, seed=j)
        net = build_net(kind, s.shape[1], N_S * timescales(kind), N_T, PolicyConfig(seed=j))
        lrn = ContinualLearner(net, LearnerConfig(buffer_capacity=300, seed=j))
        for i in range(len(y)):
            lrn.observe(s[i], p[i], int(y[i]))
        out[kind] = (net, lrn.buffer)
    return out


# --- tests -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", NET_KINDS)
def test_helpers_match_the_earlier_ones(kind: str, nets: dict) -> None:
    net, buf = nets[kind]
    for (w, b), (rw, rb) in zip(build._weights(net), _ref_weights(net), strict=True):
        _same(w, rw, "W")
        _same(b, rb, "b")
    rng = np.random.default_rng(0)
    for w, _ in build._weights(net):
        step = rng.uniform(1e-4, 2.0, w.shape[1])
        step[::7] = 1.0 / build.CODES
        w = w.copy()
        w[1] = 0.0  # a dead row borrows 1/127
        w[2, ::3] = -w[2, ::3]
        for got, want in zip(build._weight_codes(w, step), _ref_weight_codes(w, step), strict=True):
            _same(got, want, "weight codes")
    x = np.concatenate((buf.signals, buf.predictions), axis=1).astype(np.float64)
    x[:5] *= -3.0  # below the grid: clamped at 0; above: at 255
    x[5:9] *= 1e3
    inv = 1.0 / rng.uniform(1e-3, 0.1, x.shape[1])
    for k in (0, 3, 254):
        _same(build.input_codes(x, inv, k), _ref_input_codes(x, inv, k), "codes")
        out = np.empty_like(x)
        assert build.input_codes(x, inv, k, out=out) is out
        _same(out, _ref_input_codes(x, inv, k), "codes into out")


@pytest.mark.parametrize("kind", NET_KINDS)
def test_the_trusted_build_is_the_validating_constructors(kind: str, nets: dict) -> None:
    """``from_float`` / ``requantized`` (no re-validation, no copies) against ``Int8Policy(arrays)`` on
    :func:`quantize`'s arrays: the same arrays, fused layers, grids and logits, bit for bit."""
    net, buf = nets[kind]
    n = len(buf)
    cal = build.calibrate(net, buf.signals[:n], buf.predictions[:n])
    ref = Int8Policy(build.quantize(net, cal), cal)
    fast = Int8Policy.from_float(net, buf.signals[:n], buf.predictions[:n])
    with torch.no_grad():  # a moved net, as after learning: requantized on the same grids
        for m in net.linear_layers():
            m.weight.mul_(1.01)
    try:
        moved_ref, moved = Int8Policy(build.quantize(net, cal), cal), fast.requantized(net)
        for got, want in ((fast, ref), (moved, moved_ref)):
            a, b = got.state_arrays(), want.state_arrays()
            assert a.keys() == b.keys()
            for key in a:
                _same(a[key], b[key], key)
            for (f, scale), (g, want_scale) in zip(_own(got), _own(want), strict=True):
                _same(f, g, "F")
                assert not f.flags.writeable
                assert (scale is None) == (want_scale is None)
                if scale is not None:
                    _same(scale, want_scale, "M·2^−sh")
                    assert not scale.flags.writeable
            for x, y in zip(got._s[:2] + got._p[:2], want._s[:2] + want._p[:2], strict=True):
                _same(x, y, "grid")
            assert all(not v.flags.writeable for v in got._arrays.values())
            s, p = buf.signals[: min(n, 64)], buf.predictions[: min(n, 64)]
            _same(got.logits_batch(s, p), want.logits_batch(s, p), "logits_batch")
            for i in range(len(s)):
                _same(got.logits(s[i], p[i]), want.logits(s[i], p[i]), "logits")
            assert got.can_requantize
        assert cal.signal_step.flags.writeable  # the calibration's own arrays are left as they were
    finally:
        with torch.no_grad():
            for m in net.linear_layers():
                m.weight.div_(1.01)


def test_a_layer_beyond_the_cheap_bound_is_checked_as_before() -> None:
    """Where 127·255·n_in + |Bq| cannot show exactness, the validating fuse decides (and refuses)."""
    rng = np.random.default_rng(1)
    wq = rng.integers(-127, 128, (5, 40)).astype(np.float64)
    mult, sh = rng.integers(2**20, 2**22, 5).astype(np.int64), 30
    for bq in (rng.integers(-1000, 1000, 5).astype(np.float64), np.full(5, 2.0**30)):
        layer = (wq, bq, np.ones(5), mult, sh)
        wq8, bq32 = wq.astype(np.int8), bq.astype(np.int32)
        for hidden, integer in ((True, False), (True, True), (False, False)):
            m = mult if hidden else None
            try:
                want = _fused(wq8, bq32, m, sh if hidden else 0, 0, integer)
            except ValueError as err:
                with pytest.raises(ValueError, match=str(err)[:20]):
                    _fused_built(layer, wq8, hidden, 0, integer)
                continue
            got = _fused_built(layer, wq8, hidden, 0, integer)
            _same(got[0], want[0], "F")
            assert (got[1] is None) == (want[1] is None) == (not integer)
            if integer:
                _same(got[1], want[1], "M·2^−sh")


@pytest.mark.parametrize("kind", NET_KINDS)
def test_the_run_at_deployed_chunks_is_the_one_shot_bit_for_bit(kind: str, nets: dict) -> None:
    """With the preallocated chunk buffers, a run in chunks of 64 or more rows (the pipeline's 256)
    quantizes to :func:`calibrate`'s arrays bit for bit (tests/policy/test_policy_calibration_run.py
    allows an ulp for chunks of 1 or 7 rows)."""
    net, buf = nets[kind]
    n = len(buf)
    want = build.quantize(net, build.calibrate(net, buf.signals[:n], buf.predictions[:n]))
    old = None
    for chunk in (64, 256, 100):  # the second and third recycle the previous run's arrays
        run = build.CalibrationRun(net, buf.signals[:n], buf.predictions[:n], chunk, recycle=old)
        got = build.quantize(net, run.run())
        for key in want:
            _same(got[key], want[key], f"{key}, chunk {chunk}")
        old = run


def test_adam_is_the_float32_step_bit_for_bit() -> None:
    """Sparse gradients drive ``m`` (and, with tiny gradients, ``v`` and the step) subnormal: the
    float64 detours give the all-float32 step's parameters and moments exactly."""
    rng = np.random.default_rng(2)
    n = 20000
    states = []
    for _ in range(2):
        param = rng.standard_normal(n).astype(np.float32)
        states.append(FlatAdam(param, np.zeros(n, np.float32), lr=1e-3))
    fast, ref = states
    ref.param[:] = fast.param
    tiny = np.finfo(np.float32).tiny
    dead = rng.random(n) < 0.6  # weights whose gradient stops (dead units): their m decays
    for step in range(900):
        g = rng.standard_normal(n).astype(np.float32) * np.float32(10.0 ** rng.uniform(-25, 0))
        g[rng.random(n) < 0.2] = 0.0
        if step >= 50:
            g[dead] = 0.0
        fast.grad[:], ref.grad[:] = g, g
        fast.step()
        _ref_adam_step(ref)
    for name in ("param", "exp_avg", "exp_avg_sq"):
        _same(getattr(fast, name), getattr(ref, name), name)
    m = fast.exp_avg
    assert ((m != 0) & (np.abs(m) < tiny)).mean() > 0.05  # the case this is about did occur


def test_float64_detours_are_the_float32_operations() -> None:
    """x·y and x / y for float32 x (normal, subnormal, zero, huge) and y, through float64 and one
    rounding back: the float32 result bit for bit (the identities FlatAdam relies on)."""
    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**32, 400000, dtype=np.uint64).astype(np.uint32)
    x = bits.view(np.float32)
    x = x[np.isfinite(x)]
    sub = (rng.integers(0, 2**23, 100000).astype(np.uint32)).view(np.float32) * np.float32(
        rng.choice([-1.0, 1.0], 100000)
    )
    x = np.concatenate((x, sub))
    for y in (np.float32(0.9), np.float32(-1e-3 / 0.7), rng.permutation(x)):
        with np.errstate(all="ignore"):
            _same(
                np.multiply(x, y, dtype=np.float64, casting="same_kind", out=np.empty_like(x)),
                np.multiply(x, y),
                "product",
            )
            _same(
                np.divide(x, y, dtype=np.float64, casting="same_kind", out=np.empty_like(x)),
                np.divide(x, y),
                "quotient",
            )
