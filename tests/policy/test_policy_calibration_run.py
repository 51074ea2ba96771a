"""The calibration in steps (:class:`CalibrationRun`, docs/method.md §4) against the one-shot
:func:`calibrate` (one chunk) on the same weights and rows, for every net kind, row count and chunk size:
the same offsets and input steps (min and max are exact), hidden steps and means to float tolerance, and
the same int8 weights, biases, multipliers and shifts.

Why the integers may be asserted equal: the run's integer sums and products are exact in any order and
its float sums keep the one-shot's row order; only a BLAS product of another row count may differ in its
last bit (here for chunks of 1 or 7 rows), which could move a code only for a value within an ulp of a
rounding boundary. The seeded data below has none; if a BLAS ever produced one, the failure would show a
single element off by one, which is what the class docstring allows."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from conftest import predictions_for, timescales, toy_terrains

from exo_daemon.config.schema import LearnerConfig, PolicyConfig
from exo_daemon.policy.learner import ContinualLearner
from exo_daemon.policy.nets import NET_KINDS, PolicyNet, build_net
from exo_daemon.policy.quantize import Calibration, CalibrationRun, calibrate, quantize

N_S, N_T = 30, 7
INTEGER_KEYS = ("weight_q", "bias_q", "multiplier", "shift", "meta", "input_offsets")


def _data(kind: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Toy terrains; the windowed net gets 600 inputs (20 per signal), signed so they need an offset."""
    s, p, y = toy_terrains(n, N_S, N_T, seed=seed, noise=0.4, pred_scale=16.7)
    if kind == "windowed_latent_gvf":
        rng = np.random.default_rng(seed)
        s = (np.repeat(s, 20, axis=1) * rng.uniform(-0.5, 2.0, 20 * N_S)).astype(np.float32)
    return s, predictions_for(kind, p), y


@pytest.fixture(scope="module")
def nets() -> dict[str, tuple[PolicyNet, Any]]:
    """Each kind after 300 CLEAR updates on its toy stream; one layer-0 channel made silent on every row
    (its step is borrowed, module docstring of quantize)."""
    out = {}
    for kind in NET_KINDS:
        s, p, y = _data(kind, 1500, seed=0)
        net = build_net(kind, s.shape[1], N_S * timescales(kind), N_T, PolicyConfig())
        lrn = ContinualLearner(net, LearnerConfig(buffer_capacity=1000))
        for i in range(len(y)):
            lrn.observe(s[i], p[i], int(y[i]))
        with torch.no_grad():
            net.linear_layers()[0].bias[3] = -1e3
        out[kind] = (net, lrn.buffer)
    return out


def _assert_same(got: Calibration, want: Calibration) -> None:
    assert got.kind == want.kind and got.offsets == want.offsets
    np.testing.assert_array_equal(got.signal_step, want.signal_step)
    np.testing.assert_array_equal(got.prediction_step, want.prediction_step)
    for field in ("hidden_steps", "mean_inputs", "mean_codes"):
        a, b = getattr(got, field), getattr(want, field)
        assert len(a) == len(b), field
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=field)


def _assert_same_arrays(net: PolicyNet, got: Calibration, want: Calibration) -> bool:
    """The int8 arrays of ``net`` on both: integers equal, floats to tolerance; True if bit for bit."""
    qa, qb = quantize(net, got)[0], quantize(net, want)[0]
    assert qa.keys() == qb.keys()
    for k in qa:
        assert qa[k].dtype == qb[k].dtype, k
        if k.rsplit("/", 1)[-1] in INTEGER_KEYS:
            np.testing.assert_array_equal(qa[k], qb[k], err_msg=k)
        else:
            np.testing.assert_allclose(qa[k], qb[k], rtol=1e-12, err_msg=k)
    return all(np.array_equal(qa[k], qb[k]) for k in qa)


@pytest.mark.parametrize("kind", NET_KINDS)
@pytest.mark.parametrize("n", [1, 17, 300, 1000])
def test_the_run_gives_the_one_shot_calibration(kind: str, n: int, nets: dict) -> None:
    net, buf = nets[kind]
    sig, pred = buf.signals[:n], buf.predictions[:n]
    want = calibrate(net, sig, pred)
    bitwise = {}
    for chunk in (1, 7, 64, 128, n, 5000):
        run = CalibrationRun(net, sig, pred, chunk)
        k = -(-n // chunk)
        assert run.steps == 2 * k + len(net.linear_layers()) - 1
        results = [run.advance() for _ in range(run.steps)]
        assert all(r is None for r in results[:-1]) and run.done, "one step short or long"
        got = results[-1]
        assert got is not None and run.advance() is got  # later calls return the result again
        _assert_same(got, want)
        bitwise[chunk] = _assert_same_arrays(net, got, want)
    print(f"{kind}, {n} rows: int8 arrays bit for bit with the one-shot's, by chunk: {bitwise}")
    assert bitwise[n] and bitwise[5000]  # one chunk: the one-shot's own arithmetic


def test_the_run_quantizes_the_weights_of_its_start(nets: dict) -> None:
    """Weights snapshot at the start: learning on meanwhile changes nothing."""
    net, buf = nets["windowed_latent_gvf"]
    rows = (buf.signals.copy(), buf.predictions.copy())
    want = calibrate(net, *rows)
    run = CalibrationRun(net, *rows, chunk=100)
    saved = [m.weight.detach().clone() for m in net.linear_layers()]
    try:
        with torch.no_grad():
            for m in net.linear_layers():
                m.weight.mul_(1.5)
        _assert_same(run.run(), want)
    finally:
        with torch.no_grad():
            for m, w in zip(net.linear_layers(), saved, strict=True):
                m.weight.copy_(w)


def test_rows_are_read_chunk_by_chunk_in_the_float_pass(nets: dict) -> None:
    """A row counts as it is when its chunk's float step copies it; changes after that do not count."""
    net, buf = nets["latent_gvf"]
    sig, pred = buf.signals[:400].copy(), buf.predictions[:400].copy()
    run = CalibrationRun(net, sig, pred, chunk=100)  # chunks 0:100, 100:200, 200:300, 300:400
    run.advance()  # copies rows 0..99
    seen = sig.copy()
    seen[250] *= 3.0  # not read yet: counts
    sig[250] *= 3.0
    sig[10] = np.nan  # read already: ignored
    for _ in range(3):
        run.advance()  # the rest of the float pass
    sig[300:] = np.nan  # after the float pass the caller's rows are not read any more
    _assert_same(run.run(), calibrate(net, seen, pred))


def test_bad_rows_are_refused(nets: dict) -> None:
    net, buf = nets["latent_gvf"]
    with pytest.raises(ValueError, match="shape"):
        CalibrationRun(net, buf.signals[:, :-1], buf.predictions, chunk=64)
    with pytest.raises(ValueError, match="N >= 1"):
        CalibrationRun(net, buf.signals[:0], buf.predictions[:0], chunk=64)
    with pytest.raises(ValueError, match="as many signal as prediction rows"):
        CalibrationRun(net, buf.signals[:10], buf.predictions[:9], chunk=64)
    with pytest.raises(ValueError, match="chunk"):
        CalibrationRun(net, buf.signals, buf.predictions, chunk=0)
    sig = buf.signals.copy()
    sig[700, 2] = np.inf
    run = CalibrationRun(net, sig, buf.predictions, chunk=250)  # chunks 0:250, 250:500, 500:750, 750:1000
    run.advance()
    run.advance()
    with pytest.raises(ValueError, match="non-finite"):
        run.advance()
