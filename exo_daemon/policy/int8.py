"""Run an int8 policy net, eqs. (1)-(4) of :mod:`.quantize` (docs/method.md §4): :meth:`Int8Policy.logits`
in float64 (exact), :meth:`Int8Policy.logits_batch` as literal int8 × int8 → int32 (a test: bit for bit)."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import quantize as build
from .nets import NET_KINDS, PolicyNet
from .quantize import CODES, ArrayDict, Calibration, Layer, Rows, read_only


class Int8Policy:
    """An int8-quantized policy net, immutable (the daemon swaps builds by reference); build with
    :meth:`from_float`, or load :meth:`state_arrays`."""

    __slots__ = ("_arrays", "_frozen", "calibration", "dequant", "grids", "kind", "layers", "n_predictions",
                 "n_signals", "n_terrains", "pred_layer")  # fmt: skip

    def __init__(
        self, arrays: ArrayDict, built: tuple[Layer, ...] = (), calibration: Calibration | None = None
    ) -> None:
        """Load the arrays of :meth:`state_arrays` (e.g. from a file), checked, copied: ValueError on a
        malformed set. ``built``: their layers, fresh from :func:`.quantize.quantize` (neither copied nor
        checked again). ``calibration`` (a build's) lets :meth:`requantized` rebuild."""
        arrays = {k: read_only(v if built else np.array(v)) for k, v in arrays.items()}
        try:
            kind_i, n_s, n_p, n_t, n_layers, join = (int(v) for v in arrays["meta"])
            offsets = [int(v) for v in arrays["input_offsets"]]
            steps = [np.asarray(arrays[f"{k}/step"], dtype=np.float64) for k in ("signals", "predictions")]
            layers = built or [self._layer(arrays, i, i < n_layers - 1) for i in range(n_layers)]
            dequant = arrays[f"layer{n_layers - 1}/dequant"]
        except (KeyError, TypeError, IndexError) as err:
            raise ValueError(f"int8 policy arrays are incomplete or malformed: {err!r}") from None
        if not 0 <= kind_i < len(NET_KINDS) or n_layers < 1 or n_s < 1 or n_p < 0 or join >= n_layers:
            raise ValueError(f"int8 policy meta is malformed: {arrays['meta']}")
        if [s.shape for s in steps] != [(n_s,), (n_p,)] or not set(offsets) <= set(range(CODES)) or not all(
                np.isfinite(s).all() and (s > 0).all() for s in steps):  # fmt: skip
            raise ValueError("input grids must be one finite positive step per column, offsets 0..254")
        n_in = n_s
        for i, layer in enumerate(layers):
            if layer.weight_q.shape[1] != (n_in := n_in + (n_p if i == join else 0)):
                raise ValueError(f"layer{i}: expects {layer.weight_q.shape[1]} inputs, gets {n_in}")
            n_in = len(layer.weight_q)
        if n_in != n_t or dequant.shape != (n_t,) or dequant.dtype != np.float32:
            raise ValueError(f"the last layer must have {n_t} outputs and a float32 [{n_t}] dequant scale")
        self._arrays, self.calibration = arrays, calibration
        self.layers, self.dequant = tuple(layers), dequant
        self.grids = tuple((read_only(1.0 / s), k) for s, k in zip(steps, offsets, strict=True))
        self.kind, self.n_signals, self.n_predictions, self.n_terrains = NET_KINDS[kind_i], n_s, n_p, n_t
        self.pred_layer, self._frozen = join, True

    @staticmethod
    def _layer(arrays: ArrayDict, i: int, hidden: bool) -> Layer:
        w, bias, scale = (arrays[f"layer{i}/{name}"] for name in ("weight_q", "bias_q", "acc_scale"))
        mult, shift = (arrays[f"layer{i}/multiplier"], int(arrays[f"layer{i}/shift"][0])) if hidden else (None, 0)  # fmt: skip
        try:
            return Layer(w, bias, scale, mult, shift)
        except ValueError as err:
            raise ValueError(f"layer{i}: {err}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        if getattr(self, "_frozen", False):
            raise AttributeError(f"Int8Policy is immutable; build a new one instead of setting {name!r}")
        object.__setattr__(self, name, value)

    @classmethod
    def from_float(cls, net: PolicyNet, calib_signals: Rows, calib_predictions: Rows) -> Int8Policy:
        """``net`` on grids calibrated on the rows (the replay buffer)."""
        cal = build.calibrate(net, calib_signals, calib_predictions)
        return cls(*build.quantize(net, cal), cal)

    def requantized(self, net: PolicyNet, calibration: Calibration | None = None, keep: int = 0) -> Int8Policy:  # fmt: skip
        """``net``'s weights on this build's grids or a newer ``calibration`` (no pass over data). On these
        grids the first ``keep`` layers are this build's (the caller's word that their weights are too)."""
        if (cal := calibration if calibration is not None else self.calibration) is None:
            raise ValueError("this int8 policy carries no calibration (loaded from arrays): use from_float")
        return type(self)(*build.quantize(net, cal, self.layers[:keep] if cal is self.calibration else ()), cal)  # fmt: skip

    def state_arrays(self) -> ArrayDict:
        """All quantized parameters and grids as plain arrays (copies; int8 weights, int32 biases)."""
        return {k: v.copy() for k, v in self._arrays.items()}

    def checked(self, signals: Rows, predictions: Rows, batch: bool) -> tuple[Rows, Rows]:
        """The inputs, if of this net's shapes (one sample, or ``batch``: as many rows of each) and finite."""
        sig, pred = build.check_rows(signals, predictions, self.n_signals, self.n_predictions, batch)
        if not (np.isfinite(sig).all() and np.isfinite(pred).all()):
            raise ValueError("need finite signals and predictions")
        return sig, pred

    def logits(self, signals: Rows, predictions: Rows) -> NDArray[np.float32]:
        """float32 logits of one sample, eqs. (1)-(4) in float64; ValueError on a bad shape or value."""
        sig, pred = self.checked(signals, predictions, batch=False)
        (inv_s, k_s), (inv_p, k_p) = self.grids
        x = build.input_codes(sig, inv_s, k_s)
        for i, layer in enumerate(self.layers):
            x = np.concatenate((x, build.input_codes(pred, inv_p, k_p))) if i == self.pred_layer else x
            if layer.multiplier is None:
                return np.multiply(layer.acc(x), self.dequant, dtype=np.float32)
            x = layer.requantize(layer.acc(x))
        raise AssertionError("unreachable: the last layer has no multiplier")

    def int8_activations_batch(self, signals: Rows, predictions: Rows
                               ) -> tuple[list[NDArray[np.int8]], NDArray[np.int32]]:  # fmt: skip
        """The literal int8/int32 scheme on N samples: each layer's int8 input and the last accumulator."""
        rows = self.checked(signals, predictions, batch=True)
        q_sig, q_pred = ((build.input_codes(v.astype(np.float64), inv, k) - 128).astype(np.int8)
                         for v, (inv, k) in zip(rows, self.grids, strict=True))  # fmt: skip
        x, inputs = q_sig, []
        for i, layer in enumerate(self.layers):
            inputs.append(x := np.concatenate((x, q_pred), axis=1) if i == self.pred_layer else x)
            wq = layer.weight_q.astype(np.int32)
            acc = x.astype(np.int32) @ wq.T + (layer.bias_q + 128 * wq.sum(axis=1, dtype=np.int32))
            if layer.multiplier is None:
                return inputs, acc
            code = (acc.astype(np.int64) * layer.multiplier + (1 << (layer.shift - 1))) >> layer.shift
            x = (np.clip(code, 0, CODES) - 128).astype(np.int8)
        raise AssertionError("unreachable: the last layer has no multiplier")

    def logits_batch(self, signals: Rows, predictions: Rows) -> NDArray[np.float32]:
        """float32 logits ``[N, n_terrains]`` by the literal int8 × int8 → int32 scheme."""
        _, acc = self.int8_activations_batch(signals, predictions)
        return np.multiply(acc, self.dequant, dtype=np.float32)
