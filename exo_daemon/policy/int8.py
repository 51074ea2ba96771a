"""Run an int8 policy net: the integer forward pass (docs/method.md §4; built by :mod:`.quantize`).

For one sample. An input segment (signals, predictions) with column steps ``s_j`` and code offset ``k``:

    c_j = clamp(⌊x_j / s_j + k + ½⌋, 0, 255),    q_j = c_j − 128 (int8),    x_j ≈ s_j·(c_j − k).

Each layer holds int8 weights ``Wq`` and int32 biases ``Bq`` on the codes ``c`` of its input (a segment's,
or the previous layer's; the predictions' codes join where the net joins them):

    acc_i = Σ_j Wq_ij·c_j + Bq_i = Σ_j Wq_ij·q_j + (Bq_i + 128·Σ_j Wq_ij)    (int32),  z_i ≈ a_i·acc_i.

A hidden layer requantizes with a fixed-point multiplier ``M_i`` and one shift ``sh``; the clamp at code
0 (real 0) is the ReLU; the last layer gives float32 logits:

    c'_i = clamp(⌊(acc_i·M_i + 2^(sh−1)) / 2^sh⌋, 0, 255),    logit_i = float32(acc_i)·a_i.

Fast path. NumPy has no int8 × int8 → int32 kernel, so :meth:`Int8Policy.logits` carries the same
integers in float64 registers, where BLAS sums them exactly: per hidden layer, the row ``[1, c]`` times
``F = [(Bq·M + 2^(sh−1)); Wqᵀ·M] / 2^sh``, then ``floor`` and the clamp. Every partial sum is a multiple of
``2^−sh`` below ``(Σ_j |Wq_ij|·255 + |Bq_i|)·M_i + 2^(sh−1) < 2^53`` (checked when a net is loaded), so
nothing rounds. The first layer (hidden, and wide: 600 inputs on the deployed net) keeps its integer
form instead: ``G = [Bq; Wqᵀ]``, so ``acc = [1, c]·G`` is an integer sum, in float32 where
``Σ_j |Wq_ij|·255 + |Bq_i| < 2^24`` (exact there, at half the bytes to read), else in float64; then
``⌊acc·(M·2^−sh) + ½⌋``, the same exact value as the fused sum. :meth:`Int8Policy.logits_batch` runs the
literal int8/int32 scheme; a test checks that both agree bit for bit. An ``Int8Policy`` is immutable
(read-only arrays): the daemon swaps in a new one by reference. Its single-sample scratch rows are its
one mutable part: call :meth:`logits` from one thread.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from . import quantize as build
from .nets import NET_KINDS, PolicyNet
from .quantize import CODES, EXACT, EXACT32, M_BITS, QMAX, ArrayDict, Calibration

FloatArray = NDArray[np.float64]
LayerArray = NDArray[np.floating[Any]]  # a layer's F: float64, or float32 integers (integer form)


def _ro(a: NDArray[Any]) -> NDArray[Any]:
    a = np.array(a)
    a.setflags(write=False)
    return a


def _fused(
    wq: NDArray[Any], bq: NDArray[Any], mult: NDArray[Any] | None, sh: int, i: int, integer: bool = False
) -> tuple[LayerArray, FloatArray | None]:
    """Layer ``i``'s ``F`` (module docstring), validated: int32 accumulator and float64 registers exact;
    ``(F, None)``. ``integer`` (a hidden layer): its integer form ``(G, M·2^−sh)`` instead (module
    docstring, "first layer")."""
    if wq.dtype != np.int8 or bq.dtype != np.int32 or wq.ndim != 2 or bq.shape != (wq.shape[0],):
        raise ValueError(f"layer{i}: weight_q must be int8 [out, in] and bias_q int32 [out]")
    bound = np.abs(wq.astype(np.int64)).sum(axis=1) * CODES + np.abs(bq.astype(np.int64))
    if int(bound.max()) >= 2**31:
        raise ValueError(f"layer{i}: the int32 accumulator could overflow")
    f = np.vstack((bq, wq.T)).astype(np.int64)  # [1 + in, out]: [1, c]·f = acc
    if mult is None:
        return _ro(f.astype(np.float64)), None
    if mult.shape != bq.shape or mult.dtype != np.int64 or not 0 <= mult.min() <= mult.max() < 2**M_BITS:
        raise ValueError(f"layer{i}: malformed fixed-point multiplier")
    if not 1 <= sh < 62 or int((bound * mult).max()) + 2 ** (sh - 1) >= EXACT:
        raise ValueError(f"layer{i}: malformed shift, or float64 registers would not be exact")
    if integer:
        return _ro(f.astype(np.float32 if int(bound.max()) < EXACT32 else np.float64)), _ro(mult * 2.0**-sh)
    f *= mult
    f[0] += 1 << (sh - 1)
    return _ro(f.astype(np.float64) * 2.0**-sh), None  # a power of two: exact


def _fused_built(
    layer: build.QuantLayer, wq8: NDArray[np.int8], hidden: bool, i: int, integer: bool = False
) -> tuple[LayerArray, FloatArray | None]:
    """:func:`_fused` of a layer :func:`.quantize.quantize_layers` just made, the same arrays bit for bit,
    straight from its ``Bq`` and ``Wq`` (``wq8``: its int8 array, 1/8 of the float one to read). Its checks
    pass where the bound ``β = 127·255·n_in + max_i |Bq_i| >= Σ_j |Wq_ij|·255 + |Bq_i|`` keeps ``β < 2^31``
    and ``β·max_i M_i + 2^(sh−1) < 2^53``: then every product and sum below is an integer times ``2^−sh``
    under ``2^53``, exact in float64 as in int64. Otherwise (or on a malformed ``M``) :func:`_fused` decides."""
    wq, bq, _, mult, sh = layer
    beta = max(float(bq.max(initial=0.0)), -float(bq.min(initial=0.0))) + QMAX * CODES * wq.shape[1]
    ok = beta < 2**31
    if hidden:  # max_i β_i·M_i <= β·max_i M_i
        ok = ok and len(mult) == len(bq) and 0 <= mult.min() <= (m_max := int(mult.max())) < 2**M_BITS
        ok = ok and 1 <= sh < 62 and beta * m_max + 2.0 ** (sh - 1) < EXACT
    if not ok:
        return _fused(wq.astype(np.int8), bq.astype(np.int32), mult if hidden else None, sh, i, integer)
    if integer:
        g: LayerArray = np.empty((1 + wq.shape[1], wq.shape[0]), dtype=build.sum_dtype(wq, bq))
        g[0], g[1:] = bq, wq8.T
        scale = np.asarray(mult * 2.0**-sh, dtype=np.float64)
        g.setflags(write=False)
        scale.setflags(write=False)
        return g, scale
    f = np.empty((1 + wq.shape[1], wq.shape[0]))
    if hidden:  # Wq·(M·2^−sh) = (Wq·M)·2^−sh and Bq·(M·2^−sh) + ½ = (Bq·M + 2^(sh−1))·2^−sh, all exact
        m = mult * 2.0**-sh
        np.multiply(wq8.T, m, out=f[1:])
        np.multiply(bq, m, out=f[0])
        f[0] += 0.5
    else:
        f[0], f[1:] = bq, wq8.T
    f.setflags(write=False)
    return f, None


def _check_grids(steps: list[FloatArray], offsets: list[int], n_s: int, n_p: int) -> None:
    """ValueError unless the input grids are one finite positive step per column and offsets 0..254."""
    if [s.shape for s in steps] != [(n_s,), (n_p,)] or not set(offsets) <= set(range(CODES)):
        raise ValueError("input grids must be one step per signal / prediction column, offsets 0..254")
    if not all(np.isfinite(s).all() and (s > 0).all() for s in steps):
        raise ValueError("input grid steps must be finite and positive")


class Int8Policy:
    """An int8-quantized policy net; build with :meth:`from_float`, or load :meth:`state_arrays`."""

    __slots__ = ("_arrays", "_cal", "_frozen", "_layers", "_out", "_p", "_s", "_src", "kind", "n_predictions",
                 "n_signals", "n_terrains", "pred_layer")  # fmt: skip

    _s: tuple[FloatArray, float, FloatArray, LayerArray]  # input coding: 1/s, k + ½, scratch, codes
    _p: tuple[FloatArray, float, FloatArray, LayerArray | None]

    def __init__(self, arrays: ArrayDict, calibration: Calibration | None = None) -> None:
        """Load the arrays of :meth:`state_arrays` (e.g. from a file), validated: ValueError on a malformed
        set. ``calibration`` (from :meth:`from_float`) lets :meth:`requantized` rebuild."""
        try:
            kind_i, n_s, n_p, n_t, n_layers, join = (int(v) for v in arrays["meta"])
            offsets = [int(v) for v in arrays["input_offsets"]]
            steps = [np.asarray(arrays[f"{k}/step"], dtype=np.float64) for k in ("signals", "predictions")]
            fused = [
                _fused(np.asarray(arrays[f"layer{i}/weight_q"]), np.asarray(arrays[f"layer{i}/bias_q"]),
                       np.asarray(arrays[f"layer{i}/multiplier"]) if i < n_layers - 1 else None,
                       int(arrays[f"layer{i}/shift"][0]) if i < n_layers - 1 else 0, i, i == 0 and n_layers > 1)
                for i in range(n_layers)
            ]  # fmt: skip
            dequant = np.asarray(arrays[f"layer{n_layers - 1}/dequant"])
        except (KeyError, TypeError, IndexError) as err:
            raise ValueError(f"int8 policy arrays are incomplete or malformed: {err!r}") from None
        if not 0 <= kind_i < len(NET_KINDS) or n_layers < 1 or n_s < 1 or n_p < 0 or join >= n_layers:
            raise ValueError(f"int8 policy meta is malformed: {arrays['meta']}")
        _check_grids(steps, offsets, n_s, n_p)
        n_in = [n_s + (n_p if join == 0 else 0)] + [len(f[0]) + (n_p if i + 1 == join else 0) for i, (f, _) in
                                                    enumerate(fused[:-1])]  # fmt: skip
        for i, (f, _) in enumerate(fused):
            if len(f) != 1 + n_in[i]:
                raise ValueError(f"layer{i}: expects {len(f) - 1} inputs, the previous layer gives {n_in[i]}")
        if fused[-1][0].shape[1] != n_t or dequant.shape != (n_t,) or dequant.dtype != np.float32:
            raise ValueError(f"the last layer must have {n_t} outputs and a float32 [{n_t}] dequant scale")
        self._setup({k: _ro(v) for k, v in arrays.items()}, fused, steps, offsets, _ro(dequant), calibration)

    @classmethod
    def _built(
        cls, net: PolicyNet, cal: Calibration, prev: Int8Policy | None = None, fixed: int = 0
    ) -> Int8Policy:
        """``net`` quantized on ``cal`` (:func:`.quantize.quantize_layers`), set up as ``cls(arrays, cal)``
        would be, bit for bit, without reading back and copying the arrays the quantizer just made:
        their shapes and dtypes hold by construction, the exactness checks by :func:`_fused_built`, and
        the cheap checks on the grids (a :class:`Calibration` may be made by hand) run as there.

        ``fixed``: how many leading layers the learner keeps fixed (docs/method.md §5); their float weights
        are recorded with the build. ``prev``: a build of the same net; where it was made on this ``cal``
        and a recorded layer's weights are still the net's, its arrays are taken over instead of
        quantized again (a layer's arrays depend on nothing else). Layers that learn are neither
        recorded nor compared."""
        mods = net.linear_layers()
        fixed = min(fixed, len(mods) - 1)
        keep, src = 0, []
        same = prev if prev is not None and cal is prev._cal else None  # a build on these grids, checked
        if same is not None:
            while keep < min(fixed, len(same._src)) and all(
                np.array_equal(now.detach().numpy(), then)
                for now, then in zip((mods[keep].weight, mods[keep].bias), same._src[keep], strict=True)
            ):
                src.append(same._src[keep])
                keep += 1
        src += [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in mods[keep:fixed]]
        arrays, layers = build.quantize_layers(net, cal, skip=keep)
        if same is None:
            arrays["signals/step"], arrays["predictions/step"] = (
                cal.signal_step.copy(),
                cal.prediction_step.copy(),
            )
            fresh = list(arrays.values())
        else:  # the grids' arrays and the kept layers' are the previous build's (read-only, checked there)
            layers_new = {k: v for k, v in arrays.items() if k.startswith("layer")}
            fresh, arrays = list(layers_new.values()), {**same._arrays, **layers_new}
        for a in fresh:
            a.setflags(write=False)  # new arrays, referenced nowhere else
        steps = [np.asarray(arrays[f"{k}/step"], dtype=np.float64) for k in ("signals", "predictions")]
        offsets = [int(v) for v in arrays["input_offsets"]]
        if same is None:
            _check_grids(steps, offsets, net.n_signals, net.n_predictions)
        n, prev_fused = len(layers), _own(same) if same is not None else []
        fused = [
            _fused_built(la, arrays[f"layer{i}/weight_q"], i < n - 1, i, i == 0 and n > 1)
            if la is not None
            else prev_fused[i]
            for i, la in enumerate(layers)
        ]
        self = object.__new__(cls)
        self._setup(arrays, fused, steps, offsets, arrays[f"layer{n - 1}/dequant"], cal, tuple(src), same)
        return self

    def _setup(
        self,
        arrays: ArrayDict,
        fused: list[tuple[LayerArray, FloatArray | None]],
        steps: list[FloatArray],
        offsets: list[int],
        dequant: NDArray[np.float32],
        calibration: Calibration | None,
        src: tuple[tuple[NDArray[np.float32], NDArray[np.float32]], ...] = (),
        same: Int8Policy | None = None,
    ) -> None:
        """Scratch rows and views over checked, read-only ``arrays`` and their layers' ``(F, None)`` or
        integer form ``(G, M·2^−sh)``; then frozen. ``src``: the float weights and biases each layer was
        quantized from (a build's; empty if loaded). ``same``: a build on the same grids, whose read-only
        inverse steps this one shares."""
        kind_i, n_s, n_p, n_t, _, join = (int(v) for v in arrays["meta"])
        # per layer: the constant 1 (bias), then its input codes; in its F's dtype, as its accumulator
        rows = [np.ones(len(f), dtype=f.dtype) for f, _ in fused]
        accs = [np.zeros(f.shape[1], dtype=f.dtype) for f, _ in fused]
        self._layers = [
            (f, rows[i], accs[i], (scale, np.zeros(len(scale))) if scale is not None else None,
             rows[i + 1][1 : 1 + len(accs[i])])
            for i, (f, scale) in enumerate(fused[:-1])
        ]  # fmt: skip
        self._out = (fused[-1][0], rows[-1], accs[-1], dequant)
        inverse = [_ro(1.0 / s) for s in steps] if same is None else [same._s[0], same._p[0]]
        coding = [(inv, k + 0.5, np.zeros(len(inv))) for inv, k in zip(inverse, offsets, strict=True)]
        self._s = (*coding[0], rows[0][1 : 1 + n_s])
        self._p = (*coding[1], rows[join][len(rows[join]) - n_p :] if join >= 0 else None)
        self.kind, self.n_signals, self.n_predictions, self.n_terrains = NET_KINDS[kind_i], n_s, n_p, n_t
        self.pred_layer, self._cal, self._src = join, calibration, src
        self._arrays = arrays
        self._frozen = True

    def __setattr__(self, name: str, value: Any) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"Int8Policy is immutable; build a new one instead of setting {name!r}")
        object.__setattr__(self, name, value)

    @classmethod
    def from_float(
        cls,
        net: PolicyNet,
        calib_signals: NDArray[np.floating],
        calib_predictions: NDArray[np.floating],
        fixed: int = 0,
    ) -> Int8Policy:
        """Quantize ``net`` on grids calibrated on the given rows (the replay buffer); ``fixed``: the
        learner's fixed leading layers, which later :meth:`requantized` builds may take over."""
        return cls._built(net, build.calibrate(net, calib_signals, calib_predictions), fixed=fixed)

    @property
    def can_requantize(self) -> bool:
        """True if :meth:`requantized` can rebuild from this build (it was made by :meth:`from_float`)."""
        return self._cal is not None

    def requantized(
        self, net: PolicyNet, calibration: Calibration | None = None, fixed: int = 0
    ) -> Int8Policy:
        """``net``'s current weights on this build's grids, or on a newer ``calibration`` of the same net
        (a finished :class:`.quantize.CalibrationRun`): no pass over data, so cheap enough to follow every
        learner update. The grids age with the rows they came from; :meth:`from_float` renews them.
        Of the first ``fixed`` layers (those the learner keeps fixed), each whose weights are those of
        this build, on its own grids, keeps its arrays."""
        cal = calibration if calibration is not None else self._cal
        if cal is None:
            raise ValueError("this int8 policy carries no calibration (loaded from arrays): use from_float")
        return type(self)._built(net, cal, self, fixed)

    def state_arrays(self) -> ArrayDict:
        """All quantized parameters and grids as plain arrays (copies; int8 weights, int32 biases)."""
        return {k: v.copy() for k, v in self._arrays.items()}

    def logits(self, signals: NDArray[np.floating], predictions: NDArray[np.floating]) -> NDArray[np.float32]:
        """float32 logits of one sample (the fast path); ValueError on a wrong shape or a non-finite value."""
        _code_inputs(signals, predictions, self, self)
        for f, row, acc, scale, nxt in self._layers:
            row.dot(f, out=acc)
            _requantize(acc, scale, nxt)
        f, row, acc, dequant = self._out
        row.dot(f, out=acc)
        return np.multiply(acc, dequant, dtype=np.float32)

    def int8_activations_batch(
        self, signals: NDArray[np.floating], predictions: NDArray[np.floating]
    ) -> tuple[list[NDArray[np.int8]], NDArray[np.int32]]:
        """The literal int8/int32 scheme on N samples: each layer's int8 input and the last accumulator."""
        sig, pred = build.finite_rows(signals, predictions, self.n_signals, self.n_predictions)
        a, n_layers = self._arrays, len(self._layers) + 1
        q_sig, q_pred = ((build.input_codes(v, inv, int(half)) - 128).astype(np.int8)
                         for v, (inv, half, _, _) in ((sig, self._s), (pred, self._p)))  # fmt: skip
        x, inputs = np.concatenate((q_sig, q_pred), axis=1) if self.pred_layer == 0 else q_sig, []
        for i in range(n_layers):
            inputs.append(x)
            wq = a[f"layer{i}/weight_q"].astype(np.int32)
            acc = x.astype(np.int32) @ wq.T + (a[f"layer{i}/bias_q"] + 128 * wq.sum(axis=1, dtype=np.int32))
            if i == n_layers - 1:
                return inputs, acc
            m, sh = a[f"layer{i}/multiplier"], int(a[f"layer{i}/shift"][0])
            code = np.clip((acc.astype(np.int64) * m + (1 << (sh - 1))) >> sh, 0, CODES)
            x = (code - 128).astype(np.int8)
            if i + 1 == self.pred_layer:
                x = np.concatenate((x, q_pred), axis=1)
        raise AssertionError("unreachable")

    def logits_batch(
        self, signals: NDArray[np.floating], predictions: NDArray[np.floating]
    ) -> NDArray[np.float32]:
        """float32 logits ``[N, n_terrains]`` by the literal int8 × int8 → int32 scheme."""
        _, acc = self.int8_activations_batch(signals, predictions)
        return np.multiply(acc, self._out[3], dtype=np.float32)


def torch_logits(
    net: PolicyNet, signals: NDArray[np.floating], predictions: NDArray[np.floating]
) -> NDArray[np.float32]:
    """float32 logits of the float net for ``[N, ·]`` numpy inputs (reference for tests and benchmarks)."""
    with torch.inference_mode():
        s = torch.as_tensor(np.asarray(signals, dtype=np.float32))
        p = torch.as_tensor(np.asarray(predictions, dtype=np.float32))
        out: NDArray[np.float32] = net(s, p).numpy().copy()
        return out


class Int8Ensemble:
    """The fast path of :meth:`Int8Policy.logits` for the K int8 builds of one net (an ensemble's members,
    docs/method.md §4), run side by side: each member's products are its own (the same ``row·F``), while
    the input coding, the requantizing clamps and the dequantization run once on ``[K, ·]`` stacks, so the
    logits equal each member's own bit for bit at less Python overhead.

    Each layer's ``F`` lives stacked ``[K, 1 + in, out]``. Unlike an ``Int8Policy`` the stacks are
    mutable: :meth:`swap` copies a new build of one member into them, only the layers whose arrays that
    build did not take over from the one before (a fixed first layer stays, docs/method.md §5). One
    thread owns an ensemble: swap between ticks, never during :meth:`logits`."""

    __slots__ = ("_layers", "_out", "_p", "_s", "_stacks", "members")

    def __init__(self, members: Sequence[Int8Policy]) -> None:
        """Stack ``members`` (builds of one net: the same kind and shapes, else ValueError)."""
        self._stack(members)

    def _stack(self, members: Sequence[Int8Policy]) -> None:
        first, k = members[0], len(members)
        for m in members:
            self._check(m, first)
        own = [_own(m) for m in members]
        # a layer's stack in its members' widest dtype (float32 integers are exact in float64)
        stacked = [np.stack([layers[i][0] for layers in own]) for i in range(len(own[0]))]
        scales = [np.stack([sc for sc in (layers[i][1] for layers in own) if sc is not None])
                  if own[0][i][1] is not None else None for i in range(len(own[0]))]  # fmt: skip
        shape = [f.shape[1:] for f in stacked]
        rows = [np.ones((k, s[0]), dtype=f.dtype) for s, f in zip(shape, stacked, strict=True)]  # 1, codes
        accs = [np.zeros((k, s[1]), dtype=f.dtype) for s, f in zip(shape, stacked, strict=True)]
        dots = [tuple(zip(rows[i], f, accs[i], strict=True)) for i, f in enumerate(stacked)]
        self._layers = [
            (dots[i], accs[i], (sc, np.zeros(sc.shape)) if (sc := scales[i]) is not None else None,
             rows[i + 1][:, 1 : 1 + s[1]])
            for i, s in enumerate(shape[:-1])
        ]  # fmt: skip
        dequant = np.stack([m._out[3] for m in members])
        self._out = (dots[-1], accs[-1], dequant)
        grids, segments = [], []
        for j, (width, at) in enumerate(((first.n_signals, 0), (first.n_predictions, first.pred_layer))):
            inv = np.stack([(m._s, m._p)[j][0] for m in members])
            half = np.array([[(m._s, m._p)[j][1]] for m in members])  # [K, 1]
            codes = (
                None
                if at < 0
                else rows[at][:, 1 : 1 + width]
                if j == 0
                else rows[at][:, shape[at][0] - width :]
            )
            segments.append((inv, half, np.zeros((k, width)), codes))
            grids += [inv, half]
        self._s, self._p = segments
        self._stacks = (stacked, scales, dequant, grids)
        self.members = list(members)

    @staticmethod
    def _check(build: Int8Policy, first: Int8Policy) -> None:
        same = (build.kind, build.pred_layer, [(f.shape, sc is None) for f, sc in _own(build)])
        if same != (first.kind, first.pred_layer, [(f.shape, sc is None) for f, sc in _own(first)]):
            raise ValueError("an ensemble's members must be int8 builds of one net")

    def swap(self, member: int, build: Int8Policy) -> None:
        """Member ``member`` decides with ``build`` from now on (a build of the same net, else ValueError)."""
        self._check(build, self.members[0])
        stacked, scales, dequant, grids = self._stacks
        was, new = self.members[member], _own(build)
        if any(f.dtype != g.dtype == np.float64 for f, (g, _) in zip(stacked, new, strict=True)):
            self._stack([*self.members[:member], build, *self.members[member + 1 :]])  # wider: restack
            return
        for f, sc, (g, g_sc), (old, _) in zip(stacked, scales, new, _own(was), strict=True):
            if g is not old:  # a layer the build took over keeps its stacked copy
                f[member] = g
                if sc is not None:
                    sc[member] = g_sc
        dequant[member] = build._out[3]
        for j, (inv, half) in enumerate(zip(grids[::2], grids[1::2], strict=True)):
            if (build._s, build._p)[j][0] is not (was._s, was._p)[j][0]:  # else a build on the same grids
                inv[member], half[member] = (build._s, build._p)[j][:2]
        self.members[member] = build

    def logits(self, signals: NDArray[np.floating], predictions: NDArray[np.floating]) -> NDArray[np.float32]:
        """float32 logits ``[K, n_terrains]`` of one sample, one row per member; checks as
        :meth:`Int8Policy.logits`."""
        _code_inputs(signals, predictions, self, self.members[0])  # one row per member
        for dots, acc, scale, nxt in self._layers:
            for row, f, out in dots:
                row.dot(f, out=out)
            _requantize(acc, scale, nxt)
        dots, acc, dequant = self._out
        for row, f, out in dots:
            row.dot(f, out=out)
        return np.multiply(acc, dequant, dtype=np.float32)


def _requantize(acc: LayerArray, scale: tuple[FloatArray, FloatArray] | None, out: LayerArray) -> None:
    """A hidden layer's next codes into ``out``: ``clamp(⌊acc⌋, 0, 255)`` of a fused ``F``'s accumulator,
    of ``acc·(M·2^−sh) + ½`` in the integer form (``scale``: ``M·2^−sh`` and a float64 scratch; module
    docstring)."""
    if scale is not None:
        m, z = scale
        np.multiply(acc, m, out=z)
        z += 0.5
        acc = z
    np.floor(acc, out=acc)
    np.maximum(acc, 0.0, out=acc)
    np.minimum(acc, float(CODES), out=out)


def _code_inputs(
    signals: NDArray[np.floating],
    predictions: NDArray[np.floating],
    into: Int8Policy | Int8Ensemble,
    like: Int8Policy,
) -> None:
    """Check one sample (ValueError on a shape other than ``like``'s inputs, or a non-finite value), then
    write its input codes, one step at a time, into the rows of ``into``'s layers that take them."""
    signals, predictions = np.asarray(signals), np.asarray(predictions)
    if signals.shape != (like.n_signals,) or predictions.shape != (like.n_predictions,):
        build.check_rows("signals", signals, like.n_signals, batch=False)
        build.check_rows("predictions", predictions, like.n_predictions, batch=False)
    if not (math.isfinite(signals.dot(signals)) and math.isfinite(predictions.dot(predictions))):
        raise ValueError("signals and predictions must be finite")
    for x, (inv, half, tmp, codes) in ((signals, into._s), (predictions, into._p)):
        if codes is not None:
            np.multiply(x, inv, out=tmp)
            tmp += half
            np.floor(tmp, out=tmp)
            np.maximum(tmp, 0.0, out=tmp)
            np.minimum(tmp, float(CODES), out=codes)


def _own(policy: Int8Policy) -> list[tuple[LayerArray, FloatArray | None]]:
    """``policy``'s layers first to last: ``(F, None)``, or the integer form ``(G, M·2^−sh)`` (module
    docstring)."""
    layers = [(f, scale[0] if scale is not None else None) for f, _, _, scale, _ in policy._layers]
    return [*layers, (policy._out[0], None)]
