"""GVF designs against the no-GVF row on development folds (docs/results/selection.md, "GVF designs").

Each design gives the deployed net other prediction inputs (the ``predictions`` of a
:class:`~exo_daemon.training.SensedRecording`); the net is trained on a fold's training participants
exactly as the no-GVF row is (:func:`exo_daemon.training.train`, the packaged options, seed 0) and
decides the held-out participant (:func:`.protocols.frozen_decisions`). Each fold's figures: accuracy,
balanced, steady-state and transitional accuracy of the raw int8 votes, and the packaged gate's false
switches and share of changes decided by the second foot contact (:func:`.gate_sweep.score_candidate`).

    python -m exo_daemon.evaluation.gvf_designs --data HUGADB_DIR --out designs.json [--markdown F.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config, GVFConfig, GVFGroup, packaged_config
from exo_daemon.decision.decider import safe_mode_index
from exo_daemon.features.contacts import detect_contacts
from exo_daemon.gvf.bank import GVFBank
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.ensemble import PolicyEnsemble
from exo_daemon.state.arrays import Arrays
from exo_daemon.training import SensedRecording, train

from . import metrics, sources
from .gate_sweep import fold_stream, score_candidate
from .protocols import frozen_decisions
from .transitions import STEADY_STATE_S

FloatArray = NDArray[np.float64]

#: (dataset, held-out participant, training participants) of every development fold.
FOLDS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("hugadb", "01", ("02", "03", "04")),
    ("hugadb", "02", ("01", "03", "04")),
    ("hugadb", "03", ("01", "02", "04")),
    ("hugadb", "04", ("01", "02", "03")),
    ("synthetic", "12", ("11", "13", "14")),
    ("synthetic", "15", ("16", "17", "18")),
)
DESIGNS = ("no_gvf", "fresh", "shipped", "surprise", "horizons", "contact", "balanced")
HORIZONS = (0.5, 0.8, 0.94, 0.98)
CONTACT_GAMMAS = (0.5, 0.8)


def _config(dataset: str) -> Config:
    return packaged_config("hugadb_acc_emg" if dataset == "hugadb" else "default")


def _with_groups(config: Config, gammas: Sequence[float]) -> Config:
    base = config.gvf.groups[0]
    groups = tuple(GVFGroup(gamma=g, lambda_=base.lambda_, alpha=base.alpha) for g in gammas)
    return dataclasses.replace(config, gvf=GVFConfig(groups=groups, dtype=config.gvf.dtype))


def sense(
    config: Config, ticks: Any, design: str, start: Arrays | None = None
) -> tuple[SensedRecording, Arrays]:
    """One recording through the label-free stages with ``design``'s prediction inputs; also the GVF
    bank's state at its end (the ``shipped`` design chains it). ``start``: the bank's weights to begin
    from (traces and values start at zero)."""
    cfg = _with_groups(config, HORIZONS) if design == "horizons" else config
    pipe = Pipeline(cfg)
    if start is not None:
        keep = {k: v if k.endswith("/w") or k == "steps" else np.zeros_like(v) for k, v in start.items()}
        pipe.gvfs.load_state_arrays({k: v for k, v in keep.items() if k != "x"})
    pipe.start_recording()
    n_sig = pipe.normalizer.size
    g = pipe.gvfs.groups[0]
    states, preds, windowed, deltas, actives, labels = [], [], [], [], [], []
    for sample_set, label in ticks:
        v_before = g.v.copy()  # V = wᵀx of the last state (its update done): δ = Z + γV' − V
        s = pipe.sense(sample_set)
        deltas.append(s.state + g.gamma * g.v_next - v_before)
        if design == "contact":
            actives.append(pipe.coder.active(s.state))
        pipe.learn_gvfs()
        states.append(s.state)
        preds.append(s.predictions)
        windowed.append(s.windowed)
        labels.append(-1 if label is None else label)
    end = pipe.gvfs.state_arrays()
    st, p = np.array(states), np.array(preds)
    if design == "no_gvf":
        p = np.zeros_like(p[:, :n_sig])
    elif design == "surprise":
        p = np.concatenate([p, np.array(deltas), p - st], axis=1)
    elif design == "contact":
        p = np.concatenate([p, contact_predictions(cfg, st, np.array(actives), pipe)], axis=1)
    rec = SensedRecording(ticks.participant, st, p, np.array(windowed), np.array(labels, dtype=np.int64))
    return rec, end


def contact_predictions(
    config: Config, states: FloatArray, actives: NDArray[np.int64], pipe: Pipeline
) -> FloatArray:
    """GVFs on the same active features whose cumulant is each foot's contact event (γ of
    :data:`CONTACT_GAMMAS`), V' before each tick's step as the pipeline's; zeros without a detector."""
    feet = detect_contacts(config.montage, pipe.normalizer.to_physical(states), config.loop.rate_hz)
    n = len(CONTACT_GAMMAS) * 2
    if feet is None:
        return np.zeros((states.shape[0], n))
    base = config.gvf.groups[0]
    groups = tuple(GVFGroup(gamma=g, lambda_=base.lambda_, alpha=base.alpha) for g in CONTACT_GAMMAS)
    bank = GVFBank(pipe.coder.n_features, pipe.coder.n_active, 2, groups, config.gvf.dtype)
    out = np.zeros((states.shape[0], n))
    for t in range(states.shape[0]):
        out[t] = bank.predict(actives[t], feet[t].astype(np.float64))
        bank.learn()
    return out


