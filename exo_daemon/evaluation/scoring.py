"""One participant's stream → its scores (docs/method.md §6). Pure: arrays in, a JSON-ready result out.

The runner records, per tick, the labels, the normalized state, the GVF predictions and each net's
decisions (int8 and float, made before learning on the tick), plus the final int8 net's decisions over
the whole recording. :func:`score_stream` turns that record into a :class:`ParticipantResult`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import metrics

#: Convergence curve (paper Fig. 2): trailing window and sampling stride, in ticks.
CURVE_WINDOW = 500
CURVE_STRIDE = 50
#: GVF-against-signal excerpt kept for the figure: this many ticks of this many signals.
TRACE_STEPS = 400
TRACE_SIGNALS = 4


@dataclass(slots=True)
class StreamRecord:
    """Everything the evaluation keeps of one participant's pass through the pipeline."""

    participant: str
    seed: int
    labels: NDArray[np.int64]  # [T], -1 = unlabeled
    states: NDArray[np.float64]  # [T, n_signals], normalized — the GVF cumulants
    predictions: NDArray[np.float64]  # [T, n_gvfs], (1−γ)V, group-major over the signals
    gammas: NDArray[np.float64]  # [n_gvfs]
    signal_names: tuple[str, ...]
    n_terrains: int
    decisions: dict[str, NDArray[np.int64]]  # int8 net, during the stream (prequential)
    decisions_fp32: dict[str, NDArray[np.int64]]  # float net, same ticks
    final_decisions: dict[str, NDArray[np.int64]]  # final int8 net over the whole recording


@dataclass(slots=True)
class NetScores:
    """One net's scores on one participant. Per-terrain lists follow the config's terrain order."""

    prequential_accuracy: float
    final_accuracy: float
    per_terrain: list[float]  # end-of-training, as Table 1
    per_terrain_prequential: list[float]
    confusion: list[list[int]]  # end-of-training, [true][predicted]
    confusion_prequential: list[list[int]]
    int8_agreement: float  # int8 vs float decisions during the stream
    curve: list[float]  # prequential trailing-window accuracy at ParticipantResult.curve_steps


@dataclass(slots=True)
class GVFTrace:
    """An excerpt of actual signal, prediction and true return (all normalized units) for the figure."""

    start: int
    signals: list[str]
    actual: list[list[float]]
    prediction: list[list[float]]
    true_return: list[list[float]]


@dataclass(slots=True)
class ParticipantResult:
    """The scores of one participant and seed; round-trips through JSON (no pickle)."""

    participant: str
    seed: int
    n_steps: int
    n_labeled: int
    curve_steps: list[int]
    nets: dict[str, NetScores]
    gvf_names: list[str]
    gvf_nrmse: list[float]
    trace: GVFTrace | None = None
    persistence_nrmse: list[float] = field(default_factory=list)  # the same error for "V = Z_t now"
    extra: dict[str, Any] = field(default_factory=dict)
    # label-only rows on the same ticks (protocols.prequential_baselines): name → accuracy, balanced, …
    baselines: dict[str, dict[str, Any]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict[str, Any]) -> ParticipantResult:
        nets = {k: NetScores(**{f: _nan(v) for f, v in n.items()}) for k, n in d["nets"].items()}
        trace = GVFTrace(**d["trace"]) if d.get("trace") else None
        return ParticipantResult(
            participant=str(d["participant"]),
            seed=int(d["seed"]),
            n_steps=int(d["n_steps"]),
            n_labeled=int(d["n_labeled"]),
            curve_steps=list(d["curve_steps"]),
            nets=nets,
            gvf_names=list(d["gvf_names"]),
            gvf_nrmse=_nan(d["gvf_nrmse"]),
            trace=trace,
            persistence_nrmse=_nan(d.get("persistence_nrmse", [])),
            extra=dict(d.get("extra", {})),
            baselines={b: {k: _nan(v) for k, v in e.items()} for b, e in d.get("baselines", {}).items()},
        )


def _nan(v: Any) -> Any:
    """JSON null back to NaN (report files hold null where a value is undefined)."""
    if v is None:
        return math.nan
    if isinstance(v, list):
        return [_nan(x) for x in v]
    return v


def gvf_names(signal_names: tuple[str, ...], gammas: NDArray[np.float64]) -> list[str]:
    """GVF i's name: its signal, suffixed with γ when several groups predict the same signal."""
    n = len(signal_names)
    if gammas.size == n:
        return list(signal_names)
    return [f"{signal_names[i % n]}@γ={gammas[i]:g}" for i in range(gammas.size)]


def _floats(a: NDArray[np.float64]) -> list[float]:
    return [float(x) for x in a]


def _trace(rec: StreamRecord) -> GVFTrace | None:
    """The last TRACE_STEPS scored ticks of the first group's GVFs on the first few signals."""
    n_s = rec.states.shape[1]
    gamma = float(rec.gammas[0])
    span = metrics.scored_span(rec.states.shape[0], gamma)
    if span < 2:
        return None
    start = max(span - TRACE_STEPS, 0)
    cols = list(range(min(TRACE_SIGNALS, n_s)))
    ret = (1.0 - gamma) * metrics.discounted_return(rec.states[:, cols], gamma)
    return GVFTrace(
        start=start,
        signals=[rec.signal_names[c] for c in cols],
        actual=[_floats(rec.states[start:span, c]) for c in cols],
        prediction=[_floats(rec.predictions[start:span, c]) for c in cols],
        true_return=[_floats(ret[start:span, j]) for j in range(len(cols))],
    )


def score_stream(rec: StreamRecord) -> ParticipantResult:
    """Every metric of :mod:`.metrics` for one participant's stream."""
    n_gvfs = rec.predictions.shape[1]
    cumulants = rec.states[:, np.arange(n_gvfs) % rec.states.shape[1]]
    nrmse = metrics.gvf_nrmse(rec.predictions, cumulants, rec.gammas)
    # a baseline with no learning: predict each return by its signal's value now
    persistence = metrics.gvf_nrmse(cumulants, cumulants, rec.gammas)
    y, k = rec.labels, rec.n_terrains
    steps = np.arange(0)
    nets: dict[str, NetScores] = {}
    for name, live in rec.decisions.items():
        final = rec.final_decisions[name]
        steps, curve = metrics.convergence_curve(live, y, CURVE_WINDOW, CURVE_STRIDE)
        nets[name] = NetScores(
            prequential_accuracy=metrics.accuracy(live, y),
            final_accuracy=metrics.accuracy(final, y),
            per_terrain=_floats(metrics.per_class_accuracy(final, y, k)),
            per_terrain_prequential=_floats(metrics.per_class_accuracy(live, y, k)),
            confusion=metrics.confusion_matrix(final, y, k).tolist(),
            confusion_prequential=metrics.confusion_matrix(live, y, k).tolist(),
            int8_agreement=metrics.agreement(live, rec.decisions_fp32[name]),
            curve=_floats(curve),
        )
    return ParticipantResult(
        participant=rec.participant,
        seed=rec.seed,
        n_steps=int(y.size),
        n_labeled=int(np.count_nonzero(y != metrics.UNLABELED)),
        curve_steps=[int(s) for s in steps],
        nets=nets,
        gvf_names=gvf_names(rec.signal_names, rec.gammas),
        gvf_nrmse=_floats(nrmse),
        trace=_trace(rec),
        persistence_nrmse=_floats(persistence),
    )
