"""One policy net of the pipeline as an ensemble of members, with their learners and int8 builds
(paper Fig. 1a, "policy"; docs/method.md §4, §5).

Member m is the net built from the seeds + m × :data:`MEMBER_SEED_STRIDE`; the ensemble's probabilities
are the mean of its members' softmax outputs (one member: its own). Each member has a CLEAR learner
(:class:`.learner.ContinualLearner`) and the int8 build the daemon decides with, rebuilt every
``learner.requantize_every`` Adam steps (:meth:`PolicyEnsemble.requantize`). The members' builds run
side by side (:class:`Int8Ensemble`), each member's logits bit for bit its own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from exo_daemon.config import Config
from exo_daemon.state.arrays import Arrays

from .int8 import Int8Policy
from .learner import ContinualLearner
from .nets import WINDOWED_KINDS, PolicyNet, build_net
from .quantize import CODES, CalibrationRun, Rows

FloatArray = NDArray[np.float64]
#: Rows of one calibration pass per int8 build (docs/method.md §4).
CALIBRATION_CHUNK = 256
#: Seed offset between the members of an ensemble (``policy.members``, docs/method.md §4): member m
#: draws its initial weights, replay and training shuffles from the seeds + m × this.
MEMBER_SEED_STRIDE = 1000


class Int8Ensemble:
    """The K int8 builds of one net (an ensemble's members, docs/method.md §4), run side by side: eqs.
    (1)-(4) of :mod:`.quantize` on ``[K, ·]`` stacks of the members' codes, one batched product per layer
    instead of K. Every sum is of integers below 2^53, exact in any order, so each member's logits are
    its own :meth:`Int8Policy.logits` bit for bit. It exists for the CPU share of the real-time loop
    (docs/method.md §8): the decision, and its warm-up, cost one net's Python overhead instead of K's.
    One thread owns it: :meth:`swap` between ticks, never during :meth:`logits`."""

    __slots__ = ("_b", "_dequant", "_grids", "_m", "_w", "members")

    def __init__(self, members: Sequence[Int8Policy]) -> None:  # builds of one net, else ValueError
        for m in members:
            self._check(m, members[0])
        self.members = list(members)
        layers = [[m.layers[i] for m in members] for i in range(len(members[0].layers))]
        self._w = [np.stack([la.w for la in each]) for each in layers]  # [K, out, in], exact integers
        self._b = [np.stack([la.b for la in each]) for each in layers]  # [K, out]
        self._m = [np.stack([la.m for la in each]) for each in layers[:-1]]  # hidden: M·2^−sh [K, out]
        self._dequant = np.stack([m.dequant for m in members])
        self._grids = [(np.stack([m.grids[j][0] for m in members]),  # 1/s [K, n], then k + ½ [K, 1]
                        np.array([[m.grids[j][1] + 0.5] for m in members])) for j in (0, 1)]  # fmt: skip

    @staticmethod
    def _check(a: Int8Policy, b: Int8Policy) -> None:
        if (a.kind, a.pred_layer, [la.weight_q.shape for la in a.layers]) != (
                b.kind, b.pred_layer, [la.weight_q.shape for la in b.layers]):  # fmt: skip
            raise ValueError("an ensemble's members must be int8 builds of one net")

    def swap(self, member: int, build: Int8Policy) -> None:
        """Member ``member`` decides with ``build`` from now on (a build of the same net, else ValueError).
        A layer the build took over from the one before (:meth:`Int8Policy.requantized` ``keep``) is
        stacked already and is not copied again."""
        self._check(build, self.members[0])
        for i, (layer, old) in enumerate(zip(build.layers, self.members[member].layers, strict=True)):
            if layer is old:
                continue
            self._w[i][member], self._b[i][member] = layer.w, layer.b
            if i < len(self._m):
                self._m[i][member] = layer.m
        self._dequant[member] = build.dequant
        for j, (inv, half) in enumerate(self._grids):
            inv[member], half[member] = build.grids[j][0], build.grids[j][1] + 0.5
        self.members[member] = build

    def logits(self, signals: Rows, predictions: Rows) -> NDArray[np.float32]:
        """float32 logits ``[K, n_terrains]`` of one sample, one row per member (checks as one's)."""
        first = self.members[0]
        sig, pred = first.checked(signals, predictions, batch=False)
        (inv_s, half_s), (inv_p, half_p) = self._grids
        x = np.clip(np.floor(sig * inv_s + half_s), 0, CODES)  # eq. (1), one row per member
        for i, (w, b) in enumerate(zip(self._w, self._b, strict=True)):
            if i == first.pred_layer:
                x = np.concatenate((x, np.clip(np.floor(pred * inv_p + half_p), 0, CODES)), axis=1)
            acc = np.matmul(w, x[:, :, None])[:, :, 0] + b  # eq. (2)
            if i == len(self._m):
                return np.multiply(acc, self._dequant, dtype=np.float32)  # eq. (4)
            x = np.clip(np.floor(acc * self._m[i] + 0.5), 0, CODES)  # eq. (3)
        raise AssertionError("unreachable: the last layer has no multiplier")


def member_name(net: str, member: int) -> str:
    """The policy key of an ensemble's member: the net's own name for member 0, ``NET#m`` after."""
    return net if member == 0 else f"{net}#{member}"


def softmax(logits: NDArray[np.floating]) -> NDArray[np.float32]:
    """Softmax over the last axis, in float32."""
    z = np.asarray(logits, dtype=np.float32)
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return np.asarray(z / z.sum(axis=-1, keepdims=True), dtype=np.float32)


@dataclass(slots=True)
class PolicyUnit:
    """One policy net with its learner and its current int8 build; ``member`` of its net's ensemble.

    ``start_rows`` is the random generator's state before the member's start-up calibration rows were
    drawn: a build with no replay row yet draws the same rows again (:meth:`PolicyEnsemble.requantize`)."""

    net: PolicyNet
    learner: ContinualLearner
    int8: Int8Policy
    version: int = 0  # number of int8 builds since start
    recalibration: CalibrationRun | None = None  # the running (or last finished) one
    member: int = 0
    start_rows: Mapping[str, Any] = field(default_factory=dict)

    @property
    def windowed(self) -> bool:
        """Whether the net's ``signals`` input is the windowed features rather than the state."""
        return self.net.kind in WINDOWED_KINDS


Inputs = Callable[[PolicyUnit], tuple[FloatArray, FloatArray]]


class PolicyEnsemble:
    """Net ``name`` as ``members`` units; ``rng`` draws each member's start-up calibration rows in turn
    (uniform in the unit cube: the grids of the first build, before any replay row exists)."""

    def __init__(
        self, name: str, config: Config, n_in: int, n_gvfs: int, members: int, rng: np.random.Generator
    ) -> None:
        self.name, self.cfg = name, config.learner
        self.windowed = name in WINDOWED_KINDS
        self.keys = tuple(member_name(name, m) for m in range(members))
        self.units: dict[str, PolicyUnit] = {}
        for m, key in enumerate(self.keys):
            start = rng.bit_generator.state
            calib = rng.uniform(0.0, 1.0, size=(self.cfg.calibration_samples, n_in + n_gvfs))
            offset = m * MEMBER_SEED_STRIDE
            policy = dataclasses.replace(config.policy, seed=config.policy.seed + offset)
            learner = dataclasses.replace(config.learner, seed=config.learner.seed + offset)
            net = build_net(name, n_in, n_gvfs, len(config.terrains), policy)
            int8 = Int8Policy.from_float(net, calib[:, :n_in], calib[:, n_in:])
            self.units[key] = PolicyUnit(
                net, ContinualLearner(net, learner), int8, member=m, start_rows=start
            )
        self._stack: Int8Ensemble | None = None  # the members' builds side by side (several members)

    @property
    def updates(self) -> int:
        """Adam steps, summed over the members."""
        return sum(u.learner.updates for u in self.units.values())

    @property
    def version(self) -> int:
        """int8 builds since start, summed over the members."""
        return sum(u.version for u in self.units.values())

    def probs(self, signals: FloatArray, predictions: FloatArray) -> NDArray[np.float32]:
        """The int8 probabilities of one tick: one member's, or the mean of the members' side by side."""
        if len(self.keys) == 1:
            return softmax(self.units[self.keys[0]].int8.logits(signals, predictions))
        each = softmax(self.stack().logits(signals, predictions))
        return np.asarray(each.mean(axis=0), dtype=np.float32)

    def probs_fp32(self, signals: FloatArray, predictions: FloatArray) -> NDArray[np.float32]:
        """The float nets' probabilities of one tick (the members' mean)."""
        with torch.inference_mode():
            s, p = (torch.from_numpy(a.astype(np.float32))[None] for a in (signals, predictions))
            return self._mean([softmax(u.net(s, p)[0].numpy()) for u in self.units.values()])

    def batch_probs(
        self, inputs: Inputs, fp32: bool = False
    ) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
        """int8 probabilities ``[N, terrains]`` on a batch, and the float nets' if ``fp32``; ``inputs(unit)``
        gives a member's (signals, predictions) rows. No learning."""
        units = list(self.units.values())
        int8 = self._mean([softmax(u.int8.logits_batch(*inputs(u))) for u in units])
        if not fp32:
            return int8, None
        with torch.inference_mode():
            rows = [[torch.from_numpy(np.asarray(a, dtype=np.float32)) for a in inputs(u)] for u in units]
            floats = [softmax(u.net(s, p).numpy()) for u, (s, p) in zip(units, rows, strict=True)]
        return int8, self._mean(floats)

    @staticmethod
    def _mean(each: list[NDArray[np.float32]]) -> NDArray[np.float32]:
        return each[0] if len(each) == 1 else np.asarray(np.mean(each, axis=0), dtype=np.float32)

    def stack(self) -> Int8Ensemble:
        """The members' current int8 builds side by side (a swapped member copied in)."""
        builds = [self.units[k].int8 for k in self.keys]
        if self._stack is None:
            self._stack = Int8Ensemble(builds)
        for m, b in enumerate(builds):
            if self._stack.members[m] is not b:
                self._stack.swap(m, b)
        return self._stack

    def observe(self, inputs: Inputs, label: int) -> float | None:
        """One labelled sample: every member stores it, and learns from it as follows; returns the loss
        of the first member that stepped (None before any step).

        - A net that learns every layer (an untrained start) steps every member, as one net would.
        - Started from a model, whose first layers stay fixed (docs/method.md §5), the samples are dealt
          in turn: the n-th (counted by the first member's replay buffer, which every checkpoint holds)
          steps member n mod K only, however the labels fall, so personalizing costs one net's CPU.

        A member that stepped re-quantizes on its own schedule (``learner.requantize_every``)."""
        loss: float | None = None
        for key, step in zip(self.keys, self.member_steps(), strict=True):
            unit = self.units[key]
            unit_loss = unit.learner.observe(*inputs(unit), label, step=step)
            if unit_loss is not None and unit.learner.updates % self.cfg.requantize_every == 0:
                self.requantize(key)
            if loss is None:
                loss = unit_loss
        return loss

    def member_steps(self) -> tuple[bool, ...]:
        """Which members take an Adam step on the next labelled sample (:meth:`observe`)."""
        first = self.units[self.keys[0]].learner
        if first.fixed_layers == 0:
            return (True,) * len(self.keys)
        turn = first.buffer.seen % len(self.keys)
        return tuple(m == turn for m in range(len(self.keys)))

    def requantize(self, key: str, full: bool = False) -> None:
        """Build a fresh int8 net of member ``key`` from its float net and swap it in (a reference swap).

        Every build re-quantizes the current weights (:meth:`Int8Policy.requantized`, no pass over data).
        Grids and bias corrections follow the stream through a running :class:`CalibrationRun` on up to
        ``calibration_samples`` replay rows: each build advances it by one step of at most
        :data:`CALIBRATION_CHUNK` rows of one pass, the build where it finishes quantizes on its
        :class:`Calibration`, and the next build starts the next one; so no tick pays for a whole pass
        (docs/method.md §4). Where the learner keeps leading layers fixed (a start from a model,
        docs/method.md §5), a build advances the recalibration on every ``fixed_recalibrate_every``-th
        build only. A first build (``version`` 0),
        ``full`` (a checkpoint restore) and a build without a calibration calibrate at once instead
        (:meth:`Int8Policy.from_float`) and drop a running recalibration: on the replay rows, or, before
        the first labelled sample, on the member's start-up rows, as the pipeline was built.
        """
        unit, cfg = self.units[key], self.cfg
        buf = unit.learner.buffer
        n, fixed = min(len(buf), cfg.calibration_samples), unit.learner.fixed_layers
        # The reservoir already is a uniform sample of the stream; its first n rows need no extra
        # draw, so calibrating does not disturb the learner's random sequence.
        if full or unit.version == 0 or unit.int8.calibration is None:
            unit.recalibration = None
            signals, predictions = (buf.signals[:n], buf.predictions[:n]) if n else self._start_rows(unit)
            unit.int8 = Int8Policy.from_float(unit.net, signals, predictions)
        else:
            every = cfg.fixed_recalibrate_every if fixed else 1
            cal = None
            if unit.version % every == 0:
                run = unit.recalibration
                if run is None or run.done:  # snapshots the weights; copies the rows as its chunks come
                    rows = (buf.signals[:n], buf.predictions[:n])
                    run = unit.recalibration = CalibrationRun(unit.net, *rows, CALIBRATION_CHUNK)
                cal = run.advance()  # a new Calibration when it finishes
            unit.int8 = unit.int8.requantized(unit.net, cal, keep=fixed)  # fixed layers: as they were
        unit.version += 1
        if len(self.keys) > 1:  # now, while learning, rather than in the next tick's decision
            self.stack()

    def _start_rows(self, unit: PolicyUnit) -> tuple[FloatArray, FloatArray]:
        """The member's start-up calibration rows, drawn again from the state they were drawn from."""
        rng = np.random.Generator(np.random.PCG64())
        rng.bit_generator.state = dict(unit.start_rows)
        n_in = unit.net.n_signals
        rows = rng.uniform(0.0, 1.0, size=(self.cfg.calibration_samples, n_in + unit.net.n_predictions))
        return rows[:, :n_in], rows[:, n_in:]

    def fix_layers(self, k: int) -> None:
        """Every member keeps its first ``k`` layers as trained (a start from a model, docs/method.md §5)."""
        for unit in self.units.values():
            unit.learner.fix_layers(k)

    def state_arrays(self, prefix: str = "") -> Arrays:
        """Per member: ``<prefix><key>/version`` and its learner's arrays (weights, optimizer, replay)."""
        out: Arrays = {}
        for key, unit in self.units.items():
            out[f"{prefix}{key}/version"] = np.array([unit.version], dtype=np.int64)
            out.update({f"{prefix}{key}/{k}": v for k, v in unit.learner.state_arrays().items()})
        return out

    def load_state_arrays(self, arrays: Arrays, prefix: str = "") -> None:
        """Restore :meth:`state_arrays` (a missing version: 0) and build every member's int8 net at once.

        ValueError if anything is missing or malformed; the versions are checked before anything is
        assigned, a member that fails its learner's checks may leave earlier members restored."""
        versions = {k: np.asarray(arrays.get(f"{prefix}{k}/version", [0])).ravel() for k in self.keys}
        if any(v.shape != (1,) or not v[0] >= 0 for v in versions.values()):
            raise ValueError("checkpoint counters or model versions are malformed (found by fuzzing)")
        for key, unit in self.units.items():
            sub = f"{prefix}{key}/"
            unit.learner.load_state_arrays({k[len(sub) :]: v for k, v in arrays.items() if k.startswith(sub)})
            self.requantize(key, full=True)
            unit.version = int(versions[key][0])