def _pipeline(config: Config, width: int) -> Pipeline:
    """The deployed net's pipeline, its nets taking ``width`` prediction inputs."""
    pipe = Pipeline(config)
    if width != pipe.gvfs.n_gvfs:
        rng = np.random.default_rng(config.learner.seed)
        ens = PolicyEnsemble(pipe.deployed, config, pipe.windows.size, width, config.policy.members, rng)
        pipe.ensembles[pipe.deployed] = ens
        pipe.policies = dict(ens.units)
        pipe.members = {pipe.deployed: ens.keys}
    return pipe


def run_fold(
    dataset: str, data: str, test: str, train_pids: Sequence[str], design: str, streams: Path | None = None
) -> dict[str, float]:
    """One design on one fold: train, decide ``test`` held out, score votes and gate. ``streams``: also
    save the held-out stream there (``DESIGN_DATASET_TEST.npz``, :mod:`.gate_sweep`'s format)."""
    config = _config(dataset)
    montage = "acc_emg" if dataset == "hugadb" else "full"

    def ticks(pid: str) -> Any:
        return sources.open_participant(dataset, data, pid, config, None, montage)

    start = None
    if design == "shipped":  # weights learned across the training recordings in turn
        for pid in train_pids:
            _, start = sense(config, ticks(pid), "fresh", start)
    kind = "fresh" if design in ("shipped", "balanced") else design
    recs = [sense(config, ticks(pid), kind, start)[0] for pid in train_pids]
    held = sense(config, ticks(test), kind, start)[0]
    opts = config.training
    if design == "balanced":
        opts = dataclasses.replace(opts, class_balance=1.0)
    pipe = _pipeline(config, held.predictions.shape[1])
    train(config, recs, pipe, opts, 0)
    probs = frozen_decisions(pipe, held)[0][pipe.deployed]
    stream = fold_stream(config, dataset, montage, held.states, held.labels, probs)
    if streams is not None:
        np.savez_compressed(streams / f"{design}_{dataset}_{test}.npz", **stream)  # type: ignore[arg-type]
    return score(config, stream)


def score(config: Config, stream: dict[str, NDArray[Any]]) -> dict[str, float]:
    """The votes' accuracies and the packaged gate's change figures on one held-out stream."""
    rate = config.loop.rate_hz
    votes, y = stream["probs"].argmax(axis=1), stream["labels"]
    steady = metrics.steady_state_mask(y, round(STEADY_STATE_S * rate))
    safe = safe_mode_index(config)
    gate = score_candidate(stream, config.decision, config.terrains, safe)
    return {
        "accuracy": metrics.accuracy(votes, y),
        "balanced": metrics.balanced_accuracy(votes, y, len(config.terrains)),
        "steady": metrics.accuracy(votes, np.where(steady, y, metrics.UNLABELED)),
        "transitional": metrics.accuracy(votes, np.where(steady, metrics.UNLABELED, y)),
        "gate_accuracy": gate["accuracy"],
        "gate_transitional": gate["transition_accuracy"],
        "gate_false_per_min_steady": gate["false_switches_per_min_steady"],
        "gate_by_second_contact": gate["by_second_contact"],
    }


