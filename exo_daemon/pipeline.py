"""One tick of the learning core as a chain of stages (paper Fig. 1a; docs/method.md).

    Fig. 1a                       stage                                      saves
    sensors → state               :class:`.state.Normalizer`                 ``state/last``
    state → features x            :class:`.features.SelectiveKanervaCoder`   ``skc/prototypes``
    x → GVF predictions           :class:`.gvf.GVFBank` (TOTD, Alg. 2)       ``gvf/…``
    state → windowed features     :class:`.features.window.WindowFeatures`   nothing: a restart pads anew
    (state, predictions) → policy :class:`.policy.ensemble.PolicyEnsemble`   ``policy/<member>/…``
    policy → decision             :func:`decide` (the deployed net's argmax)  nothing

``sense`` runs the label-free stages; ``infer`` adds the decision, predicting with the GVF weights learned
so far (V' of Algorithm 2); ``learn_gvfs`` then applies that tick's TOTD step; ``learn`` trains the policy
nets on the same tick's (state, predictions) (CLEAR, re-quantizing the int8 nets on their cadence);
``step`` does all three (test-then-train). The daemon publishes between ``infer`` and the two learning
steps, so learning never delays the decision. No clock, socket or thread is touched here, so the same
object runs live, in replay and in evaluation; identical inputs and seeds give bit-identical results.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config
from exo_daemon.features import SelectiveKanervaCoder
from exo_daemon.features.window import WindowFeatures
from exo_daemon.gvf import GVFBank
from exo_daemon.policy.ensemble import Inputs, PolicyEnsemble, PolicyUnit
from exo_daemon.policy.nets import NET_KINDS, WINDOWED_KINDS
from exo_daemon.sample_set import SampleSet
from exo_daemon.state import Normalizer
from exo_daemon.state.arrays import Arrays, take

FloatArray = NDArray[np.float64]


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


@dataclass(frozen=True, slots=True)
class Sensed:
    """The label-free stages of one tick: state, GVF predictions V', windowed features."""

    state: FloatArray
    predictions: FloatArray
    windowed: FloatArray

    def inputs(self, policy: PolicyEnsemble | PolicyUnit) -> tuple[FloatArray, FloatArray]:
        """(signals, predictions) as ``policy`` (a net's ensemble or one member) takes them."""
        return (self.windowed if policy.windowed else self.state), self.predictions


def decide(probs: NDArray[np.float32]) -> tuple[int, float]:
    """The decision stage: the most probable terrain and its probability."""
    terrain = int(np.argmax(probs))
    return terrain, float(probs[terrain])


