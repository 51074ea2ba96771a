"""The int8 scheme of the policy nets, and its build from a float net (docs/method.md §4).

Run (:mod:`.int8`). An input segment (signals, predictions) with column steps ``s_j`` and code offset
``k`` is coded

    (1)  c_j = clamp(⌊x_j·(1/s_j) + k + ½⌋, 0, 255),    q_j = c_j − 128 (int8),    x_j ≈ s_j·(c_j − k).

A layer holds int8 weights ``Wq``, int32 biases ``Bq`` and accumulator scales ``a`` on the codes ``c`` of
its input (the signals', or the previous layer's; the predictions' codes are appended where the net joins
them). A hidden layer requantizes with a fixed-point multiplier ``M_i`` and one shift ``sh``, its clamp
at code 0 (real 0) being the ReLU; the last layer gives float32 logits:

    (2)  acc_i = Σ_j Wq_ij·c_j + Bq_i = Σ_j Wq_ij·q_j + (Bq_i + 128·Σ_j Wq_ij)    (int32),    z_i ≈ a_i·acc_i,
    (3)  c'_i = clamp(⌊(acc_i·M_i + 2^(sh−1)) / 2^sh⌋, 0, 255),    (4)  logit_i = float32(acc_i)·float32(a_i).

Build, on calibration rows (the replay buffer). Over a column's range ``[−neg_j, pos_j]`` and a hidden
channel's largest output ``max z_i`` (20 % headroom; a step of 0 becomes 1/255, a channel silent on
every row borrows its layer's largest), a segment's offset is just enough codes below zero for its most
negative column:

    (5)  k = min(⌈255·max_j neg_j / (neg_j + pos_j)⌉, 254),    s_j = 1.2·max(pos_j / (255 − k), neg_j / k),
         t_i = 1.2·max z_i / 255    (a hidden layer's output steps: the next layer's input steps).

Per layer, on its input steps ``s``, with ``x̄`` the float net's mean input and ``c̄`` the int8 chain's
own mean input codes on the rows (the empirical bias correction of Nagel et al. 2019: it takes the mean
rounding error of weights, offsets and earlier layers out of each pre-activation):

    (6)  a_i = max_j |W_ij·s_j| / 127,    Wq_ij = rint(W_ij·s_j / a_i)    (a zero row: a_i = 1/127),
    (7)  Bq_i = clamp(rint((W_i·x̄ + b_i) / a_i − Σ_j Wq_ij·c̄_j), −2^30, 2^30),
    (8)  sh = min(40, max(1, 21 − ⌊log2 max_i(a_i / t_i)⌋)),    M_i = min(rint(2^sh·a_i / t_i), 2^22 − 1).

``rint`` rounds half to even. Exactness: a :class:`Layer` is refused unless ``Σ_j |Wq_ij|·255 + |Bq_i|
< 2^31`` (no int32 overflow in (2)) and, hidden, that bound times ``M_i`` plus ``2^(sh−1)`` is below
``2^53``; (7) and (8) keep both for any layer of fewer than 33 000 inputs. So float64 carries (2)
exactly (NumPy has no int8 × int8 → int32 kernel; BLAS sums integers below 2^53 exactly in any order),
and (3) equals ``⌊acc·(M·2^−sh) + ½⌋`` in float64, exact too (an integer below 2^53 times a power of two).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Generator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .nets import NET_KINDS, PolicyNet, prediction_layer

ArrayDict = dict[str, NDArray[Any]]
FloatArray = NDArray[np.float64]
CODES, QMAX, M_BITS = 255, 127, 22  # codes c in 0..255 (int8 q = c − 128); weights ±127; M < 2**22
EXACT, HEADROOM, BIAS_LIMIT = 2**53, 1.2, 2**30  # float64 holds every integer below EXACT


def read_only(a: NDArray[Any]) -> NDArray[Any]:
    """``a`` as an array that cannot be written (a view where ``a`` is one already, else a copy)."""
    out = np.asarray(a).view()
    out.setflags(write=False)
    return out


@dataclass(frozen=True, slots=True)
class Layer:
    """One int8 layer, eqs. (2)-(4): ``weight_q`` int8 ``[out, in]``, ``bias_q`` int32 ``[out]``,
    ``acc_scale`` ``a``; a hidden layer's ``multiplier`` ``M`` (int64) and ``shift`` (the last layer: None
    and 0). Checked on construction (ValueError; module docstring, exactness), read-only."""

    weight_q: NDArray[np.int8]
    bias_q: NDArray[np.int32]
    acc_scale: FloatArray
    multiplier: NDArray[np.int64] | None = None
    shift: int = 0
    w: FloatArray = field(init=False, repr=False)  # Wq, Bq and M·2^−sh in float64
    b: FloatArray = field(init=False, repr=False)
    m: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        wq, bq, mult, sh = self.weight_q, self.bias_q, self.multiplier, self.shift
        if wq.dtype != np.int8 or bq.dtype != np.int32 or wq.ndim != 2 or bq.shape != (len(wq),):
            raise ValueError("weight_q must be int8 [out, in] and bias_q int32 [out]")
        if self.acc_scale.shape != bq.shape:
            raise ValueError("acc_scale must be one scale per output")
        w, b = read_only(wq.astype(np.float64)), read_only(bq.astype(np.float64))
        bound = 128 * CODES * wq.shape[1] + float(np.abs(b).max(initial=0.0))  # >= every |acc_i|
        if bound >= 2**31:
            raise ValueError("the int32 accumulator could overflow")
        malformed = mult is not None and (mult.shape != bq.shape or mult.dtype != np.int64)
        if malformed or (mult is not None and not 0 <= mult.min() <= mult.max() < 2**M_BITS):
            raise ValueError("malformed fixed-point multiplier")
        if mult is not None and (not 1 <= sh < 62 or bound * float(mult.max()) + 2.0 ** (sh - 1) >= EXACT):
            raise ValueError("malformed shift, or float64 registers would not be exact")  # ^ rounds up only
        m = read_only(mult * 2.0**-sh if mult is not None else np.zeros(0))
        for name, v in (("w", w), ("b", b), ("m", m), ("weight_q", wq), ("bias_q", bq), ("multiplier", mult)):
            object.__setattr__(self, name, read_only(v) if v is not None else None)
        object.__setattr__(self, "acc_scale", read_only(self.acc_scale))

    @classmethod
    def from_arrays(cls, arrays: ArrayDict, i: int, hidden: bool) -> Layer:
        """Layer ``i`` of a net's arrays (:func:`quantize`); KeyError if one is missing, ValueError (naming
        the layer) if malformed."""
        at = f"layer{i}/"
        mult, shift = (arrays[f"{at}multiplier"], int(arrays[f"{at}shift"][0])) if hidden else (None, 0)
        try:
            return cls(arrays[f"{at}weight_q"], arrays[f"{at}bias_q"], arrays[f"{at}acc_scale"], mult, shift)
        except ValueError as err:
            raise ValueError(f"layer{i}: {err}") from None

    def arrays(self, i: int) -> ArrayDict:
        """This layer's arrays as layer ``i`` of a net's (the format :meth:`from_arrays` reads)."""
        a: ArrayDict = {"weight_q": self.weight_q, "bias_q": self.bias_q, "acc_scale": self.acc_scale}
        if self.multiplier is None:
            a["dequant"] = self.acc_scale.astype(np.float32)
        else:
            a["multiplier"], a["shift"] = self.multiplier, np.array([self.shift], dtype=np.int64)
        return {f"layer{i}/{k}": v for k, v in a.items()}

    def acc(self, codes: FloatArray) -> FloatArray:
        """Eq. (2) on codes ``[in]`` or ``[N, in]``, in float64 (exact)."""
        return codes @ self.w.T + self.b

    def requantize(self, acc: FloatArray) -> FloatArray:
        """Eq. (3) as ``clamp(⌊acc·(M·2^−sh) + ½⌋, 0, 255)`` in float64 (exact; a hidden layer)."""
        return clamp_codes(np.floor(acc * self.m + 0.5))


@dataclass(frozen=True, slots=True)
class Calibration:
    """What a build measured on its calibration rows: the input segments' offsets and steps, the hidden
    layers' output steps ``t``, and per layer the mean float input ``x̄`` and mean int8 input code ``c̄``."""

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
    signals: NDArray[Any], predictions: NDArray[Any], n_s: int, n_p: int
) -> tuple[FloatArray, FloatArray]:
    """Both as float64 ``[N, n_s]`` and ``[N, n_p]`` of one ``N``, finite; else ValueError."""
    sig, pred = np.asarray(signals, dtype=np.float64), np.asarray(predictions, dtype=np.float64)
    check_rows("signals", sig, n_s, batch=True)
    check_rows("predictions", pred, n_p, batch=True)
    if len(sig) != len(pred) or not (np.isfinite(sig).all() and np.isfinite(pred).all()):
        raise ValueError(f"need finite rows of both, as many; got {len(sig)} and {len(pred)}")
    return sig, pred


