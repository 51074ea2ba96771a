"""The int8 scheme of the policy nets, and its build from a float net (docs/method.md §4).

Run (:mod:`.int8`): an input segment (signals, predictions) of column steps ``s_j`` and offset ``k`` is coded
(1); a layer (int8 ``Wq``, int32 ``Bq``, scales ``a``) sums its input codes, the predictions' appended where
the net joins them (2); a hidden layer requantizes with multipliers ``M_i`` and one shift ``sh``, the clamp
at code 0 (real 0) being its ReLU (3); the last gives float32 logits (4):

    (1)  c_j = clamp(⌊x_j·(1/s_j) + k + ½⌋, 0, 255),    q_j = c_j − 128 (int8),    x_j ≈ s_j·(c_j − k),
    (2)  acc_i = Σ_j Wq_ij·c_j + Bq_i = Σ_j Wq_ij·q_j + (Bq_i + 128·Σ_j Wq_ij)    (int32),    z_i ≈ a_i·acc_i,
    (3)  c'_i = clamp(⌊(acc_i·M_i + 2^(sh−1)) / 2^sh⌋, 0, 255),    (4)  logit_i = float32(acc_i)·float32(a_i).

Build, on calibration rows (the replay buffer): from each input column's range ``[−neg_j, pos_j]`` and
hidden channel's largest output ``max z_i``, 20 % headroom (a step 0 becomes 1/255; a silent channel
borrows its layer's largest); per layer on its input steps ``s``, with ``x̄`` the float net's and ``c̄``
the int8 chain's mean input (the empirical bias correction of Nagel et al. 2019):

    (5)  k = min(⌈255·max_j neg_j / (neg_j + pos_j)⌉, 254),  s_j = 1.2·max(pos_j / (255 − k), neg_j / k),
         t_i = 1.2·max z_i / 255    (a hidden layer's output steps: the next layer's input steps),
    (6)  a_i = max_j |W_ij·s_j| / 127,    Wq_ij = rint(W_ij·s_j / a_i)    (a zero row: a_i = 1/127),
    (7)  Bq_i = clamp(rint((W_i·x̄ + b_i) / a_i − Σ_j Wq_ij·c̄_j), −2^30, 2^30),
    (8)  sh = min(40, max(1, 21 − ⌊log2 max_i(a_i / t_i)⌋)),    M_i = min(rint(2^sh·a_i / t_i), 2^22 − 1).

``rint`` rounds half to even. A :class:`Layer` of ``n`` inputs is refused unless ``β = 128·255·n + max|Bq|
< 2^31`` and, hidden, ``β·max M + 2^(sh−1) < 2^53`` ((7), (8) keep both below 33 000 inputs): then float64
carries (2) exactly (BLAS sums integers below 2^53 exactly; NumPy has no int8 × int8 → int32 kernel), and
(3) is ``⌊acc·(M·2^−sh) + ½⌋``, exact too.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .nets import NET_KINDS, PolicyNet, prediction_layer

ArrayDict = dict[str, NDArray[Any]]
Rows = NDArray[np.floating[Any]]  # [N, columns] or one sample's [columns]
FloatArray = NDArray[np.float64]
CODES, QMAX, M_BITS = 255, 127, 22  # codes c in 0..255 (int8 q = c − 128); weights ±127; M < 2**22
EXACT, HEADROOM, BIAS_LIMIT = 2**53, 1.2, 2**30  # float64 holds every integer below EXACT


def read_only(a: NDArray[Any]) -> NDArray[Any]:
    """A view of ``a`` that cannot be written."""
    (out := np.asarray(a).view()).setflags(write=False)
    return out


@dataclass(frozen=True, slots=True)
class Layer:
    """One int8 layer, eqs. (2)-(4): ``Wq`` int8 ``[out, in]``, ``Bq`` int32, ``a``; a hidden layer's ``M``
    (int64) and ``sh`` (the last layer's: None, 0). Checked (ValueError; module docstring); read-only."""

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
        shapes_ok = wq.ndim == 2 and self.acc_scale.shape == bq.shape == (len(wq),)
        if wq.dtype != np.int8 or bq.dtype != np.int32 or not shapes_ok:
            raise ValueError("weight_q must be int8 [out, in], bias_q int32 [out] and acc_scale [out]")
        w, b = wq.astype(np.float64), bq.astype(np.float64)
        beta = 128 * CODES * wq.shape[1] + float(np.abs(b).max(initial=0.0))
        if beta >= 2**31:
            raise ValueError("the int32 accumulator could overflow")
        if mult is not None and not (mult.dtype == np.int64 and mult.shape == bq.shape and 1 <= sh < 62
                                     and 0 <= mult.min() <= mult.max() < 2**M_BITS):  # fmt: skip
            raise ValueError("malformed fixed-point multiplier or shift")
        if mult is not None and beta * float(mult.max()) + 2.0 ** (sh - 1) >= EXACT:  # rounds up only
            raise ValueError("float64 registers would not be exact")
        m = mult * 2.0**-sh if mult is not None else np.zeros(0)
        for name, v in (("w", w), ("b", b), ("m", m), ("weight_q", wq), ("bias_q", bq), ("multiplier", mult),
                        ("acc_scale", self.acc_scale)):  # fmt: skip
            object.__setattr__(self, name, None if v is None else read_only(v))

    def acc(self, codes: FloatArray) -> FloatArray:
        """Eq. (2) on codes ``[in]`` or ``[N, in]``, in float64 (exact)."""
        return codes @ self.w.T + self.b

    def requantize(self, acc: FloatArray) -> FloatArray:
        """Eq. (3) of a hidden layer as ``clamp(⌊acc·(M·2^−sh) + ½⌋, 0, 255)`` in float64 (exact)."""
        return np.clip(np.floor(acc * self.m + 0.5), 0, CODES)


@dataclass(frozen=True, slots=True)
class Calibration:
    """A build's measures on its rows: input offsets and steps, hidden steps ``t``, per layer ``x̄`` and ``c̄``."""

    kind: str
    offsets: tuple[int, int]  # signals k, predictions k
    signal_step: FloatArray
    prediction_step: FloatArray
    hidden_steps: tuple[FloatArray, ...]
    mean_inputs: tuple[FloatArray, ...]
    mean_codes: tuple[FloatArray, ...]


def check_rows(sig: Rows, pred: Rows, n_s: int, n_p: int, batch: bool, name: str = "") -> tuple[Rows, Rows]:
    """The rows as arrays; ValueError unless ``[N, n_s]`` and ``[N, n_p]`` (``batch``), else ``[n_s]``, ``[n_p]``."""
    rows = np.asarray(sig), np.asarray(pred)
    for what, a, n in zip((f"{name}signals", f"{name}predictions"), rows, (n_s, n_p), strict=True):
        if (a.ndim != 2 or a.shape[1] != n) if batch else a.shape != (n,):
            raise ValueError(f"{what} must have shape {f'[N, {n}]' if batch else f'[{n}]'}; got {a.shape}")
    if batch and len(rows[0]) != len(rows[1]):
        raise ValueError(f"need as many signal as prediction rows; got {len(rows[0])}, {len(rows[1])}")
    return rows


def input_codes(x: NDArray[Any], inv_step: FloatArray, k: int) -> FloatArray:
    """Eq. (1): ``clamp(⌊x·(1/s) + (k + ½)⌋, 0, 255)`` as floats, in this order of float operations."""
    return np.clip(np.floor(x * inv_step + (k + 0.5)), 0, CODES)


def grid_of_range(lo: FloatArray, hi: FloatArray) -> tuple[int, FloatArray]:
    """Eq. (5): ``(k, s)`` of one input segment whose columns range over ``[lo_j, hi_j]``."""
    neg, pos = np.maximum(-lo, 0.0), np.maximum(hi, 0.0)
    frac = np.divide(neg, neg + pos, out=np.zeros_like(neg), where=neg + pos > 0)
    k = min(math.ceil(float(frac.max()) * CODES) if frac.size else 0, CODES - 1)
    step = HEADROOM * np.maximum(pos / (CODES - k), neg / k if k else 0.0)
    return k, np.where(step > 0, step, 1.0 / CODES)


def _layer(w: FloatArray, b: FloatArray, step: FloatArray, x_mean: FloatArray, c_mean: FloatArray,
           out: FloatArray | None) -> Layer:  # fmt: skip
    """Eqs. (6)-(8): one layer on input steps ``step``; ``out``: a hidden layer's output steps ``t``."""
    w_eff = w * step
    scale = np.abs(w_eff).max(axis=1) / QMAX
    scale[scale == 0] = 1.0 / QMAX
    wq = np.rint(w_eff / scale[:, None])
    bq = np.clip(np.rint((w @ x_mean + b) / scale - wq @ c_mean), -BIAS_LIMIT, BIAS_LIMIT)
    if out is None:
        return Layer(wq.astype(np.int8), bq.astype(np.int32), scale)
    ratio = scale / out
    sh = min(40, max(1, M_BITS - 1 - math.floor(math.log2(float(ratio.max())))))  # largest M: [2^21, 2^22)
    mult = np.minimum(np.rint(ratio * 2.0**sh), 2**M_BITS - 1).astype(np.int64)
    return Layer(wq.astype(np.int8), bq.astype(np.int32), scale, mult, sh)


def _weights(net: PolicyNet) -> list[tuple[FloatArray, FloatArray]]:  # every (W, b) in float64, copies
    return [(m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in net.linear_layers()]  # fmt: skip


def calibrate(net: PolicyNet, signals: Rows, predictions: Rows) -> Calibration:
    """Measure ``net``'s grids and mean inputs on rows ``[N, n_signals]`` and ``[N, n_predictions]``."""
    return CalibrationRun(net, signals, predictions, chunk=max(1, np.size(signals))).run()  # one chunk


class CalibrationRun:
    """:func:`calibrate` in bounded steps, for the rebuilds inside the real-time loop (docs/method.md §4).

    One pass of the deployed net over 1000 rows costs about 10 ms of CPU, twice a learning tick's budget
    (p99 ≤ 5 ms); a step does one chunk's work (about 1 ms warm). With ``K = ⌈N / chunk⌉`` chunks, :meth:`advance` does one
    of ``2K + L − 1`` steps (``L`` layers): K float (a chunk's rows copied, then through the float layers),
    K int8 through the wide first layer, one per hidden layer. The result is :func:`calibrate`'s on the
    weights at the start and the rows as copied (min, max, integer sums and in-order means are exact)."""

    def __init__(self, net: PolicyNet, signals: Rows, predictions: Rows, chunk: int) -> None:
        """Snapshot ``net``'s weights; the rows (N >= 1) are copied as their chunks come."""
        sig, pred = check_rows(signals, predictions, net.n_signals, net.n_predictions, True, "calib_")
        if len(sig) < 1 or chunk < 1:
            raise ValueError(f"need N >= 1 rows of both and chunk >= 1; got {len(sig)}, {len(pred)}, {chunk}")
        k = -(-len(sig) // chunk)
        self.kind, self._layers = net.kind, _weights(net)
        self._done: Calibration | None = None
        self._bounds = [len(sig) * j // k for j in range(k + 1)]
        self._rows: list[tuple[FloatArray, FloatArray]] = []  # the chunks as copied, in float64 (arrays
        self._run = self._steps(sig, pred, prediction_layer(net))  # of one chunk: no huge-page faults)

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
            self._done = next(self._run)
        return self._done

    def advance(self) -> Calibration | None:
        """One step: the :class:`Calibration` after the last (and on any later call), else None.
        ValueError on a non-finite row (met in the float pass)."""
        if self._done is None:
            self._done = next(self._run)
        return self._done

    def _steps(self, signals: Rows, predictions: Rows, join: int) -> Iterator[Calibration | None]:
        layers, n, rows = self._layers, self._bounds[-1], self._rows
        chunks, last = list(itertools.pairwise(self._bounds)), len(layers) - 1
        sums = [np.zeros(w.shape[1]) for w, _ in layers]  # each layer's input summed over the rows, in order
        tops = [np.zeros(len(w)) for w, _ in layers[:-1]]  # each hidden layer's largest outputs
        ranges = [(np.full(a.shape[1], np.inf), np.full(a.shape[1], -np.inf)) for a in (signals, predictions)]
        for lo, hi in chunks:  # the float pass: per step, all of its work on one chunk's rows
            rows.append(
                (sig := signals[lo:hi].astype(np.float64), pred := predictions[lo:hi].astype(np.float64))
            )
            if not (np.isfinite(sig).all() and np.isfinite(pred).all()):
                raise ValueError(f"calibration rows {lo}..{hi - 1} hold non-finite values")
            for (low, high), part in zip(ranges, rows[-1], strict=True):
                np.minimum(low, part.min(axis=0), out=low)
                np.maximum(high, part.max(axis=0), out=high)
            x = np.hstack((sig, pred)) if join == 0 else sig
            for i, (w, b) in enumerate(layers):
                sums[i] = np.vstack((sums[i], x)).sum(axis=0)  # the running sum first: a mean's row order
                if i < last:
                    x = np.maximum(x @ w.T + b, 0.0)
                    np.maximum(tops[i], x.max(axis=0), out=tops[i])
                    x = np.hstack((x, pred)) if i + 1 == join else x
            yield None
        (s_k, s_step), (p_k, p_step) = (grid_of_range(low, high) for low, high in ranges)
        means = [total / n for total in sums]
        hidden = [np.where(t > 0, t, float(t.max()) or 1.0) * (HEADROOM / CODES) for t in tops]  # eq. (5)
        steps = [s_step, *hidden]
        if join >= 0:
            steps[join] = np.concatenate((steps[join], p_step))
        p_codes = input_codes(np.vstack([p for _, p in rows]), 1.0 / p_step, p_k)
        c_sum = np.zeros(len(means[0]))
        wq0 = _layer(*layers[0], steps[0], means[0], means[0], None).w  # its Wq (eq. 6) needs the grid only
        acc = np.empty((n, len(wq0)))
        for (lo, hi), (sig, _) in zip(chunks, rows, strict=True):  # the int8 pass through layer 0
            c = input_codes(sig, 1.0 / s_step, s_k)
            c = np.hstack((c, p_codes[lo:hi])) if join == 0 else c
            c_sum += c.sum(axis=0)  # integers: exact in any order
            if last:
                acc[lo:hi] = c @ wq0.T  # Wq_0·c: integers below 2^31, exact
            yield None
        codes, xc = [c_sum / n], acc
        for i in range(last):  # the chain through the hidden layers
            layer = _layer(*layers[i], steps[i], means[i], codes[i], hidden[i])
            xc = layer.requantize(acc + layer.b if i == 0 else layer.acc(xc))
            xc = np.hstack((xc, p_codes)) if i + 1 == join else xc
            codes.append(xc.mean(axis=0))
            if i + 1 < last:
                yield None
        yield Calibration(self.kind, (s_k, p_k), s_step, p_step, tuple(hidden), tuple(means), tuple(codes))


def quantize(net: PolicyNet, cal: Calibration, kept: tuple[Layer, ...] = ()) -> tuple[ArrayDict, tuple[Layer, ...]]:  # fmt: skip
    """The int8 arrays of ``net``'s weights on ``cal``, eqs. (6)-(8) (the format :class:`.int8.Int8Policy`
    reads), and their checked layers, the first ``kept`` as given; ValueError unless of ``cal``'s shapes."""
    join, mods, steps = prediction_layer(net), net.linear_layers(), [cal.signal_step, *cal.hidden_steps]
    if join >= 0:
        steps[join] = np.concatenate((steps[join], cal.prediction_step))
    if net.kind != cal.kind or [len(s) for s in steps] != [m.weight.shape[1] for m in mods]:
        raise ValueError("requantized() needs a net of the same kind and shape as this build's")
    meta = [NET_KINDS.index(net.kind), net.n_signals, net.n_predictions, net.n_terrains, len(mods), join]
    arrays: ArrayDict = {"meta": np.array(meta, dtype=np.int64), "input_offsets": np.array(cal.offsets),
                         "signals/step": cal.signal_step.copy(), "predictions/step": cal.prediction_step.copy()}  # fmt: skip
    layers = (*kept, *(_layer(w, b, steps[i], cal.mean_inputs[i], cal.mean_codes[i], (*cal.hidden_steps, None)[i])
                       for i, (w, b) in enumerate(_weights(net)) if i >= len(kept)))  # fmt: skip
    for at, la in ((f"layer{i}/", la) for i, la in enumerate(layers)):
        arrays |= {f"{at}weight_q": la.weight_q, f"{at}bias_q": la.bias_q, f"{at}acc_scale": la.acc_scale}
        if la.multiplier is None:
            arrays[f"{at}dequant"] = la.acc_scale.astype(np.float32)
        else:
            arrays[f"{at}multiplier"], arrays[f"{at}shift"] = la.multiplier, np.array([la.shift])
    return arrays, layers
