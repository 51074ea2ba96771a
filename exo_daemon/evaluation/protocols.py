"""Held-out evaluation protocols (docs/results/README.md, "What an accuracy means here").

Every score here is on ticks whose labels the scored model never learned from:

- ``split``: per participant, the policy learns test-then-train on the first 2/3 of each terrain's
  segments (a terrain with one segment: its first 2/3); on every other tick it decides with no label and
  does not learn. Scored on those ticks. The GVFs learn on every tick (they need no labels).
- ``lopo``: per participant, :mod:`exo_daemon.training` trains on all the others; the model then decides
  the participant's whole recording with no labels (``heldout``), and, started again from the same
  model, the deployed net runs it test-then-train (``adapted``).
- ``frozen``: every participant decided by one given model, with no labels.

A model's GVFs start fresh on every wearer and learn without labels (:mod:`exo_daemon.training`), so
the label-free stages of each recording (:class:`SensedRecording`) are computed once, from that
starting state, and every fold, net and seed decides from the same arrays.

Beside the nets, on the same ticks and the same training data: the majority class, the field's
standard (windowed time-domain features over 300 ms and shrinkage LDA, scikit-learn), and the same LDA
on the deployed net's own windows (``lda_net_windows``, a stronger linear reference). Each net's int8
votes are scored raw and after the daemon's confidence gate (:func:`.gating.gate_modes`), each with
its figures at the terrain changes, in seconds and in foot contacts (:mod:`.transitions`).

The no-GVF row (:data:`NO_GVF`, docs/method.md §12): under ``lopo`` and ``split``, the deployed net
(its whole ensemble) trained and decided again with its GVF prediction inputs zeroed, under the same
training (seeds, epochs, windows, virtual wearers, replay): what the predictions add. ``frozen`` has
only the model, whose nets were trained with their predictions, so it has no such row
(:data:`NO_GVF_ABSENT`).

Under ``prequential`` (the paper's protocol, :mod:`.runner`) the label-only rows are causal too: the
majority of the labels given so far and the label 1 s earlier (:func:`prequential_baselines`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config
from exo_daemon.config.schema import TrainingConfig
from exo_daemon.decision.decider import safe_mode_index
from exo_daemon.features.window import window_features
from exo_daemon.model import Model, apply_model, start_arrays
from exo_daemon.pipeline import Pipeline, Sensed
from exo_daemon.training import SensedRecording, train

from . import metrics
from .gating import gate_modes
from .sources import TickSource, stream_labels
from .transitions import STEADY_STATE_S, recording_contacts, stepless_indices, transition_metrics

LDA_WINDOW = 10  # ticks: ~300 ms at 33 Hz, the standard analysis window
IntArray = NDArray[np.int64]
NO_GVF = "no_gvf"  # the row of the deployed net without its GVF inputs
NO_GVF_ABSENT = {
    "frozen": "No no-GVF row: `frozen` has only the model, whose nets were trained with their GVF "
    "inputs; `lopo` and `split` train the deployed net again without them."
}


def split_mask(labels: IntArray, fraction: float = 2 / 3) -> NDArray[np.bool_]:
    """True on the ticks the policy may learn from: the first ``fraction`` of each terrain's segments.

    A segment is a maximal run of one label. A terrain with k ≥ 2 segments gives its first
    ``max(1, round(fraction·k))`` (at most k − 1) to learning; a terrain with one segment gives the first
    ``fraction`` of its ticks. Every terrain so appears on both sides. Unlabelled ticks are never learned.
    """
    y = np.asarray(labels)
    learn = np.zeros(y.size, dtype=bool)
    starts, ends = metrics.segments(y)
    for c in np.unique(y[y >= 0]):
        segs = [(s, e) for s, e in zip(starts, ends, strict=True) if y[s] == c]
        if len(segs) == 1:
            s, e = segs[0]
            learn[s : s + max(1, round(fraction * (e - s)))] = True
            continue
        k = min(max(1, round(fraction * len(segs))), len(segs) - 1)
        for s, e in segs[:k]:
            learn[s:e] = True
    return learn


def scores(
    pred: IntArray, labels: IntArray, n_terrains: int, mask: NDArray[np.bool_] | None = None,
    rate_hz: float | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Accuracy, balanced accuracy and per-terrain recall of ``pred`` on the (masked) labelled ticks.

    With ``rate_hz``, also the accuracy on the steady-state ticks (at least :data:`STEADY_STATE_S` from
    every label change, :func:`.metrics.steady_state_mask` of the whole label stream) and on the rest,
    the transition ticks; the accuracy is their tick-weighted mean.
    """
    y = labels if mask is None else np.where(mask, labels, metrics.UNLABELED)
    out: dict[str, Any] = {
        "accuracy": metrics.accuracy(pred, y),
        "balanced_accuracy": metrics.balanced_accuracy(pred, y, n_terrains),
        "per_terrain": [float(v) for v in metrics.per_class_recall(pred, y, n_terrains)],
    }
    if rate_hz is not None:
        steady = metrics.steady_state_mask(labels, round(STEADY_STATE_S * rate_hz))
        out["steady_state_accuracy"] = metrics.accuracy(pred, np.where(steady, y, metrics.UNLABELED))
        out["transition_accuracy"] = metrics.accuracy(pred, np.where(steady, metrics.UNLABELED, y))
    return out