def input_codes(x: FloatArray, inv_step: FloatArray, k: int) -> FloatArray:
    """Eq. (1): ``clamp(⌊x·(1/s) + (k + ½)⌋, 0, 255)`` as floats, in this order of float operations."""
    return clamp_codes(np.floor(x * inv_step + (k + 0.5)))


def clamp_codes(x: FloatArray) -> FloatArray:
    """``clamp(x, 0, 255)`` of finite ``x``, in place (``np.clip`` costs twice as much on small rows)."""
    return np.minimum(np.maximum(x, 0.0, out=x), float(CODES), out=x)


def grid_of_range(lo: FloatArray, hi: FloatArray) -> tuple[int, FloatArray]:
    """Eq. (5): ``(k, s)`` of one input segment whose columns range over ``[lo_j, hi_j]``."""
    neg, pos = np.maximum(-lo, 0.0), np.maximum(hi, 0.0)
    span = neg + pos
    frac = np.divide(neg, span, out=np.zeros_like(span), where=span > 0)
    k = min(math.ceil(float(frac.max()) * CODES) if frac.size else 0, CODES - 1)
    step = HEADROOM * np.maximum(pos / (CODES - k), neg / k if k else 0.0)
    return k, np.where(step > 0, step, 1.0 / CODES)


def _weight_codes(w: FloatArray, step: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Eq. (6): ``(Wq, a)`` of one layer on input steps ``step`` (``Wq`` as floats)."""
    w_eff = w * step
    scale = np.abs(w_eff).max(axis=1) / QMAX
    scale[scale == 0] = 1.0 / QMAX
    return np.rint(w_eff / scale[:, None]), scale


def _layer(w: FloatArray, b: FloatArray, step: FloatArray, x_mean: FloatArray, c_mean: FloatArray,
           out: FloatArray | None) -> Layer:  # fmt: skip
    """Eqs. (6)-(8): one layer on input steps ``step``; ``out``: a hidden layer's output steps ``t``."""
    wq, scale = _weight_codes(w, step)
    bq = np.clip(np.rint((w @ x_mean + b) / scale - wq @ c_mean), -BIAS_LIMIT, BIAS_LIMIT)
    if out is None:
        return Layer(wq.astype(np.int8), bq.astype(np.int32), scale)
    ratio = scale / out
    sh = min(40, max(1, M_BITS - 1 - math.floor(math.log2(float(ratio.max())))))  # largest M: [2^21, 2^22)
    mult = np.minimum(np.rint(ratio * 2.0**sh), 2**M_BITS - 1).astype(np.int64)
    return Layer(wq.astype(np.int8), bq.astype(np.int32), scale, mult, sh)


def _hidden_step(top: FloatArray) -> FloatArray:
    """Eq. (5): ``t`` from a hidden layer's per-channel maxima (a silent channel borrows the largest)."""
    return np.where(top > 0, top, float(top.max()) or 1.0) * (HEADROOM / CODES)


def _weights(net: PolicyNet) -> list[tuple[FloatArray, FloatArray]]:
    """Every layer's ``(W, b)`` as float64 copies."""
    return [(m.weight.detach().numpy().astype(np.float64), m.bias.detach().numpy().astype(np.float64))
            for m in net.linear_layers()]  # fmt: skip


def calibrate(
    net: PolicyNet, signals: NDArray[np.floating], predictions: NDArray[np.floating]
) -> Calibration:
    """Measure ``net``'s grids and mean inputs on rows ``[N, n_signals]`` and ``[N, n_predictions]``."""
    return CalibrationRun(net, signals, predictions, chunk=max(1, np.size(signals))).run()  # one chunk


class CalibrationRun:
    """:func:`calibrate` in bounded steps, for the rebuilds inside the real-time loop (docs/method.md §4).

    A one-shot calibration of the deployed net on 1000 rows costs about 10 ms of CPU, twice the tick
    budget with learning (p99 ≤ 5 ms); cut into steps, none exceeds about 1.5 ms. The ``N`` rows are cut
    into ``K = ⌈N / chunk⌉`` chunks of nearly equal size, and :meth:`advance` does one of ``2K + L − 1``
    steps (``L`` layers): K of the float pass (a chunk's rows are copied, then run through every float
    layer), K of the int8 pass through the wide first layer (a chunk's input codes and ``Wq_0·c``), then
    one per hidden layer (its :class:`Layer` and the next codes of all rows). The result is
    :func:`calibrate`'s on the weights at the start and the rows as copied: a row of the caller's arrays
    may change until its chunk is copied, as the live replay buffer's do. Min, max and integer sums are
    exact in any order, and each mean sums the rows in order, as one pass does; only a BLAS product over
    another row count could differ in its last bit. Pure: no clock, no thread.
    """

    def __init__(self, net: PolicyNet, signals: NDArray[np.floating], predictions: NDArray[np.floating],
                 chunk: int, recycle: CalibrationRun | None = None) -> None:  # fmt: skip
        """Snapshot ``net``'s weights; the rows ``[N, n_signals]``, ``[N, n_predictions]`` (N >= 1) are
        copied chunk by chunk in the float pass, so the caller keeps them until then. ``recycle`` is
        accepted and unused (each run allocates its own arrays)."""
        sig, pred = np.asarray(signals), np.asarray(predictions)
        check_rows("calib_signals", sig, net.n_signals, batch=True)
        check_rows("calib_predictions", pred, net.n_predictions, batch=True)
        n = len(sig)
        if not 1 <= n == len(pred) or chunk < 1:
            raise ValueError(f"need N >= 1 rows of both and chunk >= 1; got {n}, {len(pred)} and {chunk}")
        k = -(-n // chunk)
        self.kind, self._layers = net.kind, _weights(net)
        self._bounds = [n * j // k for j in range(k + 1)]
        self._sig: FloatArray = np.empty(sig.shape)  # the rows as copied, in float64
        self._pred: FloatArray = np.empty(pred.shape)
        self._run = self._steps(sig, pred, prediction_layer(net))
        self._done: Calibration | None = None

    @property
    def steps(self) -> int:
        """How many :meth:`advance` calls the whole run takes (``2K + L − 1``, at least ``2K + 1``)."""
        return 2 * (len(self._bounds) - 1) + max(1, len(self._layers) - 1)

    @property
    def done(self) -> bool:
        """Whether the last step has run (:meth:`advance` returned the :class:`Calibration`)."""
        return self._done is not None

    def run(self) -> Calibration:
        """Every remaining step at once."""
        while self._done is None:
            self._next()
        return self._done

    def advance(self) -> Calibration | None:
        """One step: the :class:`Calibration` after the last (and on any later call), else None.
        ValueError on a non-finite row (met in the float pass)."""
        if self._done is None:
            self._next()
        return self._done

    def _next(self) -> None:
        try:
            next(self._run)
        except StopIteration as stop:
            if stop.value is None:
                raise ValueError("this calibration run failed in an earlier step") from None
            self._done = stop.value

    def _steps(self, signals: NDArray[Any], predictions: NDArray[Any], join: int
               ) -> Generator[None, None, Calibration]:  # fmt: skip
        layers, sig, pred, n = self._layers, self._sig, self._pred, len(self._sig)
        chunks, last = list(itertools.pairwise(self._bounds)), len(layers) - 1
        ranges = [(np.full(a.shape[1], np.inf), np.full(a.shape[1], -np.inf)) for a in (sig, pred)]
        xs = [np.empty((n, w.shape[1])) for w, _ in layers[1:]]  # each later layer's float input
        for lo, hi in chunks:  # the float pass
            sig[lo:hi], pred[lo:hi] = signals[lo:hi], predictions[lo:hi]
            if not (np.isfinite(sig[lo:hi]).all() and np.isfinite(pred[lo:hi]).all()):
                raise ValueError(f"calibration rows {lo}..{hi - 1} hold non-finite values")
            for (low, high), rows in zip(ranges, (sig[lo:hi], pred[lo:hi]), strict=True):
                np.minimum(low, rows.min(axis=0), out=low)
                np.maximum(high, rows.max(axis=0), out=high)
            x = np.hstack((sig[lo:hi], pred[lo:hi])) if join == 0 else sig[lo:hi]
            for i, (w, b) in enumerate(layers[:-1]):
                x = np.maximum(x @ w.T + b, 0.0)
                xs[i][lo:hi] = x = np.hstack((x, pred[lo:hi])) if i + 1 == join else x
            yield
        (s_k, s_step), (p_k, p_step) = (grid_of_range(low, high) for low, high in ranges)
        means = [np.concatenate((sig.mean(axis=0), pred.mean(axis=0))) if join == 0 else sig.mean(axis=0)]
        means += [x.mean(axis=0) for x in xs]
        hidden = [_hidden_step(x[:, : len(w)].max(axis=0)) for x, (w, _) in zip(xs, layers, strict=False)]
        steps = [s_step, *hidden]
        if join >= 0:
            steps[join] = np.concatenate((steps[join], p_step))
        p_codes, c_sum = input_codes(pred, 1.0 / p_step, p_k), np.zeros(len(means[0]))
        wq0, acc = _weight_codes(layers[0][0], steps[0])[0], np.empty((n, len(layers[0][0])))
        for lo, hi in chunks:  # the int8 pass through layer 0
            c = input_codes(sig[lo:hi], 1.0 / s_step, s_k)
            c = np.hstack((c, p_codes[lo:hi])) if join == 0 else c
            c_sum += c.sum(axis=0)  # integers: exact in any order
            if last:
                acc[lo:hi] = c @ wq0.T  # Wq_0·c: integers below 2^31, exact
            yield
        codes, xc = [c_sum / n], acc
        for i in range(last):  # the chain through the hidden layers
            layer = _layer(*layers[i], steps[i], means[i], codes[i], hidden[i])
            xc = layer.requantize(acc + layer.b if i == 0 else layer.acc(xc))
            xc = np.hstack((xc, p_codes)) if i + 1 == join else xc
            codes.append(xc.mean(axis=0))
            if i + 1 < last:
                yield
        return Calibration(self.kind, (s_k, p_k), s_step, p_step, tuple(hidden), tuple(means), tuple(codes))


def quantize(net: PolicyNet, cal: Calibration) -> ArrayDict:
    """The int8 arrays of ``net``'s current weights on ``cal``, eqs. (6)-(8) (the format of
    :class:`.int8.Int8Policy`); ValueError unless ``net`` is of ``cal``'s kind and shapes."""
    join, mods, steps = prediction_layer(net), net.linear_layers(), [cal.signal_step, *cal.hidden_steps]
    if join >= 0:
        steps[join] = np.concatenate((steps[join], cal.prediction_step))
    if net.kind != cal.kind or [len(s) for s in steps] != [m.weight.shape[1] for m in mods]:
        raise ValueError("requantized() needs a net of the same kind and shape as this build's")
    meta = [NET_KINDS.index(net.kind), net.n_signals, net.n_predictions, net.n_terrains, len(mods), join]
    arrays: ArrayDict = {
        "meta": np.array(meta, dtype=np.int64),
        "input_offsets": np.array(cal.offsets, dtype=np.int64),
        "signals/step": cal.signal_step.copy(),
        "predictions/step": cal.prediction_step.copy(),
    }
    for i, (w, b) in enumerate(_weights(net)):
        out = cal.hidden_steps[i] if i < len(mods) - 1 else None
        arrays.update(_layer(w, b, steps[i], cal.mean_inputs[i], cal.mean_codes[i], out).arrays(i))
    return arrays
