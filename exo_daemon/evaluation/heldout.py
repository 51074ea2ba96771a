"""Run the held-out protocols (:mod:`.protocols`) over participants × seeds and build their report.

Tasks (one participant × seed) run in worker processes like the prequential runner's; each writes
``participants/<id>_seed<k>.json``. The report holds, per net, ``heldout`` (and ``adapted`` for lopo)
accuracy and balanced accuracy as mean, sd and per participant (seeds averaged first), ``gate``
figures, the baselines on the same ticks, and paired statistics across participants: Friedman across
the nets, then Wilcoxon signed-rank with Holm correction and paired bootstrap 95 % intervals on the
pre-declared pairs (the deployed net against every other net and both LDA rows), plus the paper's
Kruskal-Wallis across its three nets, labelled "as the paper".
"""

from __future__ import annotations

import json
import multiprocessing as mp
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from exo_daemon.config import Config, to_mapping
from exo_daemon.config.loader import from_mapping

from . import protocols, sources, stats
from .report import to_json
from .runner import with_seed

PAPER_NETS = ("control", "input_gvf", "latent_gvf")


@dataclass(frozen=True, slots=True)
class HeldoutTask:
    """One participant × seed of a held-out protocol (plain data: it crosses to a worker process)."""

    protocol: str
    config: dict[str, Any]
    dataset: str
    data: str
    participant: str
    others: tuple[str, ...]  # lopo: the training participants
    seed: int
    nets: tuple[str, ...]
    out: str
    max_steps: int | None = None
    montage: str = "full"
    scenario: str = sources.DEFAULT_SCENARIO
    init: str = ""  # frozen: the model


def _open(task: HeldoutTask, config: Config, pid: str) -> sources.TickSource:
    return sources.open_participant(
        task.dataset, task.data, pid, config, task.max_steps, task.montage, task.scenario
    )


def run_heldout_task(task: HeldoutTask) -> str:
    """Run one task; returns its result as JSON text (also written to ``participants/``)."""
    config = with_seed(from_mapping(Config, task.config), task.seed)
    ticks = _open(task, config, task.participant)
    if task.protocol == "lopo":
        fold = protocols.Fold(ticks, [_open(task, config, q) for q in task.others])
        result = protocols.run_lopo(config, fold, task.nets, task.seed, config.training)
    elif task.protocol == "split":
        result = protocols.run_split(config, ticks, task.nets, task.seed)
    elif task.protocol == "frozen":
        from exo_daemon.model import load_model

        result = protocols.run_frozen(config, load_model(task.init), ticks, task.nets)
    else:
        raise ValueError(f"unknown held-out protocol {task.protocol!r}")
    text = to_json(result)
    path = Path(task.out) / "participants" / f"{task.participant}_seed{task.seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return text


def _init_worker() -> None:
    torch.set_num_threads(1)


def run_heldout(tasks: Sequence[HeldoutTask], jobs: int) -> tuple[list[dict[str, Any]], dict[str, str]]:
    """Run the tasks (in-process when ``jobs == 1``); results in task order, failures by id."""
    texts: dict[int, str] = {}
    failures: dict[str, str] = {}
    bar = tqdm(total=len(tasks), desc="participants", unit="run", file=sys.stderr, disable=None)
    if jobs <= 1:
        for i, t in enumerate(tasks):
            try:
                texts[i] = run_heldout_task(t)
            except Exception as err:  # one participant's failure is reported, the rest go on
                failures[f"{t.participant}_seed{t.seed}"] = f"{type(err).__name__}: {err}"
            bar.update(1)
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker) as pool:
            futures = {pool.submit(run_heldout_task, t): i for i, t in enumerate(tasks)}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    texts[i] = fut.result()
                except Exception as err:
                    t = tasks[i]
                    failures[f"{t.participant}_seed{t.seed}"] = f"{type(err).__name__}: {err}"
                bar.update(1)
    bar.close()
    return [json.loads(texts[i]) for i in sorted(texts)], failures


