"""CLEAR-style continual learner for a policy net (seed paper §Methods; Rolnick et al. 2019; docs/method.md §5).

Every labelled tick goes into a window of the ``batch_recent`` newest samples and into a reservoir replay
buffer (:class:`.replay.ReservoirBuffer`). Once the window is full, each tick does one Adam step
(lr ``cfg.lr``, the paper's 0.001) on cross-entropy over a batch of the recent window plus
``batch_replay`` replayed samples (16 + 16 = 32 by default, the paper's 50-50 new/replay split). As in
CLEAR, the replayed half is drawn before the tick's sample enters the reservoir, so a batch never holds
the current sample twice (and the first step waits until the reservoir holds ``batch_replay`` samples).

Speed (one step must fit a 30.3 ms tick next to everything else; target p50 <= 1 ms). The batch lives
in preallocated numpy arrays. The learner re-seats the net's parameters and gradients as views into one
flat weight and one flat grad tensor; the gradient is computed by hand-written backprop in NumPy
(:mod:`.backprop`: torch autograd spent ~600 µs per step here on dispatch and graph bookkeeping) and
:class:`FlatAdam` updates all weights with a dozen in-place NumPy passes (``torch.optim.Adam`` spent
120-170 µs per step in Python bookkeeping alone, even fused). Tests check both against torch.
Training draws no randomness except the buffer's own RNG, so for a given seed the weights are the same
bit for bit.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from exo_daemon.config.schema import LearnerConfig

from .backprop import BatchGradient
from .nets import PolicyNet
from .replay import ReservoirBuffer

ArrayDict = dict[str, NDArray[np.generic]]


class FlatAdam:
    """Adam (Kingma & Ba 2015, Algorithm 1; torch.optim.Adam's defaults) on one flat float32 array.

    Every operation is a float32 operation (the scalars as float32, as NumPy casts them). The three on
    the first moment ``m`` and the step ``m / d`` run in float64 registers and round once back to
    float32: where a weight's gradient has been zero for a while (dead ReLU units, unused windowed
    inputs), ``m`` decays into the subnormal range, and float32 multiplies and divides on subnormals take
    a microcode assist on x86 (about 450 of 520 µs a step on the deployed net after 1300 ticks, 69 % of
    ``m`` subnormal). The float64 product of two float32 numbers is exact, and a float64 quotient
    rounded to float32 is the correctly rounded float32 quotient (53 >= 2·24 + 2: Figueroa 1995, "When
    is double rounding innocuous?"), so each gives the float32 operation's result bit for bit
    (tests/policy/test_policy_learner.py). ``v`` decays 100 times slower; where it too turns subnormal
    (after ~10^5 zero-gradient steps) its float32 operations slow down, with the same results.
    """

    def __init__(
        self,
        param: NDArray[np.float32],
        grad: NDArray[np.float32],
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.param, self.grad, self.lr, self.betas, self.eps = param, grad, lr, betas, eps
        self.exp_avg = np.zeros_like(param)
        self.exp_avg_sq = np.zeros_like(param)
        self.step_count = 0
        self._tmp = np.zeros_like(param)
        self.start = 0  # entries before it keep their values (ContinualLearner.fix_layers)

    def step(self) -> None:
        """One Adam update of ``param[start:]`` (in place) from ``grad[start:]``."""
        b1, b2, s = self.betas[0], self.betas[1], self.start
        m, v, g, tmp = self.exp_avg[s:], self.exp_avg_sq[s:], self.grad[s:], self._tmp[s:]
        self.step_count += 1
        bc1 = 1.0 - b1**self.step_count
        bc2_sqrt = math.sqrt(1.0 - b2**self.step_count)
        np.multiply(m, np.float32(b1), out=m, dtype=np.float64, casting="same_kind")  # m *= b1, exactly
        np.multiply(g, 1.0 - b1, out=tmp)
        m += tmp
        v *= b2
        np.multiply(g, g, out=tmp)
        tmp *= 1.0 - b2
        v += tmp
        np.sqrt(v, out=tmp)
        tmp /= bc2_sqrt
        tmp += self.eps
        np.divide(m, tmp, out=tmp, dtype=np.float64, casting="same_kind")  # m / tmp, exactly
        np.multiply(tmp, np.float32(-self.lr / bc1), out=tmp, dtype=np.float64, casting="same_kind")
        self.param[s:] += tmp


def flatten_parameters(net: torch.nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """Re-seat ``net``'s parameters and gradients as views into one flat weight and one flat grad tensor."""
    params = list(net.parameters())
    total = sum(p.numel() for p in params)
    flat = torch.zeros(total, dtype=torch.float32)
    flat_grad = torch.zeros(total, dtype=torch.float32)
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            flat[offset : offset + n].copy_(p.reshape(-1))
            p.data = flat[offset : offset + n].view_as(p)
            p.grad = flat_grad[offset : offset + n].view_as(p)
            offset += n
    return flat, flat_grad


class ContinualLearner:
    """Online learner: :meth:`observe` one labelled sample per tick; ``updates`` counts Adam steps."""

    def __init__(self, net: PolicyNet, cfg: LearnerConfig) -> None:
        self.net = net
        self.cfg = cfg
        n_s, n_p, n_r = net.n_signals, net.n_predictions, cfg.batch_recent
        self.n_terrains = net.out.out_features
        self.buffer = ReservoirBuffer(cfg.buffer_capacity, n_s, n_p, cfg.seed)
        self.updates = 0
        self._recent_pos = 0  # next slot of the recent ring
        self._recent_count = 0
        b = n_r + cfg.batch_replay
        self._sig = np.zeros((b, n_s), dtype=np.float32)  # rows [:n_r] are the recent ring itself
        self._pred = np.zeros((b, n_p), dtype=np.float32)
        self._lab = np.zeros(b, dtype=np.int64)
        self._flat, self._flat_grad = flatten_parameters(net)
        self._gradient = BatchGradient(net, b)
        self.optimizer = FlatAdam(self._flat.numpy(), self._flat_grad.numpy(), cfg.lr)

    def _check(self, signals: NDArray[np.floating], predictions: NDArray[np.floating], label: int) -> None:
        n_s, n_p = self.net.n_signals, self.net.n_predictions
        if np.shape(signals) != (n_s,) or np.shape(predictions) != (n_p,):
            raise ValueError(
                f"expected signals[{n_s}] and predictions[{n_p}]; "
                f"got shapes {np.shape(signals)} and {np.shape(predictions)}"
            )
        if not isinstance(label, int | np.integer) or not 0 <= label < self.n_terrains:
            raise ValueError(f"label must be a terrain index in [0, {self.n_terrains}); got {label!r}")
        if not (np.isfinite(signals).all() and np.isfinite(predictions).all()):
            raise ValueError("signals and predictions must be finite (NaN/inf would poison the weights)")

    def observe(
        self, signals: NDArray[np.floating], predictions: NDArray[np.floating], label: int, step: bool = True
    ) -> float | None:
        """Store one labelled sample; once ``batch_recent`` exist, take one Adam step and return its loss.

        ``step=False`` only stores it (an ensemble member whose turn it is not: docs/method.md §4).
        Bad input raises ValueError before anything is stored.
        """
        self._check(signals, predictions, label)
        n_r, n_replay, buf = self.cfg.batch_recent, self.cfg.batch_replay, self.buffer
        ready = step and self._recent_count + 1 >= n_r and len(buf) >= n_replay
        if ready and n_replay:  # the replayed half first, from the buffer without this sample (CLEAR)
            idx = buf.sample_indices(n_replay)
            np.take(buf.signals, idx, axis=0, out=self._sig[n_r:])
            np.take(buf.predictions, idx, axis=0, out=self._pred[n_r:])
            np.take(buf.labels, idx, axis=0, out=self._lab[n_r:])
        i = self._recent_pos
        self._sig[i] = signals
        self._pred[i] = predictions
        self._lab[i] = label
        self._recent_pos = (i + 1) % n_r
        self._recent_count = min(self._recent_count + 1, n_r)
        buf.add(signals, predictions, int(label))
        if not ready:
            return None
        loss = self._gradient.loss_and_grad(self._sig, self._pred, self._lab)  # writes the net's .grad
        self.optimizer.step()
        self.updates += 1
        return loss

    @property
    def fixed_layers(self) -> int:
        """How many leading linear layers keep their weights (0: every layer learns)."""
        return self._gradient.first

    def fix_layers(self, k: int) -> None:
        """Keep the first ``k`` linear layers' weights; only the later ones learn (0: every layer learns).

        A population-trained net personalizes its later layers to the user's selections and keeps the
        features its first layers learned from many wearers (docs/method.md §5). Backpropagation stops at
        layer ``k`` and Adam steps only its parameters and the later ones (the leading entries of the flat
        arrays: :func:`flatten_parameters` lays them out in layer order)."""
        layers = self.net.linear_layers()
        if not isinstance(k, int | np.integer) or not 0 <= k < len(layers):
            raise ValueError(
                f"learner.fixed_layers must be in [0, {len(layers)}) for a {self.net.kind} net; got {k}"
            )
        self._gradient.first = int(k)
        self.optimizer.start = sum(m.weight.numel() + m.bias.numel() for m in layers[: int(k)])

    def calibration_arrays(self, n: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Up to ``n`` replay samples ``(signals, predictions)`` (copies) to calibrate an int8 policy on.

        Any fixed set of reservoir slots is itself a uniform sample of the stream, so the first ``n`` do.
        """
        k = min(n, len(self.buffer))
        return self.buffer.signals[:k].copy(), self.buffer.predictions[:k].copy()

    def state_arrays(self) -> ArrayDict:
        """Net weights, Adam moments and step count, recent window and replay buffer (arrays only)."""
        out: ArrayDict = {f"net/{k}": v.detach().numpy().copy() for k, v in self.net.state_dict().items()}
        opt = self.optimizer
        out["adam/exp_avg"] = opt.exp_avg.copy()
        out["adam/exp_avg_sq"] = opt.exp_avg_sq.copy()
        n_r = self.cfg.batch_recent
        out["recent/signals"] = self._sig[:n_r].copy()
        out["recent/predictions"] = self._pred[:n_r].copy()
        out["recent/labels"] = self._lab[:n_r].copy()
        meta = [self.updates, self._recent_pos, self._recent_count, opt.step_count]
        out["learner/meta"] = np.array(meta, dtype=np.int64)
        out["learner/fixed_layers"] = np.array([self.fixed_layers], dtype=np.int64)
        out.update({f"replay/{k}": v for k, v in self.buffer.state_arrays().items()})
        return out

    def _check_loaded(
        self, d: ArrayDict, meta: tuple[int, int, int, int], floats: list[Any], exp_avg_sq: NDArray[Any]
    ) -> None:
        """Values a later step would crash on (the checkpoint fuzz tests found it: a label of 2**63 - 1 in the recent window
        raised IndexError in every learning step after the restore) raise ValueError here instead."""
        updates, pos, count, adam_steps = meta
        n_r = self.cfg.batch_recent
        if not (0 <= pos < n_r and 0 <= count <= n_r and updates >= 0 and adam_steps >= 0):
            raise ValueError(f"checkpoint learner counters {list(meta)} are out of range")
        for key in ("recent/labels", "replay/labels"):
            lab = np.asarray(d.get(key, np.zeros(0, dtype=np.int64)))
            if not np.issubdtype(lab.dtype, np.integer) or (
                lab.size and not 0 <= lab.min() <= lab.max() < self.n_terrains
            ):
                raise ValueError(f"checkpoint {key} are not terrain indices in [0, {self.n_terrains})")
        replay = [d.get("replay/signals", np.zeros(0)), d.get("replay/predictions", np.zeros(0))]
        for a in (*floats, *replay):
            if not np.isfinite(np.asarray(a, dtype=np.float64)).all():
                raise ValueError("checkpoint learner state holds non-finite values")
        if exp_avg_sq.min(initial=0.0) < 0:
            raise ValueError("checkpoint Adam second moment is negative")

    def load_state_arrays(self, d: ArrayDict) -> None:
        """Restore from :meth:`state_arrays`; a checkpoint of another net shape raises ValueError."""
        sd = self.net.state_dict()
        try:
            weights = {k: torch.from_numpy(np.array(d[f"net/{k}"])) for k in sd}
            updates, pos, count, adam_steps = (int(v) for v in d["learner/meta"])
            recent = (d["recent/signals"], d["recent/predictions"], d["recent/labels"])
            moments = (np.array(d["adam/exp_avg"]), np.array(d["adam/exp_avg_sq"]))
            fixed = np.asarray(d.get("learner/fixed_layers", np.zeros(1, dtype=np.int64)))  # absent: none
            if fixed.shape != (1,) or not np.issubdtype(fixed.dtype, np.integer):
                raise ValueError(f"learner/fixed_layers must be one integer; got {fixed.dtype} {fixed.shape}")
        except (KeyError, ValueError, TypeError) as err:
            raise ValueError(f"learner checkpoint is incomplete or malformed: {err}") from None
        for k, v in weights.items():
            if v.shape != sd[k].shape:
                raise ValueError(
                    f"checkpoint weight {k} has shape {tuple(v.shape)}, net has {tuple(sd[k].shape)}"
                )
        n_r, opt = self.cfg.batch_recent, self.optimizer
        if moments[0].shape != tuple(opt.exp_avg.shape) or moments[1].shape != tuple(opt.exp_avg_sq.shape):
            raise ValueError("checkpoint Adam moments do not fit this net's parameter count")
        if recent[0].shape != self._sig[:n_r].shape or recent[1].shape != self._pred[:n_r].shape:
            raise ValueError("checkpoint recent window does not fit this learner's batch_recent / net shape")
        self._check_loaded(
            d, (updates, pos, count, adam_steps), [*weights.values(), *moments, *recent[:2]], moments[1]
        )
        if not 0 <= int(fixed[0]) < len(self.net.linear_layers()):
            raise ValueError(f"checkpoint learner/fixed_layers {int(fixed[0])} is out of range for this net")
        self.buffer.load_state_arrays({k[7:]: v for k, v in d.items() if k.startswith("replay/")})
        with torch.no_grad():
            self.net.load_state_dict(weights)  # copies into the flat views in place
        opt.exp_avg[...] = moments[0]
        opt.exp_avg_sq[...] = moments[1]
        opt.step_count = adam_steps
        self._sig[:n_r], self._pred[:n_r], self._lab[:n_r] = recent
        self.updates, self._recent_pos, self._recent_count = updates, pos, count
        self.fix_layers(int(fixed[0]))