def verdict(results: dict[str, dict[str, dict[str, float]]]) -> dict[str, dict[str, Any]]:
    """The rule of selection.md per design: mean ± sd across folds of the difference to ``no_gvf``
    (``balanced``: to ``fresh``), and whether it earns its place."""
    out: dict[str, dict[str, Any]] = {}
    for d, per in results.items():
        ref = results["fresh" if d == "balanced" else "no_gvf"]
        folds = [f for f in per if f in ref]
        if d == "no_gvf" or not folds:
            continue

        def diff(key: str, per: dict[str, dict[str, float]] = per, ref: dict[str, dict[str, float]] = ref,
                 folds: list[str] = folds) -> tuple[float, float]:  # fmt: skip
            x = np.array([per[f][key] - ref[f][key] for f in folds])
            return float(np.nanmean(x)), float(np.nanstd(x, ddof=1)) if x.size > 1 else float("nan")

        row = {k: diff(k) for k in ("transitional", "gate_by_second_contact", "steady", "accuracy", "balanced",
                                     "gate_false_per_min_steady")}  # fmt: skip
        if d == "balanced":
            m, s = row["balanced"]
            earns = m > s and row["accuracy"][0] >= -0.003
        else:
            gains = [row[k][0] > row[k][1] for k in ("transitional", "gate_by_second_contact")]
            earns = any(gains) and row["steady"][0] >= -0.003
        out[d] = {"diff": row, "earns": bool(earns), "folds": folds}
    return out


def markdown(results: dict[str, dict[str, dict[str, float]]], ver: dict[str, dict[str, Any]]) -> list[str]:
    """One table: each design's means over the folds and its difference to the reference."""
    head = ["design", "accuracy %", "balanced %", "steady %", "transitional %", "gate false sw./min steady",
            "gate by 2nd contact %", "Δ transitional (sd)", "Δ by 2nd contact (sd)", "Δ steady", "earns"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for d, per in results.items():
        m = {k: float(np.nanmean([v[k] for v in per.values()])) for k in next(iter(per.values()))}
        v = ver.get(d)
        cells = [d, f"{100 * m['accuracy']:.1f}", f"{100 * m['balanced']:.1f}", f"{100 * m['steady']:.1f}",
                 f"{100 * m['transitional']:.1f}", f"{m['gate_false_per_min_steady']:.2f}",
                 f"{100 * m['gate_by_second_contact']:.1f}"]  # fmt: skip
        if v is None:
            cells += ["reference", "", "", ""]
        else:
            t, b, s = v["diff"]["transitional"], v["diff"]["gate_by_second_contact"], v["diff"]["steady"]
            names = ("", "")
            if d == "balanced":  # its own rule: balanced accuracy, and accuracy, against fresh
                t, b, names = v["diff"]["balanced"], v["diff"]["accuracy"], ("balanced ", "accuracy ")
            cells += [
                f"{names[0]}{100 * t[0]:+.1f} ({100 * t[1]:.1f})",
                f"{names[1]}{100 * b[0]:+.1f} ({100 * b[1]:.1f})",
                f"{100 * s[0]:+.1f}",
                "yes" if v["earns"] else "no",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: Sequence[str] | None = None, log: Callable[[str], None] = print) -> int:
    p = argparse.ArgumentParser(prog="python -m exo_daemon.evaluation.gvf_designs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--data", default="", help="the HuGaDB folder (the `various` files)")
    p.add_argument("--designs", default=",".join(DESIGNS), help=f"comma-separated, of {', '.join(DESIGNS)}")
    p.add_argument("--folds", default="", help="e.g. hugadb:01,synthetic:12 (default: all six)")
    p.add_argument("--out", required=True, help="results JSON; folds already in it are not run again")
    p.add_argument("--markdown", metavar="PATH", help="also write the table here")
    p.add_argument(
        "--streams", metavar="DIR", help="also save each held-out stream here (for the gate sweep)"
    )
    args = p.parse_args(argv)
    path = Path(args.out)
    results: dict[str, dict[str, dict[str, float]]] = json.loads(path.read_text()) if path.exists() else {}
    wanted = set(args.folds.split(",")) if args.folds else None
    for design in args.designs.split(","):
        if design not in DESIGNS:
            p.error(f"unknown design {design!r}; known: {', '.join(DESIGNS)}")
        for dataset, test, train_pids in FOLDS:
            name = f"{dataset}:{test}"
            if (wanted and name not in wanted) or name in results.get(design, {}):
                continue
            t0 = time.monotonic()
            got = run_fold(
                dataset, args.data, test, train_pids, design, Path(args.streams) if args.streams else None
            )
            results.setdefault(design, {})[name] = got
            path.write_text(json.dumps(results, indent=1))
            log(
                f"{design:9s} {name:12s} {time.monotonic() - t0:5.0f} s  "
                + " ".join(f"{k} {v:.4f}" for k, v in got.items())
            )
    ver = verdict(results)
    for d, v in ver.items():
        log(
            f"{d}: earns {v['earns']}  "
            + "  ".join(f"{k} {m:+.4f}±{s:.4f}" for k, (m, s) in v["diff"].items())
        )
    if args.markdown:
        Path(args.markdown).write_text("\n".join(markdown(results, ver)) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
