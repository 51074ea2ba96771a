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
weights of the same net with no pass over data (the learner's frequent rebuilds); :class:`CalibrationRun`
gives :func:`calibrate`'s result in bounded steps, so the rebuilds inside the real-time loop recalibrate
without one tick paying for a whole pass over the rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from .nets import NET_KINDS, PolicyNet, prediction_layer

ArrayDict = dict[str, NDArray[Any]]
FloatArray = NDArray[np.float64]
F = FloatArray  # short, for signatures
CODES, QMAX, M_BITS = 255, 127, 22  # codes c in 0..255 (int8 q = c − 128); weights ±127; M < 2**22
EXACT, HEADROOM, BIAS_LIMIT = 2**53, 1.2, 2**30  # float64 holds every integer below EXACT
EXACT32 = 2**24  # float32 holds every integer below EXACT32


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


def input_codes(x: FloatArray, inv_step: FloatArray, k: int, out: FloatArray | None = None) -> FloatArray:
    """``c = clamp(⌊x·(1/s) + (k + ½)⌋, 0, 255)``, in this order of float operations (both int8 paths);
    into ``out`` (``x``'s shape) if given."""
    c = np.multiply(x, inv_step, out=out)
    c += k + 0.5
    np.floor(c, out=c)
    return np.clip(c, 0, CODES, out=c)


def input_grid(x: FloatArray) -> tuple[int, FloatArray]:
    """``(k, s)`` of one input segment from its calibration rows (module docstring)."""
    return grid_of_range(x.min(axis=0), x.max(axis=0))


def grid_of_range(lo: FloatArray, hi: FloatArray) -> tuple[int, FloatArray]:
    """``(k, s)`` of one input segment whose columns range over ``[lo_j, hi_j]`` (module docstring)."""
    neg, pos = np.maximum(-lo, 0.0), np.maximum(hi, 0.0)
    span = neg + pos
    frac = np.divide(neg, span, out=np.zeros_like(span), where=span > 0)
    k = min(math.ceil(float(frac.max()) * CODES) if frac.size else 0, CODES - 1)
    step = HEADROOM * np.maximum(pos / (CODES - k), neg / k if k else 0.0)
    return k, np.where(step > 0, step, 1.0 / CODES)


def _weight_codes(w: F, step: F) -> tuple[F, F]:
    """``(Wq, a)`` of one layer on input steps ``step``: ``a_i = max_j |W_ij·s_j| / 127``,
    ``Wq_ij = rint(W_ij·s_j / a_i)`` (``Wq`` as floats)."""
    w_eff = w * step
    scale = np.maximum(w_eff.max(axis=1), -w_eff.min(axis=1))  # max_j |W_ij·s_j| without an |·| pass
    scale /= QMAX
    if not scale.all():  # a row of zeros
        scale[scale == 0] = 1.0 / QMAX
    np.divide(w_eff, scale[:, None], out=w_eff)
    return np.rint(w_eff, out=w_eff), scale


def sum_dtype(wq: F, bq: F | None = None) -> type[np.float32] | type[np.float64]:
    """The dtype that holds every partial sum of ``Σ_j Wq_ij·c_j (+ Bq_i)`` over codes ``c`` in 0..255
    exactly: float32 where ``Σ_j |Wq_ij|·255 (+ |Bq_i|) < 2^24`` in every row, else float64 (``Wq``,
    ``Bq`` as floats: integers below 2^53, so the bound itself is exact)."""
    bound = np.abs(wq).sum(axis=1) * CODES
    if bq is not None:
        bound += np.abs(bq)
    return np.float32 if float(bound.max(initial=0.0)) < EXACT32 else np.float64


def _hidden_step(top: F) -> F:
    """``t_i = 1.2·max(z_i) / 255`` from a hidden layer's per-channel maxima (a silent channel borrows
    the layer's largest)."""
    return np.where(top > 0, top, float(top.max()) or 1.0) * (HEADROOM / CODES)


def _next_codes(acc: NDArray[np.int64], mult: NDArray[np.int64], sh: int) -> F:
    """``c' = clamp(⌊(acc·M + 2^(sh−1)) / 2^sh⌋, 0, 255)`` (:mod:`.int8`), as floats."""
    return np.clip((acc * mult + (1 << (sh - 1))) >> sh, 0, CODES).astype(np.float64)


def _layer(
    w: F, b: F, step: F, x_mean: F, c_mean: F, out: F | None
) -> tuple[F, F, F, NDArray[np.int64], int]:
    """``(Wq, Bq, a, M, sh)`` of one layer (``Wq``, ``Bq`` as floats; ``M``, ``sh`` only for a hidden
    layer, whose output steps are ``out``)."""
    wq, scale = _weight_codes(w, step)
    bq = w @ x_mean
    bq += b
    bq /= scale
    bq -= wq @ c_mean
    np.rint(bq, out=bq)
    np.minimum(bq, BIAS_LIMIT, out=bq)
    np.maximum(bq, -BIAS_LIMIT, out=bq)  # the clamp to ±BIAS_LIMIT, in place
    if out is None:
        return wq, bq, scale, np.zeros(0, dtype=np.int64), 0
    ratio = scale / out
    sh = min(40, max(1, M_BITS - 1 - math.floor(math.log2(float(ratio.max())))))  # largest M: [2^21, 2^22)
    return wq, bq, scale, np.minimum(np.rint(ratio * 2.0**sh), 2**M_BITS - 1).astype(np.int64), sh


def _layer_weights(m: torch.nn.Linear) -> tuple[FloatArray, FloatArray]:
    """One layer's ``(W, b)`` as float64 copies (exact; NumPy's conversion costs less than torch's)."""
    return m.weight.detach().numpy().astype(np.float64), m.bias.detach().numpy().astype(np.float64)


def _weights(net: PolicyNet) -> list[tuple[FloatArray, FloatArray]]:
    """Every layer's ``(W, b)`` as float64 copies."""
    return [_layer_weights(m) for m in net.linear_layers()]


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
        hidden.append(_hidden_step(xf.max(axis=0)))
        wq, bq, _, mult, sh = _layer(w, b, step, means[i], codes[i], hidden[i])
        acc = (xc @ wq.T + bq).astype(np.int64)  # integers < 2^31: exact in float64
        xc, step = _next_codes(acc, mult, sh), hidden[i]
    return Calibration(net.kind, (s_k, p_k), s_step, p_step, tuple(hidden), tuple(means), tuple(codes))


class CalibrationRun:
    """:func:`calibrate` in bounded steps, for the rebuilds inside the real-time loop (docs/method.md §4).

    Started from a snapshot of ``net``'s weights and ``N`` rows, cut into ``K = ⌈N / chunk⌉`` chunks
    ``R_1 … R_K`` of nearly equal size (at most ``chunk`` rows). Each :meth:`advance` does one of
    ``2K + L − 1`` steps (``L`` layers), each bounded by ``chunk`` rows of one pass over the wide input or
    by one small layer on all ``N`` rows, whatever ``N`` is:

    - float pass, chunk ``R_j`` (steps 1 … K): its rows are copied (so a copy of all rows is never one
      tick's work), then, with ``x_0`` the net's input, ``x_{i+1} = max(W_i·x_i + b_i, 0)`` and the
      predictions appended where the net joins them, per column

          lo ← min(lo, min_{r∈R_j} x_{0,r}),   hi ← max(hi, max_r x_{0,r}),   S_i ← S_i + Σ_r x_{i,r},
          top_i ← max(top_i, max_r x_{i+1,r})   (inputs; every layer's input; hidden outputs).

      After ``R_K``: the grids ``(k, s)`` of the ranges ``[lo, hi]`` (module docstring), ``x̄_i = S_i / N``,
      ``t_i = 1.2·top_i / 255``, and layer 0's ``Wq_0``, which needs the grid only.
    - int8 pass over layer 0, chunk ``R_j`` (steps K + 1 … 2K): the input codes ``c_{0,r}`` (:func:`input_codes`),

          C_0 ← C_0 + Σ_r c_{0,r},    P_r = Wq_0·c_{0,r}   (kept: N × 64 on the deployed net).

      Layer 0 is the wide one (600 inputs on the deployed net); after it the rows are small.
    - one step per hidden layer ``i`` (steps 2K + 1 … 2K + L − 1): ``c̄_i`` (``C_0 / N`` for layer 0) gives
      ``Bq_i`` and ``M_i``, then ``acc_{i,r}`` (``P_r + Bq_0`` for layer 0) and the next codes
      ``c_{i+1,r}`` of all rows, as :func:`calibrate` runs the chain; the last step returns the result.

    The result is :func:`calibrate`'s on the weights and the rows as copied (a row of the caller's arrays
    may change until its chunk is copied, as the live replay buffer's do; the result is a calibration on a
    uniform sample of the stream all the same), bit for bit as far as the arithmetic allows: min and
    max are exact in any order; ``C_0``, ``P_r`` and ``acc`` are integers below 2^53, exact in float64; each
    ``S_i`` is reduced with the running sum as its first row, the sequential row order of the one-shot's
    ``mean`` along axis 0. Only a float product ``W_i·x_i`` could differ in its last bit, where BLAS sums a
    row in another order for another number of rows (OpenBLAS here does for chunks of 1 or 7 rows, not for
    64 or more: tests/policy/test_policy_calibration_run.py); then a step or mean moves by an ulp, and a
    value exactly on a rounding boundary could move by one code. Pure: no clock, no thread; the caller
    decides when to advance.
    """

    __slots__ = ("_bounds", "_c0", "_codes", "_csum", "_done", "_grids", "_hi", "_hidden", "_join", "_layers",
                 "_lo", "_means", "_n_p", "_n_s", "_p", "_pred", "_sig", "_src", "_step", "_top", "_wq0", "_x",
                 "_xc", "_xp", "_z", "kind")  # fmt: skip

    def __init__(
        self,
        net: PolicyNet,
        signals: NDArray[np.floating],
        predictions: NDArray[np.floating],
        chunk: int,
        recycle: CalibrationRun | None = None,
    ) -> None:
        """Snapshot ``net``'s weights; the rows ``[N, n_signals]``, ``[N, n_predictions]`` (N >= 1) are
        copied chunk by chunk in the float pass (class docstring), so the caller keeps them until then.

        ``recycle``: a finished run, never used again, whose arrays this one may take over where shapes
        agree (first-touch page faults on fresh arrays cost about as much as copying the rows)."""
        sig, pred = np.asarray(signals), np.asarray(predictions)
        check_rows("calib_signals", sig, net.n_signals, batch=True)
        check_rows("calib_predictions", pred, net.n_predictions, batch=True)
        n = len(sig)
        if not 1 <= n == len(pred) or chunk < 1:
            raise ValueError(f"need N >= 1 rows of both and chunk >= 1; got {n}, {len(pred)} and {chunk}")
        old = recycle if recycle is not None and recycle.done else None
        self.kind, self._src = net.kind, (sig, pred)
        self._sig: NDArray[Any] = _like(sig, old._sig if old else None)
        self._pred: NDArray[Any] = _like(pred, old._pred if old else None)
        self._n_s, self._n_p, self._join = net.n_signals, net.n_predictions, prediction_layer(net)
        self._layers = _weights(net)  # float64 copies: the snapshot the result belongs to
        k = -(-n // chunk)
        self._bounds = [n * j // k for j in range(k + 1)]
        width = -(-n // k)  # the widest chunk: sizes are ⌊N/K⌋ or ⌈N/K⌉ <= chunk
        # per layer its float input rows of one chunk, after row 0: the running sum S_i
        self._x: list[FloatArray] = [
            _empty((width + 1, w.shape[1]), old._x[i] if old else None)
            for i, (w, _) in enumerate(self._layers)
        ]
        for x in self._x:
            x[0] = 0.0
        self._xp = np.zeros((width, self._n_p))  # the predictions of one chunk where no layer takes them
        # scratch of one chunk: each hidden layer's output, the first layer's input codes
        self._z: list[FloatArray] = [
            _empty((width, w.shape[0]), old._z[i] if old else None)
            for i, (w, _) in enumerate(self._layers[:-1])
        ]
        self._c0: FloatArray = _empty((width, self._layers[0][0].shape[1]), old._c0 if old else None)
        # P_r = Wq_0·c_{0,r}: every row is set in the int8 pass
        self._p: FloatArray = _empty((n, self._layers[0][0].shape[0]), old._p if old else None)
        self._top = [np.zeros(w.shape[0]) for w, _ in self._layers[:-1]]
        self._lo, self._hi = np.full(self._n_s + self._n_p, np.inf), np.full(self._n_s + self._n_p, -np.inf)
        self._csum = np.zeros(self._layers[0][0].shape[1])
        self._step, self._wq0, self._xc = 0, np.zeros(0), np.zeros(0)
        self._done: Calibration | None = None
        self._grids: tuple[tuple[int, FloatArray], tuple[int, FloatArray]] = ((0, np.ones(0)),) * 2
        self._means: list[FloatArray] = []
        self._hidden: list[FloatArray] = []
        self._codes: list[FloatArray] = []

    @property
    def steps(self) -> int:
        """How many :meth:`advance` calls the whole calibration takes (``2K + L − 1``, at least ``2K + 1``)."""
        return 2 * (len(self._bounds) - 1) + max(1, len(self._layers) - 1)

    @property
    def done(self) -> bool:
        """Whether the last step has run (:meth:`advance` returned the :class:`Calibration`)."""
        return self._done is not None

    def run(self) -> Calibration:
        """Every remaining step at once."""
        while (cal := self.advance()) is None:
            pass
        return cal

    def advance(self) -> Calibration | None:
        """One step (class docstring): the :class:`Calibration` after the last (and on any later call),
        else None. ValueError on a non-finite row (met in the float pass)."""
        if self._done is not None:
            return self._done
        k, j = len(self._bounds) - 1, self._step
        if j < k:
            self._float_chunk(self._bounds[j], self._bounds[j + 1], last=j == k - 1)
        elif j < 2 * k:
            self._int_chunk(self._bounds[j - k], self._bounds[j - k + 1])
        else:
            self._done = self._chain(j - 2 * k)
        self._step += 1
        return self._done

    def _inputs(self, lo: int, hi: int) -> tuple[FloatArray, FloatArray]:
        """Chunk rows ``lo:hi`` as float64 (as :func:`finite_rows` converts them), written into the first
        layer's input buffer and, for the predictions, the joining layer's."""
        c = hi - lo
        sig = self._x[0][1 : c + 1, : self._n_s]
        pred = self._x[self._join][1 : c + 1, -self._n_p :] if self._join >= 0 else self._xp[:c]
        np.copyto(sig, self._sig[lo:hi])
        np.copyto(pred, self._pred[lo:hi])
        return sig, pred

    def _float_chunk(self, lo: int, hi: int, last: bool) -> None:
        c, n_s = hi - lo, self._n_s
        self._sig[lo:hi], self._pred[lo:hi] = self._src[0][lo:hi], self._src[1][lo:hi]
        sig, pred = self._inputs(lo, hi)
        # a column's min and max are finite iff all its values are (NaN propagates through both)
        ranges = [(part, seg.min(axis=0), seg.max(axis=0)) for part, seg in ((slice(0, n_s), sig),
                  (slice(n_s, None), pred)) if seg.size]  # fmt: skip
        if not all(np.isfinite(a).all() for _, lo_, hi_ in ranges for a in (lo_, hi_)):
            raise ValueError(f"calibration rows {lo}..{hi - 1} hold non-finite values")
        for part, lo_, hi_ in ranges:
            np.minimum(self._lo[part], lo_, out=self._lo[part])
            np.maximum(self._hi[part], hi_, out=self._hi[part])
        for i, (w, b) in enumerate(self._layers):
            rows = self._x[i][: c + 1]
            rows[0] = rows.sum(axis=0)  # S_i first, then the chunk's rows in order
            if i == len(self._layers) - 1:
                break
            z = np.matmul(rows[1:], w.T, out=self._z[i][:c])
            z += b
            np.maximum(z, 0.0, out=z)
            np.maximum(self._top[i], z.max(axis=0), out=self._top[i])
            self._x[i + 1][1 : c + 1, : z.shape[1]] = z
        if last:
            n, self._src = self._bounds[-1], (self._sig, self._pred)  # the caller's rows are free again
            s_grid = grid_of_range(self._lo[:n_s], self._hi[:n_s])
            p_grid = grid_of_range(self._lo[n_s:], self._hi[n_s:]) if self._n_p else (0, np.ones(0))
            self._grids = (s_grid, p_grid)
            self._means = [x[0] / n for x in self._x]
            self._hidden = [_hidden_step(t) for t in self._top]
            wq0 = _weight_codes(self._layers[0][0], self._in_step(0))[0]
            self._wq0 = wq0.astype(sum_dtype(wq0))  # P_r's products, exact (float32 where it can)

    def _in_step(self, i: int) -> FloatArray:
        """Layer ``i``'s input steps: the signals' or the previous layer's, the predictions' appended where
        they join."""
        step = self._grids[0][1] if i == 0 else self._hidden[i - 1]
        return np.concatenate((step, self._grids[1][1])) if i == self._join else step

    def _int_chunk(self, lo: int, hi: int) -> None:
        (s_k, s_step), (p_k, p_step) = self._grids
        sig, pred = self._inputs(lo, hi)
        xc = self._c0[: hi - lo]
        input_codes(sig, 1.0 / s_step, s_k, out=xc[:, : self._n_s])
        if self._join == 0:
            input_codes(pred, 1.0 / p_step, p_k, out=xc[:, self._n_s :])
        self._csum += xc.sum(axis=0)  # integers: exact in any order
        if len(self._layers) > 1:
            codes = xc.astype(np.float32) if self._wq0.dtype == np.float32 else xc  # 0..255: exact
            self._p[lo:hi] = np.matmul(codes, self._wq0.T)  # integers < 2^31: exact

    def _chain(self, i: int) -> Calibration | None:
        """Hidden layer ``i`` of the int8 chain on all rows (class docstring); the result after the last."""
        n, last = self._bounds[-1], len(self._layers) - 1
        if i == 0:
            self._codes.append(self._csum / n)
        if i < last:
            (w, b), x_mean, hidden = self._layers[i], self._means[i], self._hidden[i]
            wq, bq, _, mult, sh = _layer(w, b, self._in_step(i), x_mean, self._codes[i], hidden)
            acc = (self._p + bq if i == 0 else self._xc @ wq.T + bq).astype(np.int64)
            self._xc = _next_codes(acc, mult, sh)
            if i + 1 == self._join:
                (p_k, p_step) = self._grids[1]
                pc = input_codes(self._pred.astype(np.float64), 1.0 / p_step, p_k)
                self._xc = np.hstack((self._xc, pc))
            self._codes.append(self._xc.mean(axis=0))
            if i + 1 < last:
                return None
        (s_k, s_step), (p_k, p_step) = self._grids
        steps, means, codes = tuple(self._hidden), tuple(self._means), tuple(self._codes)
        return Calibration(self.kind, (s_k, p_k), s_step, p_step, steps, means, codes)


def _like(a: NDArray[Any], reuse: NDArray[Any] | None) -> NDArray[Any]:
    """An array of ``a``'s shape and dtype: ``reuse`` where it has them, else a new (empty) one."""
    fits = reuse is not None and reuse.shape == a.shape and reuse.dtype == a.dtype
    return reuse if reuse is not None and fits else np.empty_like(a)


def _empty(shape: tuple[int, int], reuse: NDArray[Any] | None) -> FloatArray:
    """A float64 array of ``shape`` (contents undefined): ``reuse`` where it has that shape."""
    return reuse if reuse is not None and reuse.shape == shape else np.empty(shape)


#: One quantized layer as :func:`_layer` gives it: ``(Wq, Bq, a, M, sh)``, ``Wq`` and ``Bq`` as floats.
QuantLayer = tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64], int]


def quantize(net: PolicyNet, cal: Calibration) -> ArrayDict:
    """The int8 arrays of ``net``'s current weights on ``cal`` (the format :mod:`.int8` reads)."""
    return quantize_layers(net, cal)[0]


def quantize_layers(
    net: PolicyNet, cal: Calibration, skip: int = 0
) -> tuple[ArrayDict, list[QuantLayer | None]]:
    """:func:`quantize`'s arrays and each layer's :data:`QuantLayer` (for :meth:`.int8.Int8Policy.requantized`,
    which fuses them without reading the arrays back). The arrays are new but for ``signals/step`` and
    ``predictions/step``, which are ``cal``'s own. The first ``skip`` layers are left out (no arrays, None):
    the caller has them from a build on the same weights and ``cal``."""
    join, mods, steps = prediction_layer(net), net.linear_layers(), [cal.signal_step, *cal.hidden_steps]
    if join >= 0:
        steps[join] = np.concatenate((steps[join], cal.prediction_step))
    if net.kind != cal.kind or [len(s) for s in steps] != [m.weight.shape[1] for m in mods]:
        raise ValueError("requantized() needs a net of the same kind and shape as this build's")
    meta = [NET_KINDS.index(net.kind), net.n_signals, net.n_predictions, net.n_terrains, len(mods), join]
    arrays: ArrayDict = {
        "meta": np.array(meta, dtype=np.int64),
        "input_offsets": np.array(cal.offsets, dtype=np.int64),
        "signals/step": cal.signal_step,
        "predictions/step": cal.prediction_step,
    }
    built: list[QuantLayer | None] = [None] * skip
    for i in range(skip, len(mods)):
        w, b = _layer_weights(mods[i])
        out = cal.hidden_steps[i] if i < len(mods) - 1 else None
        wq, bq, scale, mult, sh = layer = _layer(w, b, steps[i], cal.mean_inputs[i], cal.mean_codes[i], out)
        built.append(layer)
        arrays[f"layer{i}/weight_q"], arrays[f"layer{i}/bias_q"] = wq.astype(np.int8), bq.astype(np.int32)
        arrays[f"layer{i}/acc_scale"] = scale
        if out is None:
            arrays[f"layer{i}/dequant"] = scale.astype(np.float32)
        else:
            arrays[f"layer{i}/multiplier"], arrays[f"layer{i}/shift"] = mult, np.array([sh], dtype=np.int64)
    return arrays, built
