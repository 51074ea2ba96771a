"""Run the held-out protocols (:mod:`.protocols`) over participants × seeds and build their report.

Two stages of independent tasks, run by :func:`.executor.run_tasks` (local worker processes, or a Dask
scheduler with ``--scheduler``):

1. the label-free stages of every participant's recording, once, from the fresh starting state
   (:func:`exo_daemon.training.sense_participant`; lopo and frozen);
2. one task per participant × seed, deciding from those arrays (split streams its recording itself: its
   policy learns as it goes). The seed repeats the policy's training (net initialization, shuffling,
   replay), not the label-free stages. The baselines do not depend on it and run in the seed-0 task;
   so does lopo's ``adapted`` pass (test-then-train from seed 0's model: the costliest part of a task,
   a full learning pass over the recording).

Each task writes ``participants/<id>_seed<k>.json``. The report holds, per net, ``heldout`` (and
``adapted`` for lopo) accuracy and balanced accuracy as mean, sd and per participant (seeds averaged
first), ``gate`` figures, the baselines on the same ticks, and paired statistics across participants:
Friedman across the nets, then Wilcoxon signed-rank with Holm correction and paired bootstrap 95 %
intervals on the pre-declared pairs (the deployed net against its no-GVF row, every other net and both
LDA rows), plus the paper's Kruskal-Wallis across its three nets, labelled "as the paper". The no-GVF
row (:data:`.protocols.NO_GVF`, lopo and split) is reported as a net. Each net's raw votes and gate
also carry the change figures (:mod:`.transitions`, a table of their own), and the report its
``development`` participants, every summary's ``mean_never_used`` and a ``headline`` with both means.
``adapted`` (every tick labelled, not held out) is rendered in its own table.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from exo_daemon.config import Config, to_mapping
from exo_daemon.config.loader import from_mapping
from exo_daemon.training import SensedRecording, sense_participant

from . import protocols, sources, stats, transitions
from .executor import run_tasks, write_participant
from .report import to_json
from .runner import with_seed

PAPER_NETS = ("control", "input_gvf", "latent_gvf")
Sensed = Mapping[str, SensedRecording]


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

    def source(self, config: Config, pid: str) -> sources.TickSource:
        return sources.open_participant(
            self.dataset, self.data, pid, config, self.max_steps, self.montage, self.scenario
        )

    def sensed_participants(self) -> tuple[str, ...]:
        """The participants whose label-free stages this task reads (stage 1)."""
        if self.protocol == "lopo":
            return (self.participant, *self.others)
        return (self.participant,) if self.protocol == "frozen" else ()


def sense_task(task: HeldoutTask, _shared: Any = None) -> SensedRecording:
    """Stage 1: the label-free stages of ``task.participant`` (seed 0's config: the prototypes)."""
    config = from_mapping(Config, task.config)
    ticks = task.source(config, task.participant)
    return sense_participant(config, ticks, ticks.participant, ticks.steps)


def run_heldout_task(task: HeldoutTask, sensed: Sensed | None = None) -> str:
    """Stage 2: one task; its result as JSON text."""
    config = with_seed(from_mapping(Config, task.config), task.seed, prototypes=False)
    got = dict(sensed or {})
    missing = [p for p in task.sensed_participants() if p not in got]
    if missing:
        raise RuntimeError(f"the label-free stages of {missing} are missing (their stage-1 task failed)")
    if task.protocol == "lopo":
        result = protocols.run_lopo(
            config, got[task.participant], [got[q] for q in task.others], task.nets, task.seed,
            config.training, adapted=task.source(config, task.participant) if task.seed == 0 else None,
            baselines=task.seed == 0,
        )  # fmt: skip
    elif task.protocol == "split":
        result = protocols.run_split(config, task.source(config, task.participant), task.nets, task.seed)
    elif task.protocol == "frozen":
        from exo_daemon.model import load_model

        result = protocols.run_frozen(config, load_model(task.init), got[task.participant], task.nets)
    else:
        raise ValueError(f"unknown held-out protocol {task.protocol!r}")
    return to_json(result)


def run_heldout(
    tasks: Sequence[HeldoutTask], jobs: int, scheduler: str | None = None
) -> tuple[list[dict[str, Any]], dict[str, str], dict[str, float]]:
    """Both stages; results in task order, failures by ``<participant>_seed<k>`` (or ``sense_<id>``),
    and each stage's wall time in seconds."""
    failures: dict[str, str] = {}
    wall: dict[str, float] = {}
    t0 = time.monotonic()
    first = {p: t for t in tasks for p in t.sensed_participants()}
    stage1 = [
        HeldoutTask("sense", first[p].config, first[p].dataset, first[p].data, p, (), 0, (), first[p].out,
                    first[p].max_steps, first[p].montage, first[p].scenario)
        for p in sorted(first)
    ]  # fmt: skip
    sensed: dict[str, SensedRecording] = {}
    if stage1:
        done, failed = run_tasks(
            sense_task, stage1, None, jobs, scheduler, desc="label-free stages", name=_task_name
        )
        sensed = {stage1[i].participant: rec for i, rec in done.items()}
        failures.update({f"sense_{stage1[i].participant}": why for i, why in failed.items()})
    wall["label_free_stages"] = round(time.monotonic() - t0, 1)
    t0 = time.monotonic()

    def write(i: int, text: str) -> None:
        write_participant(tasks[i].out, tasks[i].participant, tasks[i].seed, text)

    done, failed = run_tasks(
        run_heldout_task,
        tasks,
        sensed or None,
        jobs,
        scheduler,
        desc="participants",
        on_result=write,
        name=_task_name,
    )
    failures.update({f"{tasks[i].participant}_seed{tasks[i].seed}": why for i, why in failed.items()})
    wall["participant_tasks"] = round(time.monotonic() - t0, 1)
    return [json.loads(done[i]) for i in sorted(done)], failures, wall


def _task_name(task: HeldoutTask) -> str:
    return task.participant if task.protocol == "sense" else f"{task.participant} seed {task.seed}"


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
        for s in range(seeds if protocol != "frozen" else 1)
        for p in participants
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


#: Per participant, summarized; the steady-state and transition accuracies (:func:`.protocols.scores`)
#: are NaN in a report whose results predate them.
SCORE_FIELDS = ("accuracy", "balanced_accuracy", "steady_state_accuracy", "transition_accuracy")
GATE_FIELDS = ("accuracy", "balanced_accuracy", "transition_latency_s_median", "false_switches_per_min",
               "transitions_reached")  # fmt: skip


def build_heldout_report(
    protocol: str, results: Sequence[dict[str, Any]], dataset: str, terrains: Sequence[str],
    nets: Sequence[str], deployed: str, meta: dict[str, Any], development: Sequence[str] = (),
    in_sample: Sequence[str] = (),
) -> dict[str, Any]:  # fmt: skip
    """The report of a held-out run (see the module docstring for what it holds).

    ``development``: the participants used for any choice (of the method, its parameters, a model); every
    summary then also holds ``mean_never_used``, over the others, and ``headline`` gives both means for
    the deployed net. ``in_sample``: frozen participants the model was trained on (scored on request);
    they count as used.
    """
    nets = list(dict.fromkeys([*nets, *(
        [protocols.NO_GVF] if any(protocols.NO_GVF in r["nets"] for r in results) else []
    )]))  # fmt: skip
    report: dict[str, Any] = {
        "protocol": protocol, "dataset": dataset, "terrains": list(terrains), "deployed_net": deployed,
        "participants": sorted({str(r["participant"]) for r in results}),
        "seeds": sorted({int(r["seed"]) for r in results}), "nets": {}, "baselines": {}, "meta": meta,
        "development": sorted(set(development)), "in_sample": sorted(set(in_sample)),
    }  # fmt: skip
    for net in nets:
        entry: dict[str, Any] = {}
        for part in ("heldout", "adapted"):
            if any(part in r["nets"].get(net, {}) for r in results):
                entry[part] = {
                    f: _summary(_by_participant(results, "nets", net, part, f)) for f in SCORE_FIELDS
                }
                entry[part]["per_terrain"] = [
                    _summary(_by_participant(results, "nets", net, part, "per_terrain", i))["mean"]
                    for i in range(len(terrains))
                ]
        for gate in ("gate", "adapted_gate"):
            if any(gate in r["nets"].get(net, {}) for r in results):
                entry[gate] = {
                    f: _summary(_by_participant(results, "nets", net, gate, f))["mean"] for f in GATE_FIELDS
                }
        for part in ("heldout", "adapted", "gate", "adapted_gate"):
            if any("transitions" in r["nets"].get(net, {}).get(part, {}) for r in results):
                entry[part]["transitions"] = {
                    f: _summary(_by_participant(results, "nets", net, part, "transitions", f))
                    for f in transitions.FIELDS
                }
        entry["int8_agreement"] = _summary(_by_participant(results, "nets", net, "int8_agreement"))["mean"]
        report["nets"][net] = entry
    for base in sorted({b for r in results for b in r.get("baselines", {})}):
        report["baselines"][base] = {
            f: _summary(_by_participant(results, "baselines", base, f)) for f in SCORE_FIELDS
        }
    report["stats"] = paired_stats(report, nets, deployed)
    _mark_never_used(report, set(report["development"]) | set(report["in_sample"]))
    report["headline"] = headline(report)
    return report


def _mark_never_used(node: Any, development: set[str]) -> None:
    """Beside every summary's ``mean``, ``mean_never_used``: over the participants not in ``development``."""
    if isinstance(node, dict):
        per = node.get("per_participant")
        if isinstance(per, dict) and "mean" in node:
            v = np.array([x for p, x in per.items() if p not in development], dtype=np.float64)
            ok = v[np.isfinite(v)]
            node["mean_never_used"] = float(ok.mean()) if ok.size else float("nan")
            node["n_never_used"] = int(sum(p not in development for p in per))
        for child in node.values():
            _mark_never_used(child, development)
    elif isinstance(node, list):
        for child in node:
            _mark_never_used(child, development)


def headline(report: dict[str, Any]) -> dict[str, Any]:
    """The deployed net's held-out accuracy and balanced accuracy: over all participants and over the
    never-used ones (neither in ``report["development"]`` nor in-sample)."""
    h = report["nets"].get(report["deployed_net"], {}).get("heldout", {})
    used = set(report["development"]) | set(report.get("in_sample", []))
    never = [p for p in report["participants"] if p not in used]
    out: dict[str, Any] = {"net": report["deployed_net"], "never_used": never}
    for f in ("accuracy", "balanced_accuracy"):
        s = h.get(f, {})
        out[f] = {"all": s.get("mean", float("nan")), "never_used": s.get("mean_never_used", float("nan"))}
    return out


def paired_stats(report: dict[str, Any], nets: Sequence[str], deployed: str) -> dict[str, Any]:
    """Friedman across the nets, pre-declared Wilcoxon/Holm pairs with bootstrap CIs, the paper's row."""
    groups = {n: list(report["nets"][n]["heldout"]["accuracy"]["per_participant"].values()) for n in nets}
    for base in ("lda", "lda_net_windows"):
        if base in report["baselines"]:
            groups[base] = list(report["baselines"][base]["accuracy"]["per_participant"].values())
    # the pre-declared pairs: the deployed net against its no-GVF row first, then every other row
    order = sorted(groups, key=lambda k: k != protocols.NO_GVF)
    pairs = [(deployed, other) for other in order if other != deployed]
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
            f"With n = {n} participant{'s' if n != 1 else ''} the exact two-sided signed-rank p cannot go below "
            f"{stats.min_signed_rank_p(n):.4g}"
            if n
            else "no participants"
        ),
    }