class Pipeline:
    """The learning core. ``nets`` lists the policy nets to run side by side (the deployed one first).

    The deployed net is an ensemble of ``policy.members`` nets (docs/method.md §4), the others one net
    each; ``ensembles`` holds each net's :class:`PolicyEnsemble`, ``policies`` every member's unit
    (:func:`member_name`), ``members`` each net's member keys and ``nets`` the net names.
    """

    def __init__(self, config: Config, nets: tuple[str, ...] | None = None, with_fp32: bool = False) -> None:
        self.config = config
        self.deployed = config.policy.net
        self.nets = tuple(dict.fromkeys((self.deployed, *(nets or ()))))
        for n in self.nets:
            if n not in NET_KINDS:
                raise ValueError(f"unknown policy net {n!r}; known: {', '.join(NET_KINDS)}")
        n_signals = len(config.montage.signals)
        self.normalizer = Normalizer(config.montage)
        skc = self.coder = SelectiveKanervaCoder(n_signals, config.skc)
        self.gvfs = GVFBank(skc.n_features, skc.n_active, n_signals, config.gvf.groups, config.gvf.dtype)
        self.windows = WindowFeatures(n_signals, config.policy.windows)  # every window from one ring
        self.uses_windows = any(n in WINDOWED_KINDS for n in self.nets)
        self.with_fp32 = with_fp32
        rng = np.random.default_rng(config.learner.seed)  # every member's start-up calibration rows
        n_in = {n: self.windows.size if n in WINDOWED_KINDS else n_signals for n in self.nets}
        size = {n: config.policy.members if n == self.deployed else 1 for n in self.nets}
        n_gvfs = self.gvfs.n_gvfs
        self.ensembles = {n: PolicyEnsemble(n, config, n_in[n], n_gvfs, size[n], rng) for n in self.nets}
        self.policies = {key: u for e in self.ensembles.values() for key, u in e.units.items()}
        self.members = {n: e.keys for n, e in self.ensembles.items()}
        self.tick = 0
        self._last: Sensed | None = None

    def start_recording(self) -> None:
        """A new recording begins (offline use): the window restarts; learned state is kept."""
        self.windows.reset()

    def sense(self, sample_set: SampleSet) -> Sensed:
        """The label-free stages: normalize, code (Alg. 1), predict V' (Alg. 2, step left pending), window."""
        state = self.normalizer(sample_set.values)
        predictions = self.gvfs.predict(self.coder.active(state), state)  # every group: the same cumulants
        windowed = self.windows(state) if self.uses_windows else np.zeros(0)
        self._last = Sensed(state, predictions, windowed)
        return self._last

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
        self.probs(last)

    def infer(self, sample_set: SampleSet) -> TickResult:
        """:meth:`sense` (the GVFs' TOTD step left pending), then decide with every int8 policy."""
        sensed = self.sense(sample_set)
        net_probs = self.probs(sensed)
        fp32 = (
            {n: e.probs_fp32(*sensed.inputs(e)) for n, e in self.ensembles.items()} if self.with_fp32 else {}
        )
        probs = net_probs[self.deployed]
        terrain, confidence = decide(probs)
        result = TickResult(
            self.tick, sensed.state, sensed.predictions, probs, terrain, confidence, self.model_version(),
            net_probs=net_probs, net_probs_fp32=fp32, windowed=sensed.windowed,
        )  # fmt: skip
        self.tick += 1
        return result

    def probs(self, sensed: Sensed) -> dict[str, NDArray[np.float32]]:
        """Every net's int8 probabilities on one tick's sensed inputs (an ensemble's: the mean)."""
        return {n: e.probs(*sensed.inputs(e)) for n, e in self.ensembles.items()}

    def batch_probs(
        self, net: str, inputs: Inputs, fp32: bool = False
    ) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
        """``net``'s int8 probabilities on a batch, and its float net's if ``fp32``
        (:meth:`PolicyEnsemble.batch_probs`). No learning."""
        return self.ensembles[net].batch_probs(inputs, fp32)

    def learner_updates(self, net: str | None = None) -> int:
        """Adam steps of ``net`` (default: the deployed one), summed over its ensemble's members."""
        return self.ensembles[net or self.deployed].updates

    def model_version(self, net: str | None = None) -> int:
        """int8 builds of ``net`` (default: the deployed one) since start, summed over its members."""
        return self.ensembles[net or self.deployed].version

    def learn_gvfs(self) -> None:
        """The last inferred tick's TOTD step for every GVF (Algorithm 2 after V'); idempotent."""
        self.gvfs.learn()

    def learn(self, label: int) -> float | None:
        """Train every policy on the last inferred tick with ``label``; returns the deployed net's loss."""
        if self._last is None:
            raise RuntimeError("learn() needs a preceding infer()")
        if not 0 <= label < len(self.config.terrains):
            raise ValueError(f"label {label!r} is not a terrain index in [0, {len(self.config.terrains)})")
        losses = {n: e.observe(self._last.inputs, label) for n, e in self.ensembles.items()}
        return losses[self.deployed]

    def observe(self, net: str, inputs: Inputs, label: int) -> float | None:
        """One labelled sample for ``net`` (:meth:`PolicyEnsemble.observe`)."""
        return self.ensembles[net].observe(inputs, label)

    def member_steps(self, net: str) -> tuple[bool, ...]:
        """Which of ``net``'s members take an Adam step on the next labelled sample."""
        return self.ensembles[net].member_steps()

    def requantize(self, name: str, full: bool = False) -> None:
        """A fresh int8 build of member ``name`` (:meth:`PolicyEnsemble.requantize`)."""
        next(e for e in self.ensembles.values() if name in e.units).requantize(name, full)

    def state_arrays(self) -> Arrays:
        """All learned state as named arrays (for checkpoints; no pickle), each stage's under its prefix,
        and ``pipeline/counters`` = [ticks, GVF steps]. A pending GVF step is learned first, so the
        arrays hold every transition seen."""
        gvf = self.gvfs.state_arrays("gvf/")
        steps = int(gvf.pop("gvf/steps")[0])
        out: Arrays = {
            **self.coder.state_arrays("skc/"),
            **self.normalizer.state_arrays("state/"),
            "pipeline/counters": np.array([self.tick, steps], dtype=np.int64),
            **gvf,
        }
        for e in self.ensembles.values():
            out.update(e.state_arrays("policy/"))
        return out

    def start_from(self, arrays: Arrays) -> None:
        """Start from a trained model's arrays (:func:`exo_daemon.model.start_arrays`): restore them, then
        keep each net's first ``learner.fixed_layers`` layers as trained, so that the user's selections
        personalize the later ones (docs/method.md §5). ValueError as :meth:`load_state_arrays`, or
        naming the key where a net has too few layers."""
        self.load_state_arrays(arrays)
        for e in self.ensembles.values():
            e.fix_layers(self.config.learner.fixed_layers)

    def load_state_arrays(self, arrays: Arrays) -> None:
        """Restore :meth:`state_arrays`, stage by stage; anything missing or mis-shaped raises ValueError.

        Each stage checks its arrays before it assigns any; a stage that refuses may leave earlier ones
        restored, so after a ValueError the caller starts from a fresh Pipeline.
        """
        tick, steps = (int(v) for v in take(arrays, "pipeline/counters", np.zeros(2, dtype=np.int64)))
        if tick < 0 or steps < 0:
            raise ValueError("checkpoint counters or model versions are malformed (found by fuzzing)")
        self.coder.load_state_arrays(arrays, "skc/")
        self.normalizer.load_state_arrays(arrays, "state/")
        self.gvfs.load_state_arrays({**arrays, "gvf/steps": np.array([steps])}, "gvf/")
        for e in self.ensembles.values():
            e.load_state_arrays(arrays, "policy/")
        self.tick = tick

    def step(self, sample_set: SampleSet, label: int | None = None) -> TickResult:
        """One tick: infer, then the GVF step, then learn when a label is given (test-then-train)."""
        result = self.infer(sample_set)
        self.learn_gvfs()
        if label is not None:
            self.learn(label)
        return result
