"""Choosing the terrain gate's parameters on development folds (docs/results/selection.md, "Gate").

The gate runs on the deployed net's per-tick probabilities, so a development fold is trained once and
its stream recorded (:func:`record_fold`: the int8 probabilities, the labels and the causal foot
contacts); every candidate gate is then replayed on the recorded streams (:func:`.gating.gate_modes`,
the daemon's own gate) and scored by :func:`score_candidate` (accuracy at the changes,
:func:`.transitions.transition_metrics`'s false switches and changes decided by the second contact).
:func:`choose` applies the rule written in docs/results/selection.md before the first result.

    python -m exo_daemon.evaluation.gate_sweep record --dataset hugadb --test 02 --train 01,03,04 --out F.npz
    python -m exo_daemon.evaluation.gate_sweep sweep F.npz [G.npz ...]
    python -m exo_daemon.evaluation.gate_sweep smoothing F.npz [G.npz ...]   # "Smoothing the votes"
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config, DecisionConfig, packaged_config
from exo_daemon.decision.decider import safe_mode_index

from . import metrics
from .gating import gate_modes
from .transitions import STEADY_STATE_S, recording_contacts, stepless_indices, transition_metrics

#: The gate the choice starts from (the packaged gate before contact timing), row 0 of every sweep.
REFERENCE = DecisionConfig(
    confidence_threshold=0.6, switch_ticks=5, min_dwell_s=0.5, at_contact=False, stepless_at_once=False
)
#: The candidate grid: every combination is tried and reported (the :data:`CONTACT_KEYS` with contact
#: timing only, where they act).
GRID: dict[str, tuple[Any, ...]] = {
    "confidence_threshold": (0.5, 0.6, 0.7, 0.8),
    "switch_ticks": (3, 5, 7, 9),
    "min_dwell_s": (0.5, 1.0, 1.5),
    "at_contact": (False, True),
    "contact_wait_s": (0.5, 1.0),
    "stepless_at_once": (False, True),
}
#: Keys that act only with contact timing.
CONTACT_KEYS = ("contact_wait_s", "stepless_at_once")
#: The rule's tolerance on transitional accuracy (below the reference's, mean over the folds).
TRANSITION_TOLERANCE = 0.01


def record_fold(
    dataset: str, data: str, test: str, train_pids: Sequence[str], montage: str = "full", seed: int = 0
) -> dict[str, NDArray[Any]]:
    """Train the deployed net on ``train_pids`` and decide ``test`` held out: its stream of int8
    probabilities ``[T, K]``, labels ``[T]`` and foot contacts ``[T]`` (all False without a detector)."""
    from exo_daemon.pipeline import Pipeline
    from exo_daemon.training import sense_participant, train

    from . import sources
    from .protocols import frozen_decisions
    from .runner import with_seed

    config = _config(dataset, montage)

    def sensed(pid: str) -> Any:
        ticks = sources.open_participant(dataset, data, pid, config, None, montage)
        return sense_participant(config, ticks, ticks.participant, ticks.steps)

    run_config = with_seed(config, seed, prototypes=False)
    pipe = Pipeline(run_config, nets=(run_config.policy.net,))
    train(run_config, [sensed(p) for p in train_pids], pipe, run_config.training, seed)
    rec = sensed(test)
    probs, _ = frozen_decisions(pipe, rec)
    return fold_stream(config, dataset, montage, rec.states, rec.labels, probs[pipe.deployed])


def fold_stream(
    config: Config, dataset: str, montage: str, states: NDArray[Any], labels: NDArray[Any],
    probs: NDArray[np.float32],
) -> dict[str, NDArray[Any]]:  # fmt: skip
    """A held-out recording's stream as the sweeps replay it: the int8 probabilities, the labels and
    the causal foot contacts of its normalized ``states`` (all False without a detector)."""
    contacts = recording_contacts(config, states)
    return {
        "probs": probs,
        "labels": np.asarray(labels, dtype=np.int64),
        "contacts": np.zeros(len(labels), dtype=bool) if contacts is None else contacts,
        "has_contacts": np.array(contacts is not None),
        "rate_hz": np.array(config.loop.rate_hz),
        "dataset": np.array(dataset),
        "montage": np.array(montage),
    }


def _config(dataset: str, montage: str) -> Config:
    return packaged_config(f"hugadb_{montage}" if dataset == "hugadb" else "default")


def score_candidate(
    stream: Mapping[str, NDArray[Any]], decision: DecisionConfig, terrains: Sequence[str], safe_mode: int
) -> dict[str, float]:
    """One candidate gate on one recorded stream: accuracy (all, steady state, transitional), the
    false switches per minute in steady state and near changes, and the share decided by the 2nd contact."""
    rate = float(stream["rate_hz"])
    labels = np.asarray(stream["labels"], dtype=np.int64)
    contacts = np.asarray(stream["contacts"], dtype=bool) if bool(stream["has_contacts"]) else None
    stepless = stepless_indices(tuple(terrains))
    modes = gate_modes(stream["probs"], rate, decision, safe_mode, contacts, stepless)
    steady = metrics.steady_state_mask(labels, round(STEADY_STATE_S * rate))
    ch = transition_metrics(modes, labels, rate, contacts, stepless)
    return {
        "accuracy": metrics.accuracy(modes, labels),
        "steady_state_accuracy": metrics.accuracy(modes, np.where(steady, labels, metrics.UNLABELED)),
        "transition_accuracy": metrics.accuracy(modes, np.where(steady, metrics.UNLABELED, labels)),
        "false_switches_per_min_steady": ch["false_switches_per_min_steady"],
        "false_switches_per_min_transition": ch["false_switches_per_min_transition"],
        "by_second_contact": ch["by_second_contact"],
        "n_changes": float(ch["n_changes"]),
        "latency_s_median": ch["latency_s_median"],
    }


#: The vote smoothings of selection.md, "Smoothing the votes before the gate" (EMA time constants, s).
SMOOTHINGS: tuple[str, ...] = ("none", "ema:0.1", "ema:0.2", "ema:0.35", "step")
SMOOTHING_GRID: dict[str, tuple[Any, ...]] = {
    "confidence_threshold": (0.5, 0.6, 0.7),
    "switch_ticks": (1, 3, 5),
    "min_dwell_s": (0.5, 1.0),
}
STEP_MAX_S = 1.0  # the "step" smoothing's mean covers at most this much


def smoothed(stream: Mapping[str, NDArray[Any]], kind: str) -> NDArray[np.float64]:
    """The stream's probabilities smoothed: ``ema:TAU`` (p̄ ← p̄ + a(p − p̄), a = 1 − e^(−1/(rate·τ))),
    ``step`` (the mean since the last foot contact, at most :data:`STEP_MAX_S`; unchanged without
    contacts) or ``none``."""
    p = np.asarray(stream["probs"], dtype=np.float64)
    rate = float(stream["rate_hz"])
    out = p.copy()
    if kind.startswith("ema:"):
        a = 1.0 - math.exp(-1.0 / (rate * float(kind[4:])))
        for i in range(1, p.shape[0]):
            out[i] = out[i - 1] + a * (p[i] - out[i - 1])
    elif kind == "step" and bool(stream["has_contacts"]):
        cum = np.concatenate([np.zeros((1, p.shape[1])), np.cumsum(p, axis=0)])
        n, start, contacts = round(STEP_MAX_S * rate), 0, np.asarray(stream["contacts"], dtype=bool)
        for i in range(p.shape[0]):
            lo = max(start, i - n + 1)
            out[i] = (cum[i + 1] - cum[lo]) / (i + 1 - lo)
            if contacts[i]:
                start = i  # the next step's mean starts at this contact
    elif kind not in ("none", "step"):
        raise ValueError(f"unknown smoothing {kind!r}; known: {', '.join(SMOOTHINGS)}")
    return out


def smoothing_sweep(streams: Mapping[str, Mapping[str, NDArray[Any]]]) -> list[dict[str, Any]]:
    """Every :data:`SMOOTHINGS` × :data:`SMOOTHING_GRID` candidate over the packaged gate, per fold and
    as means; row 0 the packaged gate on unsmoothed votes (the reference)."""
    rows = []
    for kind in SMOOTHINGS:
        smooth = {name: {**s, "probs": smoothed(s, kind)} for name, s in streams.items()}
        for cand in candidates(packaged_config("default").decision, SMOOTHING_GRID):
            per = {}
            for name, s in smooth.items():
                config = _config(str(s["dataset"]), str(s["montage"]))
                safe = safe_mode_index(config)
                per[name] = score_candidate(s, dataclasses.replace(config.decision, **{
                    k: getattr(cand, k) for k in SMOOTHING_GRID}), config.terrains, safe)  # fmt: skip
            mean = {k: float(np.nanmean([p[k] for p in per.values()])) for k in next(iter(per.values()))}
            params = {"smoothing": kind, **{k: getattr(cand, k) for k in SMOOTHING_GRID}}
            rows.append({"params": params, "folds": per, "mean": mean})
    packaged = packaged_config("default").decision
    ref = next(i for i, r in enumerate(rows) if r["params"] == {"smoothing": "none", **{
        k: getattr(packaged, k) for k in SMOOTHING_GRID}})  # fmt: skip
    return [rows[ref], *rows[:ref], *rows[ref + 1 :]]


def candidates(base: DecisionConfig, grid: Mapping[str, Sequence[Any]] = GRID) -> list[DecisionConfig]:
    """Every combination of ``grid`` over ``base`` (the manual keys stay ``base``'s); without contact
    timing, the :data:`CONTACT_KEYS` take their first value only (they do not act)."""
    keys = list(grid)
    out = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        cand = dataclasses.replace(base, **dict(zip(keys, combo, strict=True)))
        idle = [k for k in CONTACT_KEYS if k in grid and getattr(cand, k) != grid[k][0]]
        if not cand.at_contact and idle:
            continue
        out.append(cand)
    return out


def sweep(
    streams: Mapping[str, Mapping[str, NDArray[Any]]], base: DecisionConfig, grid: Mapping[str, Sequence[Any]]
) -> list[dict[str, Any]]:
    """Each candidate's scores per fold and its means over the folds (``base``, the reference, first)."""
    rows = []
    for cand in [base, *candidates(base, grid)]:
        per = {}
        for name, s in streams.items():
            config = _config(str(s["dataset"]), str(s["montage"]))
            safe = safe_mode_index(config)
            per[name] = score_candidate(s, cand, config.terrains, safe)
        mean = {k: float(np.nanmean([p[k] for p in per.values()])) for k in next(iter(per.values()))}
        rows.append({"params": {k: getattr(cand, k) for k in grid}, "folds": per, "mean": mean})
    return rows


def choose(rows: Sequence[dict[str, Any]], contact_only: bool = False) -> int:
    """The rule (docs/results/selection.md, "Gate"), on the means over the development folds: among the
    candidates whose share decided by the 2nd contact is not below the current gate's (row 0) and whose
    transitional accuracy is at most :data:`TRANSITION_TOLERANCE` below it, the fewest steady-state false
    switches per minute; ties: the higher transitional accuracy, then the earlier candidate.
    ``contact_only``: among the candidates that switch at a foot contact (the deployed choice)."""
    ref = rows[0]["mean"]
    best, key = 0, (math.inf, 0.0)
    for i, row in enumerate(rows):
        m = row["mean"]
        if contact_only and not row["params"].get("at_contact", False):
            continue
        if m["by_second_contact"] < ref["by_second_contact"] - 1e-12:
            continue
        if m["transition_accuracy"] < ref["transition_accuracy"] - TRANSITION_TOLERANCE:
            continue
        k = (m["false_switches_per_min_steady"], -m["transition_accuracy"])
        if k < key:
            best, key = i, k
    return best


def _load(path: str) -> dict[str, NDArray[Any]]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m exo_daemon.evaluation.gate_sweep", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record", help="train one development fold and record its stream")
    r.add_argument("--dataset", required=True, choices=("synthetic", "hugadb"))
    r.add_argument("--data", default="", help="the HuGaDB folder")
    r.add_argument("--montage", default="full")
    r.add_argument("--test", required=True)
    r.add_argument("--train", required=True, help="comma-separated training participants")
    r.add_argument("--out", required=True)
    m = sub.add_parser("smoothing", help="replay the packaged gate on smoothed votes (SMOOTHINGS)")
    m.add_argument("streams", nargs="+")
    m.add_argument("--markdown", metavar="PATH", help="also write the table of every row here")
    s = sub.add_parser("sweep", help="replay every candidate gate on recorded streams")
    s.add_argument("streams", nargs="+")
    s.add_argument("--json", metavar="PATH", help="also write every row here")
    s.add_argument("--markdown", metavar="PATH", help="also write the table of every row here")
    args = p.parse_args(argv)
    if args.cmd == "record":
        t0 = time.monotonic()
        got = record_fold(args.dataset, args.data, args.test, args.train.split(","), args.montage)
        np.savez_compressed(args.out, **got)  # type: ignore[arg-type]
        print(f"{args.out}: {got['labels'].size} ticks in {time.monotonic() - t0:.0f} s")
        return 0
    streams = {Path(f).stem: _load(f) for f in args.streams}
    if args.cmd == "smoothing":
        rows = smoothing_sweep(streams)
        best = choose(rows)
        for i, row in enumerate(rows):
            print(_line(i, row, best, best))
        if args.markdown:
            Path(args.markdown).write_text("\n".join(markdown_table(rows, best)) + "\n", encoding="utf-8")
        return 0
    rows = sweep(streams, REFERENCE, GRID)
    best, anyhow = choose(rows, contact_only=True), choose(rows)
    for i, row in enumerate(rows):
        print(_line(i, row, best, anyhow))
    if args.json:
        text = json.dumps(
            {"rows": rows, "chosen": best, "chosen_any_timing": anyhow}, indent=1, default=float
        )
        Path(args.json).write_text(text)
    if args.markdown:
        Path(args.markdown).write_text("\n".join(markdown_table(rows, best)) + "\n", encoding="utf-8")
    return 0


