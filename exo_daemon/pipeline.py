"""One tick of the learning core as a pure, deterministic pipeline (paper Fig. 1; docs/method.md).

    sample set → state (normalize) → features (SKC, Alg. 1; windows) → GVFs (TOTD, Alg. 2) → policy (int8)
                                                                   ↘ learn from a label (CLEAR) ↗

``sense`` runs the label-free stages (state, SKC, V', windowed features);
``infer`` runs everything up to the decision, predicting with the GVF weights learned so far (V' of
Algorithm 2); ``learn_gvfs`` then applies that tick's TOTD step; ``learn`` trains the policy nets on the
same tick's (state, predictions) and re-quantizes the int8 net every ``learner.requantize_every``
updates; ``step`` does all three (test-then-train). The daemon publishes between ``infer`` and the two
learning steps, so learning never delays the decision. No clock, socket or thread is touched here, so the same object runs live,
in replay and in evaluation; identical inputs and seeds give bit-identical results.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray

from exo_daemon.config import Config
from exo_daemon.features import SelectiveKanervaCoder
from exo_daemon.features.window import WindowFeatures
from exo_daemon.gvf import GVFBank
from exo_daemon.policy.int8 import Int8Ensemble, Int8Policy
from exo_daemon.policy.learner import ContinualLearner
from exo_daemon.policy.nets import NET_KINDS, WINDOWED_KINDS, PolicyNet, build_net
from exo_daemon.policy.quantize import CalibrationRun
from exo_daemon.sample_set import SampleSet
from exo_daemon.state import Normalizer

FloatArray = NDArray[np.float64]
#: Rows of one calibration pass per int8 build (docs/method.md §4): about 0.85 ms on the deployed net;
#: 1000 rows in 4 chunks, a recalibration every 11 builds. 128 halves a step but swaps in older
#: calibrations (measured there: 97.1 % int8/float agreement against 99.1 % on one participant).
CALIBRATION_CHUNK = 256
#: Seed offset between the members of an ensemble (``policy.members``, docs/method.md §4): member m
#: draws its initial weights, replay and training shuffles from the seeds + m × this.
MEMBER_SEED_STRIDE = 1000


def member_name(net: str, member: int) -> str:
    """The policy key of an ensemble's member: the net's own name for member 0, ``NET#m`` after."""
    return net if member == 0 else f"{net}#{member}"


def softmax(logits: NDArray[np.floating]) -> NDArray[np.float32]:
    """Softmax over the last axis, in float32."""
    z = np.asarray(logits, dtype=np.float32)
    z = np.exp(z - z.max(axis=-1, keepdims=True))
    return np.asarray(z / z.sum(axis=-1, keepdims=True), dtype=np.float32)


@dataclass(frozen=True, slots=True)
class TickResult:
    """What one tick produced. ``probs``/``terrain``/``confidence`` are the deployed (int8) net's."""

    tick: int
    state: FloatArray  # normalized signals, [0, 1]
    predictions: FloatArray  # GVF predictions (1 − γ)·V, normalized signal units, group-major
    probs: NDArray[np.float32]
    terrain: int
    confidence: float
    model_version: int
    net_probs: Mapping[str, NDArray[np.float32]] = field(default_factory=dict)  # int8, every net
    net_probs_fp32: Mapping[str, NDArray[np.float32]] = field(default_factory=dict)  # float, if asked
    windowed: FloatArray = field(default_factory=lambda: np.zeros(0))  # windowed features (if any net)


@dataclass(slots=True)
class PolicyUnit:
    """One policy net with its learner and its current int8 build; ``member`` of its net's ensemble."""

    net: PolicyNet
    learner: ContinualLearner
    int8: Int8Policy
    version: int = 0  # number of int8 builds since start
    recalibration: CalibrationRun | None = None  # the running (or last finished) one: Pipeline.requantize
    member: int = 0

    @property
    def windowed(self) -> bool:
        """Whether the net's ``signals`` input is the windowed features rather than the state."""
        return self.net.kind in WINDOWED_KINDS


@dataclass(frozen=True, slots=True)
class Sensed:
    """The label-free stages of one tick: state, GVF predictions V', windowed features."""

    state: FloatArray
    predictions: FloatArray
    windowed: FloatArray

    def inputs(self, unit: PolicyUnit) -> tuple[FloatArray, FloatArray]:
        """(signals, predictions) as ``unit``'s net takes them."""
        return (self.windowed if unit.windowed else self.state), self.predictions


