"""FlatAdam's float64 detours give the all-float32 Adam step bit for bit (docs/method.md §5).

The reference below is the earlier all-float32 step, verbatim; every comparison is on the bits
(``array_equal`` on integer views)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from exo_daemon.policy.learner import FlatAdam


def _bits(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    return a.view(np.uint8).reshape(-1) if a.dtype.itemsize == 1 else a.view(f"u{a.dtype.itemsize}")


def _same(a: Any, b: Any, what: str = "") -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    assert np.array_equal(_bits(a), _bits(b)), what


# --- the earlier step, verbatim ---------------------------------------------------------------------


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


# --- tests -------------------------------------------------------------------------------------------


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