def markdown_table(rows: Sequence[dict[str, Any]], best: int) -> list[str]:
    """Every row's means over the folds as a table (docs/results/selection.md); row 0 the reference."""
    keys = list(rows[0]["params"])
    head = [*keys, "accuracy %", "steady %", "transitional %", "false sw./min steady", "near a change",
            "by 2nd contact %", "latency s"]  # fmt: skip
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, row in enumerate(rows):
        m = row["mean"]
        cells = [str(v).lower() if isinstance(v, bool) else str(v) for v in row["params"].values()]
        cells += [f"{100 * m['accuracy']:.1f}", f"{100 * m['steady_state_accuracy']:.1f}",
                  f"{100 * m['transition_accuracy']:.1f}", f"{m['false_switches_per_min_steady']:.2f}",
                  f"{m['false_switches_per_min_transition']:.2f}", f"{100 * m['by_second_contact']:.1f}",
                  f"{m['latency_s_median']:.2f}"]  # fmt: skip
        if i in (0, best):
            cells = [f"**{c}**" for c in cells]
        out.append("| " + " | ".join(cells) + " |")
    return out


def _line(i: int, row: dict[str, Any], best: int, anyhow: int) -> str:
    m = row["mean"]
    par = " ".join(f"{k}={v}" for k, v in row["params"].items())
    return (
        f"{'*' if i == best else '+' if i == anyhow else ' '}{i:3d} {par} | acc {100 * m['accuracy']:.1f} "
        f"steady {100 * m['steady_state_accuracy']:.1f} trans {100 * m['transition_accuracy']:.1f} "
        f"fs/min steady {m['false_switches_per_min_steady']:.2f} near {m['false_switches_per_min_transition']:.2f} "
        f"by2nd {100 * m['by_second_contact']:.1f} lat {m['latency_s_median']:.2f}"
    )


if __name__ == "__main__":
    sys.exit(main())
