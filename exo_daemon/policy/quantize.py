"""Build an int8 net from a float policy net: calibration, scales, rounding (docs/method.md §4).

:mod:`.int8` states the arithmetic the built net runs; this module chooses its numbers on calibration
rows (the replay buffer). Input column ``j`` of a segment (signals, predictions) has the step
``s_j = 1.2·max(pos_j / (255 − k), neg_j / k)`` over its calibration range ``[−neg_j, pos_j]`` (20 %
headroom), the segment one code offset ``k``: 0 for non-negative data, else just enough codes below zero
for its most negative column. Post-ReLU channel ``i`` has ``t_i = 1.2·max(z_i) / 255`` and offset 0 (a
channel silent on every row borrows its layer's largest step). Then, per layer:

    a_i = max_j |W_ij·s_j| / 127,    Wq_ij = rint(W_ij·s_j / a_i),
    Bq_i = rint((W_i·x̄ + b_i) / a_i − Σ_j Wq_ij·c̄_j),    M_i / 2^sh ≈ a_i / t_i,

with ``x̄`` the float net's mean input to the layer and ``c̄`` the int8 chain's own mean input codes: the
bias correction of Nagel et al. 2019 ("Data-free quantization", empirical form), which takes the mean
rounding error of weights, offsets and earlier layers out of each pre-activation. ``M_i < 2^22`` and one
shift ``sh ≤ 40`` per layer; with ``|Bq| ≤ 2^30`` that keeps ``|acc·M| + 2^(sh−1) < 2^53``, so the float64
registers of :mod:`.int8` are exact by construction. What each choice buys, and GPTQ rounding (measured,
dropped): docs/method.md §4. A build keeps its :class:`Calibration`, so :func:`quantize` re-quantizes new
weights of the same net with no pass over data (the learner's frequent rebuilds).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .nets import NET_KINDS, PolicyNet, prediction_layer

ArrayDict = dict[str, NDArray[Any]]
FloatArray = NDArray[np.float64]
F = FloatArray  # short, for signatures
CODES, QMAX, M_BITS = 255, 127, 22  # codes c in 0..255 (int8 q = c − 128); weights ±127; M < 2**22
EXACT, HEADROOM, BIAS_LIMIT = 2**53, 1.2, 2**30  # float64 holds every integer below EXACT


@dataclass(frozen=True, slots=True)
class Calibration:
    """What a build measured on its calibration rows: the input segments' offsets and steps, the hidden
    layers' output steps, and per layer the mean float input and the mean int8-chain input code."""

    kind: str
    offsets: tuple[int, int]  # signals k, predictions k
    signal_step: FloatArray
    prediction_step: FloatArray
    hidden_steps: tuple[FloatArray, ...]
    mean_inputs: tuple[FloatArray, ...]
    mean_codes: tuple[FloatArray, ...]


def check_rows(name: str, a: NDArray[Any], n: int, batch: bool) -> None:
    """ValueError unless ``a`` is ``[N, n]`` (``batch``) or ``[n]``."""
    if (a.ndim != 2 or a.shape[1] != n) if batch else a.shape != (n,):
        raise ValueError(f"{name} must have shape {f'[N, {n}]' if batch else f'[{n}]'}; got {a.shape}")


def finite_rows(
    signals: NDArray[Any], predictions: NDArray[Any], n_s: int, n_p: int, what: str = "", min_n: int = 0
) -> tuple[FloatArray, FloatArray]:
    """Both as float64 ``[N, n_s]`` and ``[N, n_p]`` of one ``N >= min_n``, finite; else ValueError."""
    sig, pred = np.asarray(signals, dtype=np.float64), np.asarray(predictions, dtype=np.float64)
    check_rows(f"{what}signals", sig, n_s, batch=True)
    check_rows(f"{what}predictions", pred, n_p, batch=True)
    if not min_n <= len(sig) == len(pred) or not (np.isfinite(sig).all() and np.isfinite(pred).all()):
        raise ValueError(f"need N >= {min_n} finite {what}rows of both; got {len(sig)} and {len(pred)}")
    return sig, pred


def input_codes(x: FloatArray, inv_step: FloatArray, k: int) -> FloatArray:
    """``c = clamp(⌊x·(1/s) + (k + ½)⌋, 0, 255)``, in this order of float operations (both int8 paths)."""
    return np.clip(np.floor(x * inv_step + (k + 0.5)), 0, CODES)


def input_grid(x: FloatArray) -> tuple[int, FloatArray]:
    """``(k, s)`` of one input segment from its calibration rows (module docstring)."""
    neg, pos = np.maximum(-x.min(axis=0), 0.0), np.maximum(x.max(axis=0), 0.0)
    span = neg + pos
    frac = np.divide(neg, span, out=np.zeros_like(span), where=span > 0)
    k = min(math.ceil(float(frac.max()) * CODES) if frac.size else 0, CODES - 1)
    step = HEADROOM * np.maximum(pos / (CODES - k), neg / k if k else 0.0)
    return k, np.where(step > 0, step, 1.0 / CODES)