NO_BASELINES = {
    "frozen": "No baselines: each is trained on data, and `frozen` has only the model, not what it was "
    "trained on. `lopo` trains the baselines and the nets on the same participants."
}


def _p(p: float | None) -> str:
    """A p-value; NaN (``null`` once written as JSON) when the test had too few nets or participants."""
    return (
        f"p = {p:.3g}" if p is not None and np.isfinite(p) else "not computed (too few nets or participants)"
    )


def _pct(s: dict[str, Any] | None) -> str:
    m, sd = (s or {}).get("mean", float("nan")), (s or {}).get("sd", float("nan"))
    if not np.isfinite(m):
        return "—"
    return f"{100 * m:.1f} ± {100 * sd:.1f}" if np.isfinite(sd) else f"{100 * m:.1f}"


def _mean_pct(s: dict[str, Any] | None) -> str:
    m = (s or {}).get("mean", float("nan"))
    return f"{100 * m:.1f}" if np.isfinite(m) else "—"


def _agreement(v: float | None) -> str:
    """int8 = float in %; ``split`` decides online, where no float net's votes are kept beside it
    (NaN in the report, ``null`` once written as JSON)."""
    return f"{100 * v:.2f}" if v is not None and np.isfinite(v) else "— (not measured online)"


def headline_lines(report: dict[str, Any]) -> list[str]:
    """The deployed net's held-out means over the never-used participants beside those over all, which
    participants were development, and an in-sample warning (frozen, on request)."""
    hl = report.get("headline")
    if not hl:
        return []
    dev = report.get("development", [])
    never = hl["never_used"]
    acc, bal = hl["accuracy"], hl["balanced_accuracy"]

    def pct(v: float) -> str:
        return f"{100 * v:.1f} %" if np.isfinite(v) else "—"

    lines = [
        "",
        f"**Headline** (`{hl['net']}`{', in-sample' if report.get('in_sample') else ', held out'}): accuracy {pct(acc['never_used'])} over the "
        f"{len(never)} participant{'s' if len(never) != 1 else ''} never used for any choice "
        f"({', '.join(never) or 'none'}), {pct(acc['all'])} over all {len(report['participants'])}; "
        f"balanced accuracy {pct(bal['never_used'])} and {pct(bal['all'])}. Development participants "
        f"(used for a choice of method, parameters or model): {', '.join(dev) or 'none declared'}.",
    ]
    if report.get("in_sample"):
        lines += [
            "",
            f"**In-sample**: the model was trained on {', '.join(report['in_sample'])}; their scores are "
            "not held out (`--allow-in-sample`).",
        ]
    return lines