def make_heldout_tasks(
    protocol: str, config: Config, dataset: str, data: str, participants: Sequence[str],
    nets: Sequence[str], seeds: int, out: str | Path, max_steps: int | None = None,
    montage: str = "full", scenario: str = sources.DEFAULT_SCENARIO, init: str = "",
    train_participants: Sequence[str] | None = None,
) -> list[HeldoutTask]:  # fmt: skip
    """One task per participant and seed; lopo trains on the others (of ``train_participants``)."""
    mapping = to_mapping(config)
    pool = list(train_participants or participants)
    # fmt: off
    return [
        HeldoutTask(protocol, mapping, dataset, str(data), p, tuple(q for q in pool if q != p), s,
                    tuple(nets), str(out), max_steps, montage, scenario, init)
        for p in participants
        for s in range(seeds if protocol != "frozen" else 1)
    ]
    # fmt: on


def _by_participant(results: Sequence[dict[str, Any]], *path: str | int) -> dict[str, float]:
    """The value at ``path`` in each result, averaged over seeds, per participant (NaN-safe)."""
    acc: dict[str, list[float]] = {}
    for r in results:
        v: Any = r
        try:
            for key in path:
                v = v[key]
            acc.setdefault(str(r["participant"]), []).append(float(v))
        except (KeyError, IndexError, TypeError):
            continue
    return {p: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan") for p, v in sorted(acc.items())}


def _summary(per: dict[str, float]) -> dict[str, Any]:
    v = np.array(list(per.values()), dtype=np.float64)
    ok = v[np.isfinite(v)]
    return {
        "mean": float(ok.mean()) if ok.size else float("nan"),
        "sd": float(ok.std(ddof=1)) if ok.size > 1 else float("nan"),
        "per_participant": per,
    }


GATE_FIELDS = ("accuracy", "balanced_accuracy", "transition_latency_s_median", "false_switches_per_min",
               "transitions_reached")  # fmt: skip


def build_heldout_report(
    protocol: str, results: Sequence[dict[str, Any]], dataset: str, terrains: Sequence[str],
    nets: Sequence[str], deployed: str, meta: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """The report of a held-out run (see the module docstring for what it holds)."""
    report: dict[str, Any] = {
        "protocol": protocol, "dataset": dataset, "terrains": list(terrains), "deployed_net": deployed,
        "participants": sorted({str(r["participant"]) for r in results}),
        "seeds": sorted({int(r["seed"]) for r in results}), "nets": {}, "baselines": {}, "meta": meta,
    }  # fmt: skip
    for net in nets:
        entry: dict[str, Any] = {}
        for part in ("heldout", "adapted"):
            if any(part in r["nets"][net] for r in results):
                entry[part] = {
                    f: _summary(_by_participant(results, "nets", net, part, f))
                    for f in ("accuracy", "balanced_accuracy")
                }
                entry[part]["per_terrain"] = [
                    _summary(_by_participant(results, "nets", net, part, "per_terrain", i))["mean"]
                    for i in range(len(terrains))
                ]
        for gate in ("gate", "adapted_gate"):
            if any(gate in r["nets"][net] for r in results):
                entry[gate] = {
                    f: _summary(_by_participant(results, "nets", net, gate, f))["mean"] for f in GATE_FIELDS
                }
        entry["int8_agreement"] = _summary(_by_participant(results, "nets", net, "int8_agreement"))["mean"]
        report["nets"][net] = entry
    for base in sorted({b for r in results for b in r.get("baselines", {})}):
        report["baselines"][base] = {
            f: _summary(_by_participant(results, "baselines", base, f))
            for f in ("accuracy", "balanced_accuracy")
        }
    report["stats"] = paired_stats(report, nets, deployed)
    return report


def paired_stats(report: dict[str, Any], nets: Sequence[str], deployed: str) -> dict[str, Any]:
    """Friedman across the nets, pre-declared Wilcoxon/Holm pairs with bootstrap CIs, the paper's row."""
    groups = {n: list(report["nets"][n]["heldout"]["accuracy"]["per_participant"].values()) for n in nets}
    for base in ("lda", "lda_net_windows"):
        if base in report["baselines"]:
            groups[base] = list(report["baselines"][base]["accuracy"]["per_participant"].values())
    pairs = [(deployed, other) for other in groups if other != deployed]
    n = len(next(iter(groups.values()), []))
    paper = {k: v for k, v in groups.items() if k in PAPER_NETS}
    kw = stats.kruskal_wallis(paper) if len(paper) >= 2 else (float("nan"), float("nan"))
    return {
        "measure": "heldout accuracy per participant (seeds averaged)",
        "n": n,
        "friedman_p": stats.friedman({k: v for k, v in groups.items() if k in nets}),
        "pairs": [dict(p) for p in stats.wilcoxon_holm(groups, pairs)] if n >= 2 else [],
        "min_reachable_p": stats.min_signed_rank_p(n) if n else float("nan"),
        "kruskal_p_as_the_paper": kw[1],
        "note": (
            f"with n = {n} participants the exact two-sided signed-rank p cannot go below "
            f"{stats.min_signed_rank_p(n):.4g}"
            if n
            else "no participants"
        ),
    }


def _pct(s: dict[str, Any]) -> str:
    m, sd = s.get("mean", float("nan")), s.get("sd", float("nan"))
    return f"{100 * m:.1f} ± {100 * sd:.1f}" if np.isfinite(sd) else f"{100 * m:.1f}"


def render_heldout_markdown(report: dict[str, Any]) -> str:
    """report.md of a held-out run: nets beside the baselines, gate figures, paired statistics."""
    proto, deployed = report["protocol"], report["deployed_net"]
    lines = [
        f"# exo-daemon eval — {report['dataset']}, protocol `{proto}`",
        "",
        f"Participants {', '.join(report['participants'])}; seeds {report['seeds']}; deployed net "
        f"`{deployed}`. Every score is on ticks the scored model did not learn from "
        "(mean ± sd across participants, seeds averaged first; int8 votes).",
        "",
        "| row | accuracy % | balanced accuracy % | adapted accuracy % | gate accuracy % | "
        "gate latency s (median) | false switches / min | int8 = float % |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for net, e in report["nets"].items():
        h, g = e["heldout"], e["gate"]
        ad = _pct(e["adapted"]["accuracy"]) if "adapted" in e else "—"
        name = f"**{net}** (deployed)" if net == deployed else net
        lines.append(
            f"| {name} | {_pct(h['accuracy'])} | {_pct(h['balanced_accuracy'])} | {ad} | "
            f"{100 * g['accuracy']:.1f} | {g['transition_latency_s_median']:.2f} | "
            f"{g['false_switches_per_min']:.2f} | {100 * e['int8_agreement']:.2f} |"
        )
    for base, e in report["baselines"].items():
        lines.append(
            f"| baseline: {base} | {_pct(e['accuracy'])} | {_pct(e['balanced_accuracy'])} | | | | | |"
        )
    st = report["stats"]
    lines += [
        "",
        f"Friedman across the nets: p = {st['friedman_p']:.3g}. {st['note']}. Kruskal-Wallis across the "
        f"paper's three nets (as the paper): p = {st['kruskal_p_as_the_paper']:.3g}.",
        "",
        "| pair | mean difference (points) | paired bootstrap 95 % CI | Wilcoxon p (Holm) |",
        "|---|---|---|---|",
    ]
    for p in st["pairs"]:
        lo, hi = p["ci95"]
        lines.append(
            f"| {p['a']} − {p['b']} | {100 * p['diff_mean']:+.1f} | [{100 * lo:+.1f}, {100 * hi:+.1f}] | "
            f"{p['wilcoxon_p_holm']:.3g} |"
        )
    lines += ["", "Per terrain (held-out recall %, mean over participants):", ""]
    terr = report["terrains"]
    lines.append("| row | " + " | ".join(terr) + " |")
    lines.append("|---|" + "---|" * len(terr))
    for net, e in report["nets"].items():
        lines.append(f"| {net} | " + " | ".join(f"{100 * v:.1f}" for v in e["heldout"]["per_terrain"]) + " |")
    meta = report["meta"]
    lines += [
        "",
        f"Run time {meta.get('wall_s')} s with {meta.get('jobs')} workers; code {meta.get('code_commit')}.",
    ]
    return "\n".join(lines) + "\n"