def _layer(
    w: F, b: F, step: F, x_mean: F, c_mean: F, out: F | None
) -> tuple[F, F, F, NDArray[np.int64], int]:
    """``(Wq, Bq, a, M, sh)`` of one layer (``Wq``, ``Bq`` as floats; ``M``, ``sh`` only for a hidden
    layer, whose output steps are ``out``)."""
    w_eff = w * step
    scale = np.abs(w_eff).max(axis=1) / QMAX
    scale[scale == 0] = 1.0 / QMAX
    wq = np.rint(w_eff / scale[:, None])
    bq = np.clip(np.rint((w @ x_mean + b) / scale - wq @ c_mean), -BIAS_LIMIT, BIAS_LIMIT)
    if out is None:
        return wq, bq, scale, np.zeros(0, dtype=np.int64), 0
    ratio = scale / out
    sh = min(40, max(1, M_BITS - 1 - math.floor(math.log2(float(ratio.max())))))  # largest M: [2^21, 2^22)
    return wq, bq, scale, np.minimum(np.rint(ratio * 2.0**sh), 2**M_BITS - 1).astype(np.int64), sh


def _weights(net: PolicyNet) -> list[tuple[FloatArray, FloatArray]]:
    return [
        (m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in net.linear_layers()
    ]


def calibrate(
    net: PolicyNet, signals: NDArray[np.floating], predictions: NDArray[np.floating]
) -> Calibration:
    """Measure ``net``'s grids and mean inputs on rows ``[N, n_signals]`` and ``[N, n_predictions]``."""
    sig, pred = finite_rows(signals, predictions, net.n_signals, net.n_predictions, "calib_", min_n=1)
    (s_k, s_step), (p_k, p_step) = input_grid(sig), input_grid(pred) if net.n_predictions else (0, np.ones(0))
    pc, xf, xc = input_codes(pred, 1.0 / p_step, p_k), sig, input_codes(sig, 1.0 / s_step, s_k)
    step, join, layers, hidden, means, codes = s_step, prediction_layer(net), _weights(net), [], [], []
    for i, (w, b) in enumerate(layers):
        if i == join:
            xf, xc, step = np.hstack((xf, pred)), np.hstack((xc, pc)), np.concatenate((step, p_step))
        means.append(xf.mean(axis=0))
        codes.append(xc.mean(axis=0))
        if i == len(layers) - 1:
            break
        xf = np.maximum(xf @ w.T + b, 0.0)
        top = xf.max(axis=0)
        hidden.append(np.where(top > 0, top, float(top.max()) or 1.0) * (HEADROOM / CODES))
        wq, bq, _, mult, sh = _layer(w, b, step, means[i], codes[i], hidden[i])
        acc = (xc @ wq.T + bq).astype(np.int64)  # integers < 2^31: exact in float64
        xc, step = np.clip((acc * mult + (1 << (sh - 1))) >> sh, 0, CODES).astype(np.float64), hidden[i]
    return Calibration(net.kind, (s_k, p_k), s_step, p_step, tuple(hidden), tuple(means), tuple(codes))


def quantize(net: PolicyNet, cal: Calibration) -> ArrayDict:
    """The int8 arrays of ``net``'s current weights on ``cal`` (the format :mod:`.int8` reads)."""
    join, layers, steps = prediction_layer(net), _weights(net), [cal.signal_step, *cal.hidden_steps]
    if join >= 0:
        steps[join] = np.concatenate((steps[join], cal.prediction_step))
    if net.kind != cal.kind or [len(s) for s in steps] != [w.shape[1] for w, _ in layers]:
        raise ValueError("requantized() needs a net of the same kind and shape as this build's")
    meta = [NET_KINDS.index(net.kind), net.n_signals, net.n_predictions, net.n_terrains, len(layers), join]
    arrays: ArrayDict = {
        "meta": np.array(meta, dtype=np.int64),
        "input_offsets": np.array(cal.offsets, dtype=np.int64),
        "signals/step": cal.signal_step,
        "predictions/step": cal.prediction_step,
    }
    for i, (w, b) in enumerate(layers):
        out = cal.hidden_steps[i] if i < len(layers) - 1 else None
        wq, bq, scale, mult, sh = _layer(w, b, steps[i], cal.mean_inputs[i], cal.mean_codes[i], out)
        arrays[f"layer{i}/weight_q"], arrays[f"layer{i}/bias_q"] = wq.astype(np.int8), bq.astype(np.int32)
        arrays[f"layer{i}/acc_scale"] = scale
        if out is None:
            arrays[f"layer{i}/dequant"] = scale.astype(np.float32)
        else:
            arrays[f"layer{i}/multiplier"], arrays[f"layer{i}/shift"] = mult, np.array([sh], dtype=np.int64)
    return arrays