class Pipeline:
    """The learning core. ``nets`` lists the policy nets to run side by side (the deployed one first).

    The deployed net is an ensemble of ``policy.members`` nets (docs/method.md §4): its probabilities are
    the mean of its members'; a labelled tick trains every member, or one in turn from a model
    (:meth:`observe`). ``policies`` holds every
    member's unit (:func:`member_name`), ``members`` each net's member keys and ``nets`` the net names.
    """

    def __init__(self, config: Config, nets: tuple[str, ...] | None = None, with_fp32: bool = False) -> None:
        self.config = config
        self.deployed = config.policy.net
        names = tuple(dict.fromkeys((self.deployed, *(nets or ()))))
        for n in names:
            if n not in NET_KINDS:
                raise ValueError(f"unknown policy net {n!r}; known: {', '.join(NET_KINDS)}")
        n_signals = len(config.montage.signals)
        self.normalizer = Normalizer(config.montage)
        self.coder = SelectiveKanervaCoder(n_signals, config.skc)
        self.gvfs = GVFBank(
            self.coder.n_features, self.coder.n_active, n_signals, config.gvf.groups, config.gvf.dtype
        )
        self.with_fp32 = with_fp32
        self.windows = WindowFeatures(n_signals, config.policy.windows)  # every window from one ring
        self.uses_windows = any(n in WINDOWED_KINDS for n in names)
        n_windowed = self.windows.size
        self.nets = names
        self.policies: dict[str, PolicyUnit] = {}
        self.members: dict[str, tuple[str, ...]] = {}
        rng = np.random.default_rng(config.learner.seed)
        for name in names:
            n_in = n_windowed if name in WINDOWED_KINDS else n_signals
            k = config.policy.members if name == self.deployed else 1
            self.members[name] = tuple(member_name(name, m) for m in range(k))
            for m, key in enumerate(self.members[name]):
                calib = rng.uniform(
                    0.0, 1.0, size=(config.learner.calibration_samples, n_in + self.gvfs.n_gvfs)
                )
                offset = m * MEMBER_SEED_STRIDE
                policy = dataclasses.replace(config.policy, seed=config.policy.seed + offset)
                learner = dataclasses.replace(config.learner, seed=config.learner.seed + offset)
                net = build_net(name, n_in, self.gvfs.n_gvfs, len(config.terrains), policy)
                int8 = Int8Policy.from_float(net, calib[:, :n_in], calib[:, n_in:])
                self.policies[key] = PolicyUnit(net, ContinualLearner(net, learner), int8, member=m)
        self._stacks: dict[str, Int8Ensemble] = {}  # an ensemble's members' builds, side by side
        self.tick = 0
        self._last: Sensed | None = None

    def start_recording(self) -> None:
        """A new recording begins (offline use): the window restarts; learned state is kept."""
        self.windows.reset()

    def sense(self, sample_set: SampleSet) -> Sensed:
        """The label-free stages: normalize, code (Alg. 1), predict V' (Alg. 2, step left pending), window."""
        state = self.normalizer(sample_set.values)
        active = self.coder.active(state)
        predictions = self.gvfs.predict(active, state)  # every group predicts the same cumulants
        windowed = self.windows(state) if self.uses_windows else np.zeros(0)
        sensed = Sensed(state, predictions, windowed)
        self._last = sensed
        return sensed

    def warm(self) -> None:
        """Run the stages of :meth:`infer` that read without writing (SKC, V', the windows, every int8
        net) on the last tick's inputs and discard the results: their code and data are back in the CPU's
        caches when the next tick needs them (docs/method.md §9). Changes nothing; a no-op before the
        first tick."""
        last = self._last
        if last is None:
            return
        self.gvfs.values(self.coder.active(last.state))
        if self.uses_windows and not self.windows.empty:
            self.windows.current()
        for net in self.nets:  # every ensemble member
            self._int8_probs(net, last)

    def infer(self, sample_set: SampleSet) -> TickResult:
        """:meth:`sense` (the GVFs' TOTD step left pending), then decide with every int8 policy."""
        sensed = self.sense(sample_set)
        state, predictions = sensed.state, sensed.predictions
        net_probs = self.probs(sensed)
        fp32: dict[str, NDArray[np.float32]] = {}
        if self.with_fp32:
            each: dict[str, NDArray[np.float32]] = {}
            with torch.inference_mode():
                for k, u in self.policies.items():
                    s, p = (torch.from_numpy(a.astype(np.float32))[None] for a in sensed.inputs(u))
                    each[k] = softmax(u.net(s, p)[0].numpy())
            fp32 = {n: self._mean(each, n) for n in self.nets}
        probs = net_probs[self.deployed]
        terrain = int(np.argmax(probs))
        result = TickResult(
            tick=self.tick,
            state=state,
            predictions=predictions,
            probs=probs,
            terrain=terrain,
            confidence=float(probs[terrain]),
            model_version=self.model_version(),
            net_probs=net_probs,
            net_probs_fp32=fp32,
            windowed=sensed.windowed,
        )
        self.tick += 1
        return result

    def probs(self, sensed: Sensed) -> dict[str, NDArray[np.float32]]:
        """Every net's int8 probabilities on one tick's sensed inputs (an ensemble's: the mean)."""
        return {n: self._int8_probs(n, sensed) for n in self.nets}

    def _int8_probs(self, net: str, sensed: Sensed) -> NDArray[np.float32]:
        """``net``'s int8 probabilities on one tick; an ensemble's members run side by side
        (:class:`.policy.int8.Int8Ensemble`: each member's logits, bit for bit), then their mean."""
        keys = self.members[net]
        if len(keys) == 1:
            unit = self.policies[keys[0]]
            return softmax(unit.int8.logits(*sensed.inputs(unit)))
        each = softmax(self._stack(net).logits(*sensed.inputs(self.policies[keys[0]])))
        return np.asarray(each.mean(axis=0), dtype=np.float32)

    def _stack(self, net: str) -> Int8Ensemble:
        """``net``'s members' current int8 builds side by side (a swapped member copied in)."""
        builds = [self.policies[k].int8 for k in self.members[net]]
        stack = self._stacks.get(net)
        if stack is None:
            stack = self._stacks[net] = Int8Ensemble(builds)
        for m, b in enumerate(builds):
            if stack.members[m] is not b:
                stack.swap(m, b)
        return stack

    def _mean(self, each: Mapping[str, NDArray[np.float32]], net: str) -> NDArray[np.float32]:
        """A net's probabilities: its one member's, or the mean of its ensemble members' (§4)."""
        keys = self.members[net]
        if len(keys) == 1:
            return each[keys[0]]
        return np.asarray(np.mean([each[k] for k in keys], axis=0), dtype=np.float32)

    def batch_probs(
        self, net: str, inputs: Callable[[PolicyUnit], tuple[FloatArray, FloatArray]], fp32: bool = False
    ) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
        """``net``'s int8 probabilities ``[N, terrains]`` on a batch of ticks, and its float net's if
        ``fp32``; ``inputs(unit)`` gives a member's (signals, predictions) rows. No learning."""
        keys = self.members[net]
        each = {k: softmax(self.policies[k].int8.logits_batch(*inputs(self.policies[k]))) for k in keys}
        if not fp32:
            return self._mean(each, net), None
        floats: dict[str, NDArray[np.float32]] = {}
        with torch.inference_mode():
            for k in keys:
                s, p = (torch.from_numpy(np.asarray(a, dtype=np.float32)) for a in inputs(self.policies[k]))
                floats[k] = softmax(self.policies[k].net(s, p).numpy())
        return self._mean(each, net), self._mean(floats, net)

    def learner_updates(self, net: str | None = None) -> int:
        """Adam steps of ``net`` (default: the deployed one), summed over its ensemble's members."""
        return sum(self.policies[k].learner.updates for k in self.members[net or self.deployed])

    def model_version(self, net: str | None = None) -> int:
        """int8 builds of ``net`` (default: the deployed one) since start, summed over its members."""
        return sum(self.policies[k].version for k in self.members[net or self.deployed])

    def learn_gvfs(self) -> None:
        """The last inferred tick's TOTD step for every GVF (Algorithm 2 after V'); idempotent."""
        self.gvfs.learn()

    def learn(self, label: int) -> float | None:
        """Train every policy on the last inferred tick with ``label``; returns the deployed net's loss."""
        if self._last is None:
            raise RuntimeError("learn() needs a preceding infer()")
        if not 0 <= label < len(self.config.terrains):
            raise ValueError(f"label {label!r} is not a terrain index in [0, {len(self.config.terrains)})")
        loss: float | None = None
        for net in self.nets:
            net_loss = self.observe(net, self._last.inputs, label)
            if net == self.deployed:
                loss = net_loss
        return loss

    def observe(
        self, net: str, inputs: Callable[[PolicyUnit], tuple[FloatArray, FloatArray]], label: int
    ) -> float | None:
        """One labelled sample for ``net``: every member stores it, and learns from it as follows; returns
        the loss of the first member that stepped (None before any step).

        - A net that learns every layer (an untrained start) steps every member, as one net would.
        - Started from a model, whose first layers stay fixed (docs/method.md §5), the samples are dealt
          in turn: the n-th (counted by the first member's replay buffer, which every checkpoint holds)
          steps member n mod K only, however the labels fall, so personalizing costs one net's CPU.

        A member that stepped re-quantizes on its own schedule (``learner.requantize_every``)."""
        loss: float | None = None
        for key, step in zip(self.members[net], self.member_steps(net), strict=True):
            unit = self.policies[key]
            unit_loss = unit.learner.observe(*inputs(unit), label, step=step)
            if unit_loss is not None and unit.learner.updates % self.config.learner.requantize_every == 0:
                self.requantize(key)
            if loss is None:
                loss = unit_loss
        return loss

    def member_steps(self, net: str) -> tuple[bool, ...]:
        """Which of ``net``'s members take an Adam step on the next labelled sample (:meth:`observe`)."""
        keys = self.members[net]
        first = self.policies[keys[0]].learner
        if first.fixed_layers == 0:
            return (True,) * len(keys)
        turn = first.buffer.seen % len(keys)
        return tuple(m == turn for m in range(len(keys)))

    def requantize(self, name: str, full: bool = False) -> None:
        """Build a fresh int8 net from the float net and swap it in (atomic reference swap).

        Every build re-quantizes the current weights (:meth:`Int8Policy.requantized`, no pass over data,
        about a millisecond on the deployed net). Grids and bias corrections follow the stream through a
        running :class:`CalibrationRun` on up to ``calibration_samples`` replay rows: each build advances
        it by one step of at most :data:`CALIBRATION_CHUNK` rows of one pass, and the build where it finishes
        quantizes on its :class:`Calibration`; the next build starts the next one (with the defaults,
        1000 rows in chunks of 250: a recalibration every 11 builds, about 0.7 s). So no tick pays for a
        whole pass over the rows (docs/method.md §4). Where the learner keeps leading layers fixed
        (a start from a model, docs/method.md §5), a build re-quantizes only the layers that learn and
        advances the recalibration on every ``fixed_recalibrate_every``-th build. A first build (``version`` 0: the first after start
        or after training), ``full`` (a checkpoint restore) and a build without a calibration calibrate at
        once instead (:meth:`Int8Policy.from_float`) and drop a running recalibration.
        """
        unit, cfg = self.policies[name], self.config.learner
        buf = unit.learner.buffer
        n, fixed = min(len(buf), cfg.calibration_samples), unit.learner.fixed_layers
        # The reservoir already is a uniform sample of the stream; its first n rows need no extra
        # draw, so calibrating does not disturb the learner's random sequence.
        if full or unit.version == 0 or not unit.int8.can_requantize:
            unit.recalibration = None
            unit.int8 = Int8Policy.from_float(unit.net, buf.signals[:n], buf.predictions[:n], fixed)
        else:
            every = cfg.fixed_recalibrate_every if fixed else 1
            cal = None
            if unit.version % every == 0:
                run = unit.recalibration
                if run is None or run.done:  # snapshots the weights, copies the rows (into the last run's)
                    rows = (buf.signals[:n], buf.predictions[:n])
                    run = unit.recalibration = CalibrationRun(unit.net, *rows, CALIBRATION_CHUNK, recycle=run)
                cal = run.advance()  # a new Calibration when it finishes
            unit.int8 = unit.int8.requantized(unit.net, cal, fixed)
        unit.version += 1
        net = next(n for n, keys in self.members.items() if name in keys)
        if len(self.members[net]) > 1:  # now, while learning, rather than in the next tick's decision
            self._stack(net)  # copies the new build in

    def state_arrays(self) -> dict[str, NDArray[np.generic]]:
        """All learned state as named arrays (for checkpoints; no pickle): prototypes, GVF weights and
        traces, normalization hold, and per net its weights, optimizer and replay buffer. A pending
        GVF step is learned first, so the arrays hold every transition seen."""
        self.gvfs.learn()
        out: dict[str, NDArray[np.generic]] = {
            "skc/prototypes": self.coder.prototypes.copy(),
            "state/last": self.normalizer.last.copy(),
            "pipeline/counters": np.array([self.tick, self.gvfs.steps], dtype=np.int64),
            "gvf/x": (self.gvfs.x if self.gvfs.x is not None else np.zeros(0, dtype=np.int64)).copy(),
        }
        for i, g in enumerate(self.gvfs.groups):
            for key in ("w", "e", "v", "v_old"):
                out[f"gvf/{i}/{key}"] = getattr(g, key).copy()
        for name, unit in self.policies.items():
            out[f"policy/{name}/version"] = np.array([unit.version], dtype=np.int64)
            out.update({f"policy/{name}/{k}": v for k, v in unit.learner.state_arrays().items()})
        return out

    def start_from(self, arrays: dict[str, NDArray[np.generic]]) -> None:
        """Start from a trained model's arrays (:func:`exo_daemon.model.start_arrays`): restore them, then
        keep each net's first ``learner.fixed_layers`` layers as trained, so that the user's selections
        personalize the later ones (docs/method.md §5). ValueError as :meth:`load_state_arrays`, or
        naming the key where a net has too few layers."""
        self.load_state_arrays(arrays)
        for unit in self.policies.values():
            unit.learner.fix_layers(self.config.learner.fixed_layers)

    def load_state_arrays(self, arrays: dict[str, NDArray[np.generic]]) -> None:
        """Restore :meth:`state_arrays`; anything missing or mis-shaped raises ValueError.

        The core state is checked before anything is assigned; a policy that fails its own checks may
        leave earlier policies restored, so after a ValueError the caller starts from a fresh Pipeline.
        """

        def get(key: str, like: NDArray[np.generic]) -> NDArray[np.generic]:
            if key not in arrays:
                raise ValueError(f"checkpoint lacks {key!r}")
            a = np.asarray(arrays[key])
            if a.shape != like.shape:
                raise ValueError(f"checkpoint {key!r} has shape {a.shape}, expected {like.shape}")
            return a

        prototypes = get("skc/prototypes", self.coder.prototypes)
        if not np.array_equal(prototypes, self.coder.prototypes):
            raise ValueError("checkpoint prototypes differ from this config's (another skc.seed?)")
        last = get("state/last", self.normalizer.last)
        last_f = np.asarray(last, dtype=np.float64)
        if not (np.isfinite(last_f).all() and ((last_f >= 0) & (last_f <= 1)).all()):
            raise ValueError("checkpoint state/last is not a normalized state in [0, 1]")
        tick, steps = (int(v) for v in get("pipeline/counters", np.zeros(2, dtype=np.int64)))
        versions = {n: np.asarray(arrays.get(f"policy/{n}/version", [0])).ravel() for n in self.policies}
        if tick < 0 or steps < 0 or any(v.shape != (1,) or not v[0] >= 0 for v in versions.values()):
            raise ValueError("checkpoint counters or model versions are malformed (found by fuzzing)")
        x = np.asarray(arrays.get("gvf/x", np.zeros(0)), dtype=np.int64)
        if x.size not in (0, self.coder.n_active) or (
            x.size and not 0 <= x.min() <= x.max() < self.coder.n_features
        ):
            raise ValueError("checkpoint gvf/x is not a valid active-feature set")
        groups = [
            {k: get(f"gvf/{i}/{k}", getattr(g, k)) for k in ("w", "e", "v", "v_old")}
            for i, g in enumerate(self.gvfs.groups)
        ]
        for i, grp in enumerate(groups):
            if not all(np.isfinite(v).all() for v in grp.values()):
                raise ValueError(f"checkpoint GVF group {i} holds non-finite values")
        for name, unit in self.policies.items():
            prefix = f"policy/{name}/"
            sub = {k[len(prefix) :]: v for k, v in arrays.items() if k.startswith(prefix)}
            unit.learner.load_state_arrays(sub)  # validates itself
            self.requantize(name, full=True)
            unit.version = int(versions[name][0])
        self.normalizer.last[:] = last
        self.gvfs.drop_pending()  # the restored state replaces the transition in flight
        self.tick, self.gvfs.steps = tick, steps
        self.gvfs.x = x if x.size else None
        for g, grp in zip(self.gvfs.groups, groups, strict=True):
            for k, v in grp.items():
                getattr(g, k)[...] = v

    def step(self, sample_set: SampleSet, label: int | None = None) -> TickResult:
        """One tick: infer, then the GVF step, then learn when a label is given (test-then-train)."""
        result = self.infer(sample_set)
        self.learn_gvfs()
        if label is not None:
            self.learn(label)
        return result