def gate_scores(
    probs: NDArray[np.float32], labels: IntArray, config: Config, mask: NDArray[np.bool_] | None = None,
    contacts: NDArray[np.bool_] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The confidence gate run over ``probs`` on a virtual clock: accuracy, latency, false switches, and
    the change figures (:func:`.transitions.transition_metrics`, ``contacts`` per tick or None)."""
    rate = config.loop.rate_hz
    modes = gate_modes(probs, rate, config.decision, safe_mode_index(config))
    y = labels if mask is None else np.where(mask, labels, metrics.UNLABELED)
    return {
        "accuracy": metrics.accuracy(modes, y),
        "balanced_accuracy": metrics.balanced_accuracy(modes, y, len(config.terrains)),
        "transition_latency_s_median": metrics.median_transition_latency_s(modes, y, rate),
        "transitions_reached": metrics.transitions_reached(modes, y),
        "false_switches_per_min": metrics.false_switches_per_min(modes, y, rate),
        "transitions": changes_of(modes, labels, config, contacts, mask),
    }


def changes_of(
    modes: IntArray, labels: IntArray, config: Config, contacts: NDArray[np.bool_] | None,
    mask: NDArray[np.bool_] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """:func:`.transitions.transition_metrics` of ``modes`` under ``config``'s rate and terrains."""
    stepless = stepless_indices(config.terrains)
    return transition_metrics(modes, labels, config.loop.rate_hz, contacts, stepless, mask)


def lda_votes(
    train_states: Sequence[NDArray[np.float64]],
    train_labels: Sequence[IntArray],
    test_states: NDArray[np.float64],
    windows: Sequence[int] = (LDA_WINDOW,),
) -> IntArray:
    """The field's standard: causal windowed features (300 ms), shrinkage LDA (``solver="lsqr"``).

    ``windows`` other than the standard's one gives LDA the deployed net's own inputs (a stronger row).
    """
    from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

    def feats(s: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.concatenate([window_features(s, w) for w in windows], axis=1)

    x = np.concatenate([feats(s) for s in train_states])
    y = np.concatenate(list(train_labels))
    keep = y >= 0
    if np.unique(y[keep]).size < 2:  # one class learned: LDA is undefined, it can only say that class
        return majority_votes([y], len(test_states))
    lda = LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto").fit(x[keep], y[keep])
    return np.asarray(lda.predict(feats(test_states)), dtype=np.int64)


def majority_votes(train_labels: Sequence[IntArray], n: int) -> IntArray:
    y = np.concatenate(list(train_labels))
    return np.full(n, int(np.bincount(y[y >= 0]).argmax()), dtype=np.int64)


def running_majority_votes(labels: IntArray, n_terrains: int) -> IntArray:
    """The prequential majority: at tick t, the most frequent label among the labelled ticks before t.

    What :func:`majority_votes` trained on the stream so far says (ties to the lower terrain index);
    :data:`.metrics.NO_DECISION` until a first label has been seen.
    """
    y = np.asarray(labels, dtype=np.int64)
    seen = np.zeros((y.size + 1, n_terrains), dtype=np.int64)
    ok = np.flatnonzero(y >= 0)
    seen[ok + 1, y[ok]] = 1
    counts = np.cumsum(seen, axis=0)[:-1]  # row t: the labels of ticks 0..t-1
    votes = counts.argmax(axis=1).astype(np.int64)
    votes[counts.sum(axis=1) == 0] = metrics.NO_DECISION
    return votes


def persistence_votes(labels: IntArray, lag: int) -> IntArray:
    """The label ``lag`` ticks earlier; :data:`.metrics.NO_DECISION` where that tick does not exist or
    is unlabelled."""
    if lag < 1:
        raise ValueError(f"lag must be >= 1 tick; got {lag}")
    y = np.asarray(labels, dtype=np.int64)
    votes = np.full(y.size, metrics.NO_DECISION, dtype=np.int64)
    votes[lag:] = np.where(y[:-lag] >= 0, y[:-lag], metrics.NO_DECISION)
    return votes


def prequential_baselines(labels: IntArray, n_terrains: int, rate_hz: float) -> dict[str, Any]:
    """Label-only rows beside a prequential accuracy, on the same ticks (every labelled one).

    ``majority``: :func:`running_majority_votes`; ``persistence_1s``: the label 1 s earlier
    (``round(rate_hz)`` ticks, :func:`persistence_votes`). Neither reads a sensor.
    """
    return {
        "majority": scores(running_majority_votes(labels, n_terrains), labels, n_terrains),
        "persistence_1s": scores(persistence_votes(labels, round(rate_hz)), labels, n_terrains),
    }


def frozen_decisions(
    pipe: Pipeline, rec: SensedRecording
) -> tuple[dict[str, NDArray[np.float32]], dict[str, IntArray]]:
    """Every net's int8 probabilities and float votes on a sensed recording (no learning)."""
    probs: dict[str, NDArray[np.float32]] = {}
    fp32: dict[str, IntArray] = {}
    for name in pipe.nets:
        probs[name], floats = pipe.batch_probs(name, rec.inputs, fp32=True)
        assert floats is not None
        fp32[name] = floats.argmax(axis=1).astype(np.int64)
    return probs, fp32


def prequential_probs(
    pipe: Pipeline, ticks: TickSource, learn: NDArray[np.bool_] | None = None
) -> dict[str, NDArray[np.float32]]:
    """Stream test-then-train (labels only where ``learn``); every net's int8 probabilities per tick."""
    n_t = ticks.steps
    out = {n: np.zeros((n_t, len(pipe.config.terrains)), dtype=np.float32) for n in pipe.nets}
    pipe.start_recording()
    for t, (sample_set, label) in enumerate(ticks):
        give = label if (learn is None or learn[t]) else None
        res = pipe.step(sample_set, give)
        for n, p in res.net_probs.items():
            out[n][t] = p
    return out


def net_entry(
    probs: NDArray[np.float32],
    labels: IntArray,
    config: Config,
    mask: NDArray[np.bool_] | None = None,
    fp32: IntArray | None = None,
    contacts: NDArray[np.bool_] | None = None,
) -> dict[str, Any]:
    """One net's held-out scores: its raw int8 votes and its gate, each with the change figures."""
    votes = probs.argmax(axis=1).astype(np.int64)
    entry: dict[str, Any] = {
        "heldout": scores(votes, labels, len(config.terrains), mask, config.loop.rate_hz),
        "gate": gate_scores(probs, labels, config, mask, contacts),
    }
    entry["heldout"]["transitions"] = changes_of(votes, labels, config, contacts, mask)
    if fp32 is not None:
        keep = (labels >= 0) if mask is None else (mask & (labels >= 0))
        entry["int8_agreement"] = metrics.agreement(votes[keep], fp32[keep])
    return entry


def without_gvfs(rec: SensedRecording) -> SensedRecording:
    """``rec`` with its GVF predictions zeroed: what the no-GVF row trains on and decides from."""
    return dataclasses.replace(rec, predictions=np.zeros_like(rec.predictions))


def no_gvf_lopo(
    config: Config, test: SensedRecording, train_recs: Sequence[SensedRecording], seed: int,
    opts: TrainingConfig,
) -> tuple[NDArray[np.float32], IntArray]:  # fmt: skip
    """The no-GVF row of a lopo fold: the deployed net's int8 probabilities and float votes on ``test``,
    trained as in :func:`run_lopo` (same seed and options) with every prediction input zeroed."""
    pipe = Pipeline(config)  # the deployed net's ensemble alone
    train(config, [without_gvfs(r) for r in train_recs], pipe, opts, seed)
    probs, fp32 = frozen_decisions(pipe, without_gvfs(test))
    return probs[pipe.deployed], fp32[pipe.deployed]


def no_gvf_prequential(config: Config, ticks: TickSource, learn: NDArray[np.bool_]) -> NDArray[np.float32]:
    """The no-GVF row of :func:`run_split`: the deployed net streamed test-then-train as in
    :func:`prequential_probs` (labels only where ``learn``), its prediction inputs zeroed on every tick
    (the GVFs do not learn: nothing reads them)."""
    pipe = Pipeline(config)
    net = pipe.deployed
    out = np.zeros((ticks.steps, len(config.terrains)), dtype=np.float32)
    pipe.start_recording()
    for t, (sample_set, label) in enumerate(ticks):
        s = pipe.sense(sample_set)
        bare = Sensed(s.state, np.zeros_like(s.predictions), s.windowed)
        out[t] = pipe.probs(bare)[net]
        if label is not None and learn[t]:
            pipe.observe(net, bare.inputs, label)
    return out


def run_lopo(
    config: Config,
    test: SensedRecording,
    train_recs: Sequence[SensedRecording],
    nets: Sequence[str],
    seed: int,
    opts: TrainingConfig,
    adapted: TickSource | None = None,
    baselines: bool = True,
    no_gvf: bool = True,
) -> dict[str, Any]:
    """One lopo fold: train on ``train_recs``, decide ``test`` held out; ``adapted``: the test recording's
    ticks, run test-then-train by the deployed net from the trained model. ``baselines``: also the
    majority and LDA rows (they do not depend on ``seed``); ``no_gvf``: also the :data:`NO_GVF` row
    (:func:`no_gvf_lopo`). ``timing_s`` holds each part's seconds."""
    clock = time.perf_counter
    timing: dict[str, float] = {}
    t0 = clock()
    pipe = Pipeline(config, nets=tuple(nets))
    train(config, train_recs, pipe, opts, seed)
    timing["train"] = clock() - t0
    t0 = clock()
    y, k, rate = test.labels, len(config.terrains), config.loop.rate_hz
    probs, fp32 = frozen_decisions(pipe, test)
    contacts = recording_contacts(config, test.states)
    out: dict[str, Any] = {
        "participant": test.participant,
        "seed": seed,
        "protocol": "lopo",
        "n_steps": int(y.size),
        "n_contacts": None if contacts is None else int(contacts.sum()),
    }
    out["nets"] = {n: net_entry(probs[n], y, config, fp32=fp32[n], contacts=contacts) for n in nets}
    timing["decide"] = clock() - t0
    t0 = clock()
    if no_gvf:
        p, f = no_gvf_lopo(config, test, train_recs, seed, opts)
        out["nets"][NO_GVF] = net_entry(p, y, config, fp32=f, contacts=contacts)
        timing["no_gvf"] = clock() - t0
    t0 = clock()
    if adapted is not None:  # the deployed net only: a test-then-train pass per net would triple the time
        again = Pipeline(config, nets=(pipe.deployed,))
        again.start_from(start_arrays(pipe.state_arrays()))
        live = prequential_probs(again, adapted)[pipe.deployed]
        entry = out["nets"][pipe.deployed]
        votes = live.argmax(axis=1).astype(np.int64)
        entry["adapted"] = scores(votes, y, k, rate_hz=rate)
        entry["adapted"]["transitions"] = changes_of(votes, y, config, contacts)
        entry["adapted_gate"] = gate_scores(live, y, config, contacts=contacts)
        timing["adapted"] = clock() - t0
    t0 = clock()
    if baselines:
        train_states = [r.states for r in train_recs]
        train_labels = [r.labels for r in train_recs]
        out["baselines"] = {
            "majority": scores(majority_votes(train_labels, y.size), y, k, rate_hz=rate),
            "lda": scores(lda_votes(train_states, train_labels, test.states), y, k, rate_hz=rate),
            "lda_net_windows": scores(
                lda_votes(train_states, train_labels, test.states, config.policy.windows), y, k, rate_hz=rate
            ),
        }
        timing["baselines"] = clock() - t0
    out["timing_s"] = {key: round(v, 1) for key, v in timing.items()}
    return out


def run_split(
    config: Config, ticks: TickSource, nets: Sequence[str], seed: int, no_gvf: bool = True
) -> dict[str, Any]:
    """One participant under ``split``: untrained nets learn on the learn ticks, scored on the rest;
    ``no_gvf``: also the :data:`NO_GVF` row (:func:`no_gvf_prequential`)."""
    pipe = Pipeline(config, nets=tuple(nets))
    labels = stream_labels(ticks)
    learn = split_mask(labels)
    test_mask = ~learn
    probs = prequential_probs(pipe, ticks, learn)
    k, rate = len(config.terrains), config.loop.rate_hz
    rec = _states(config, ticks)
    contacts = recording_contacts(config, rec)
    out: dict[str, Any] = {
        "participant": ticks.participant,
        "seed": seed,
        "protocol": "split",
        "n_steps": int(labels.size),
        "n_contacts": None if contacts is None else int(contacts.sum()),
    }
    out["nets"] = {n: net_entry(probs[n], labels, config, test_mask, contacts=contacts) for n in nets}
    if no_gvf:
        bare = no_gvf_prequential(config, ticks, learn)
        out["nets"][NO_GVF] = net_entry(bare, labels, config, test_mask, contacts=contacts)
    train_lab = np.where(learn, labels, -1)
    out["baselines"] = {
        "majority": scores(majority_votes([train_lab], labels.size), labels, k, test_mask, rate),
        "lda": scores(lda_votes([rec], [train_lab], rec), labels, k, test_mask, rate),
        "lda_net_windows": scores(
            lda_votes([rec], [train_lab], rec, config.policy.windows), labels, k, test_mask, rate
        ),
    }
    out["learn_ticks"] = int(learn.sum())
    return out


def _states(config: Config, ticks: TickSource) -> NDArray[np.float64]:
    """The normalized states of a recording (the Normalizer alone: what the LDA baseline sees)."""
    from exo_daemon.state import Normalizer

    norm = Normalizer(config.montage)
    return np.array([norm(s.values) for s, _ in ticks])


def run_frozen(config: Config, model: Model, rec: SensedRecording, nets: Sequence[str]) -> dict[str, Any]:
    """One participant's sensed recording decided by ``model`` with no labels."""
    pipe = Pipeline(config, nets=tuple(nets))
    apply_model(pipe, model)
    probs, fp32 = frozen_decisions(pipe, rec)
    contacts = recording_contacts(config, rec.states)
    out: dict[str, Any] = {
        "participant": rec.participant,
        "seed": 0,
        "protocol": "frozen",
        "n_steps": int(rec.labels.size),
        "n_contacts": None if contacts is None else int(contacts.sum()),
    }
    out["nets"] = {n: net_entry(probs[n], rec.labels, config, fp32=fp32[n], contacts=contacts) for n in nets}
    out["baselines"] = {}
    return out