def _num(s: dict[str, Any] | None, fmt: str = ".2f", scale: float = 1.0) -> str:
    m = (s or {}).get("mean", float("nan"))
    return f"{scale * m:{fmt}}" if np.isfinite(m) else "—"


def transitions_table(report: dict[str, Any]) -> list[str]:
    """Per net, its raw int8 votes and its gate at the terrain changes (:mod:`.transitions`)."""
    rows = []
    for net, e in report["nets"].items():
        for part, what in (("heldout", "votes"), ("gate", "gate")):
            t = e.get(part, {}).get("transitions")
            if not t:
                continue
            n = int(np.nansum(list(t["n_changes"]["per_participant"].values())))
            rows.append(
                f"| {net} {what} | {n} | {_num(t['latency_s_median'])} | "
                f"{_num(t['contacts_before_median'], '.1f')} | {_num(t['by_second_contact'], '.1f', 100)} | "
                f"{_num(t['within_0_5_s'], '.1f', 100)} | {_num(t['never_reached'], '.1f', 100)} | "
                f"{_num(t['false_switches_per_min_steady'])} | {_num(t['false_switches_per_min_transition'])} |"
            )
    if not rows:
        return []
    return [
        "",
        f"Terrain changes whose new label lasts ≥ {transitions.MIN_NEW_LABEL_S:g} s, mean over "
        "participants. Latency from the label change; contacts: the foot contacts on the new terrain "
        "before it was decided (the causal detector of docs/method.md §11; a change into a mode without "
        "steps, or a montage without a contact signal, is timed in seconds only). False switches per "
        f"minute of steady state, and of the ticks within {transitions.STEADY_STATE_S:g} s of a change:",
        "",
        "| row | changes | latency s (median) | contacts before (median) | by 2nd contact % | "
        f"within {transitions.WITHIN_S:g} s % | never reached % | false switches / min steady | "
        "false switches / min at changes |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]


def adapted_table(report: dict[str, Any]) -> list[str]:
    """``adapted``: test-then-train from the lopo model with every tick labelled, so not held out."""
    rows = []
    for net, e in report["nets"].items():
        a, g = e.get("adapted"), e.get("adapted_gate")
        if not a:
            continue
        gt = (g or {}).get("transitions", {})
        rows.append(
            f"| {net} | {_pct(a['accuracy'])} | {_pct(a['balanced_accuracy'])} | "
            f"{_mean_pct(a.get('steady_state_accuracy'))} | {_mean_pct(a.get('transition_accuracy'))} | "
            f"{_mean_pct({'mean': (g or {}).get('accuracy', float('nan'))})} | "
            f"{_num(gt.get('by_second_contact'), '.1f', 100)} | {_num(gt.get('false_switches_per_min_steady'))} |"
        )
    if not rows:
        return []
    return [
        "",
        "Adapted (not held out): the held-out participant's recording run test-then-train from the lopo "
        "model, every tick labelled before the net learns on it; each decision comes before learning on "
        "its tick, but the net has learned this participant's earlier labels.",
        "",
        "| adapted | accuracy % | balanced accuracy % | steady-state % | transitions % | gate accuracy % | "
        "gate by 2nd contact % | gate false switches / min steady |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
    ]


def render_heldout_markdown(report: dict[str, Any]) -> str:
    """report.md of a held-out run: nets beside the baselines, gate figures, paired statistics."""
    proto, deployed = report["protocol"], report["deployed_net"]
    lines = [
        f"# exo-daemon eval — {report['dataset']}, protocol `{proto}`",
        "",
        f"Participants {', '.join(report['participants'])}; seeds {report['seeds']}; deployed net "
        f"`{deployed}`. Every score is on ticks the scored model did not learn from "
        "(mean ± sd across participants, seeds averaged first; int8 votes). Steady state: the ticks at "
        f"least {protocols.STEADY_STATE_S:g} s from every label change; transitions: the others.",
        *headline_lines(report),
        "",
        "| row | accuracy % | balanced accuracy % | steady-state % | transitions % | "
        "gate accuracy % | gate latency s (median) | false switches / min | int8 = float % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for net, e in report["nets"].items():
        h, g = e["heldout"], e["gate"]
        name = f"**{net}** (deployed)" if net == deployed else net
        if net == protocols.NO_GVF:
            name = f"{net} (`{deployed}`, GVF inputs zeroed)"
        lines.append(
            f"| {name} | {_pct(h['accuracy'])} | {_pct(h['balanced_accuracy'])} | "
            f"{_mean_pct(h.get('steady_state_accuracy'))} | {_mean_pct(h.get('transition_accuracy'))} | "
            f"{100 * g['accuracy']:.1f} | {g['transition_latency_s_median']:.2f} | "
            f"{g['false_switches_per_min']:.2f} | {_agreement(e['int8_agreement'])} |"
        )
    for base, e in report["baselines"].items():
        lines.append(
            f"| baseline: {base} | {_pct(e['accuracy'])} | {_pct(e['balanced_accuracy'])} | "
            f"{_mean_pct(e.get('steady_state_accuracy'))} | {_mean_pct(e.get('transition_accuracy'))} | | | | |"
        )
    if not report["baselines"]:
        lines += ["", NO_BASELINES.get(proto, "No baselines in this run.")]
    if protocols.NO_GVF not in report["nets"] and proto in protocols.NO_GVF_ABSENT:
        lines += ["", protocols.NO_GVF_ABSENT[proto]]
    lines += transitions_table(report)
    lines += adapted_table(report)
    st = report["stats"]
    lines += [
        "",
        f"Friedman across the nets: {_p(st['friedman_p'])}. {st['note']}. Kruskal-Wallis across the "
        f"paper's three nets (as the paper): {_p(st['kruskal_p_as_the_paper'])}.",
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
