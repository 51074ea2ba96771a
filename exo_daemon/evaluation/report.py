"""Participants' results → ``report.json`` and ``report.md`` (paper Table 1 layout).

Each participant counts once: with several seeds its numbers are first averaged over the seeds. Means
and standard deviations (sample sd, ddof = 1) are across participants; a terrain a participant never
walked is left out of that terrain's statistics. Undefined numbers (NaN) are written as JSON ``null``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import stats
from .scoring import ParticipantResult

NET_TITLES = {
    "control": "Policy Net (control)",
    "input_gvf": "Input GVF Policy Net",
    "latent_gvf": "Latent GVF Policy Net",
    "multiscale_gvf": "Multi-timescale GVF Policy Net (ours)",
}
REFERENCE_NET = "control"  # Table 1's stars compare each GVF net against the control net
PAPER_NETS = ("control", "input_gvf", "latent_gvf")  # the paper's Kruskal-Wallis is across these three


def _nanmean(v: Sequence[float]) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def _nansd(v: Sequence[float]) -> float:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(a.std(ddof=1)) if a.size > 1 else math.nan


def _summary(per_participant: dict[str, float]) -> dict[str, Any]:
    vals = list(per_participant.values())
    return {"mean": _nanmean(vals), "sd": _nansd(vals), "per_participant": per_participant}


def _by_participant(results: Sequence[ParticipantResult]) -> dict[str, list[ParticipantResult]]:
    out: dict[str, list[ParticipantResult]] = {}
    for r in results:
        out.setdefault(r.participant, []).append(r)
    return dict(sorted(out.items()))


def build_report(
    results: Sequence[ParticipantResult],
    dataset: str,
    terrains: Sequence[str],
    nets: Sequence[str],
    meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The report as a JSON-ready mapping (NaN still NaN; :func:`to_json` turns it into null)."""
    groups = _by_participant(results)
    pids = list(groups)
    seeds = sorted({r.seed for r in results})
    report: dict[str, Any] = {
        "protocol": "prequential",
        "dataset": dataset,
        "participants": pids,
        "terrains": list(terrains),
        "seeds": seeds,
        "nets": {},
    }
    per_terrain_values: dict[str, dict[str, list[float]]] = {t: {} for t in terrains}
    final_values: dict[str, list[float]] = {}
    preq_values: dict[str, list[float]] = {}
    for net in nets:

        def avg(field: str, net: str = net) -> dict[str, float]:
            return {p: _nanmean([getattr(r.nets[net], field) for r in rs]) for p, rs in groups.items()}

        preq, final, agree = avg("prequential_accuracy"), avg("final_accuracy"), avg("int8_agreement")
        # balanced accuracy (metrics.balanced_accuracy): the mean recall over the terrains walked
        preq_bal = {
            p: _nanmean([_nanmean(r.nets[net].per_terrain_prequential) for r in rs])
            for p, rs in groups.items()
        }
        final_values[net], preq_values[net] = list(final.values()), list(preq.values())
        per_terrain: dict[str, Any] = {}
        for i, t in enumerate(terrains):
            pp = {p: _nanmean([r.nets[net].per_terrain[i] for r in rs]) for p, rs in groups.items()}
            per_terrain_values[t][net] = list(pp.values())
            per_terrain[t] = {
                "mean": _nanmean(list(pp.values())),
                "sd": _nansd(list(pp.values())),
                "n": int(np.isfinite(list(pp.values())).sum()),
                "per_participant": pp,
            }
        report["nets"][net] = {
            "title": NET_TITLES.get(net, net),
            "prequential_accuracy": _summary(preq),
            "prequential_balanced_accuracy": _summary(preq_bal),
            "final_accuracy": _summary(final),
            "per_terrain": per_terrain,
            "int8_agreement": _nanmean(list(agree.values())),
            "int8_agreement_per_participant": agree,
        }
    # the label-only rows, shaped as the held-out reports' baselines (heldout.build_heldout_report)
    report["baselines"] = {
        base: {
            f: _summary(
                {
                    p: _nanmean([r.baselines[base][f] for r in rs if base in r.baselines])
                    for p, rs in groups.items()
                }
            )
            for f in ("accuracy", "balanced_accuracy")
        }
        for base in sorted({b for r in results for b in r.baselines})
    }
    overall = stats.compare(final_values)
    report["stats"] = {
        "quantity": "final_accuracy",
        "kruskal_h": overall.kruskal_h,
        "kruskal_p": overall.kruskal_p,
        "dunn": overall.dunn,
        "shapiro_p": overall.shapiro_p,
        "prequential": stats.compare(preq_values).to_dict(),
        "per_terrain": {t: stats.compare(v).to_dict() for t, v in per_terrain_values.items()},
    }
    paper = {n: v for n, v in final_values.items() if n in PAPER_NETS}
    if len(paper) >= 2 and len(paper) < len(final_values):  # extra rows: also the paper's own test
        report["stats"]["paper_nets"] = {
            **stats.compare(paper).to_dict(),
            "prequential": stats.compare({n: preq_values[n] for n in paper}).to_dict(),
        }
    names = results[0].gvf_names if results else []
    per_signal = {
        n: _nanmean([_nanmean([r.gvf_nrmse[i] for r in rs]) for rs in groups.values()])
        for i, n in enumerate(names)
    }
    persistence = {
        n: _nanmean(
            [_nanmean([r.persistence_nrmse[i] for r in rs if r.persistence_nrmse]) for rs in groups.values()]
        )
        for i, n in enumerate(names)
    }
    report["gvf_nrmse"] = {
        "mean": _nanmean(list(per_signal.values())),
        "per_signal": per_signal,
        "definition": "RMSE of (1-g)V against (1-g)G, G_t = Z_{t+1} + g G_{t+1}, divided by sd of (1-g)G",
        "persistence": {"mean": _nanmean(list(persistence.values())), "per_signal": persistence},
    }
    report["meta"] = dict(meta or {})
    return report


def _nulls(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _nulls(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_nulls(v) for v in x]
    if isinstance(x, np.generic):
        return _nulls(x.item())
    return x


def to_json(obj: Any) -> str:
    """Strict JSON (NaN/inf → null)."""
    return json.dumps(_nulls(obj), indent=2, allow_nan=False, ensure_ascii=False) + "\n"


def _pct(mean: float, sd: float) -> str:
    if not math.isfinite(mean):
        return "–"
    return f"{100 * mean:.1f} (± {100 * sd:.1f})" if math.isfinite(sd) else f"{100 * mean:.1f}"


def _p(p: float | None) -> str:
    return "–" if p is None or not math.isfinite(p) else f"{p:.3g}"


def _setup(report: dict[str, Any]) -> list[str]:
    """The run's set-up in a few lines: montage, terrains, ticks, variant GVFs, code, wall time."""
    meta: dict[str, Any] = report.get("meta", {})
    if not meta:
        return []
    steps = meta.get("steps", {})
    lines = [
        f"Montage {meta.get('montage')}; {len(report['terrains'])} terrains (labels): "
        f"{', '.join(report['terrains'])}; {sum(steps.values())} ticks in all"
        + (f" (scenario {meta['scenario']})" if meta.get("scenario") else "")
        + ".",
    ]
    if meta.get("variant_gvf_gammas"):
        lines.append(
            "The paper's three nets use the dataset config (GVFs at γ = "
            f"{', '.join(map(str, meta.get('gvf_gammas', [])))}); the "
            f"{NET_TITLES['multiscale_gvf']} runs in its own pipeline on the same ticks with GVFs at "
            f"γ = {', '.join(map(str, meta['variant_gvf_gammas']))} (the variant overlay), all else equal."
        )
    wall = meta.get("wall_s")
    lines.append(
        f"Code: commit {meta.get('code_commit') or 'unknown'}"
        + (f" (report re-rendered at {meta['report_commit']})" if meta.get("report_commit") else "")
        + f"; wall time {wall} s with {meta.get('jobs')} "
        f"worker process(es); config digest {meta.get('config_digest')}."
    )
    return [*(f"{x}  " for x in lines[:-1]), lines[-1], ""]


def _headline(report: dict[str, Any], ref: str) -> list[str]:
    """Each net against ``ref``: difference of mean accuracy (points) and Dunn / Holm-Sidak p."""
    nets, st = report["nets"], report["stats"]
    if ref not in nets or len(nets) < 2:
        return []
    paper = st.get("paper_nets")
    lines = [f"## Against the {nets[ref]['title']}", ""]
    lines += [
        "| Network | end of training (Δ points, Dunn p) | prequential (Δ points, Dunn p) |",
        "|---|---|---|",
    ]
    for net, n in nets.items():
        if net == ref:
            continue
        src = paper if paper and net in PAPER_NETS else st  # the paper's nets: the paper's 3-net test
        cells = []
        for key, dunn in (
            ("final_accuracy", src["dunn"]),
            ("prequential_accuracy", src["prequential"]["dunn"]),
        ):
            d = 100 * (n[key]["mean"] - nets[ref][key]["mean"])
            cells.append(f"{d:+.1f} (p = {_p(dunn.get(net, {}).get(ref, math.nan))})")
        lines.append(f"| {n['title']} | " + " | ".join(cells) + " |")
    if paper:
        lines += [
            "",
            "Δ: difference of the mean accuracy across participants. Dunn / Holm-Sidak p: among the paper's "
            "three nets for their rows, among all nets for the others.",
        ]
    return lines


BASELINE_TITLES = {
    "majority": "majority of the labels so far",
    "persistence_1s": "the label 1 s earlier",
}


def _beside_baselines(report: dict[str, Any]) -> list[str]:
    """Each net's prequential accuracy beside the label-only rows, scored on the same ticks."""
    bases: dict[str, Any] = report.get("baselines") or {}
    if not bases:
        return []
    lines = [
        "",
        "## Prequential accuracy beside label-only baselines (%)",
        "",
        "| row | prequential accuracy | balanced accuracy |",
        "|---|---|---|",
    ]
    for n in report["nets"].values():
        pa, pb = n["prequential_accuracy"], n.get("prequential_balanced_accuracy", {})
        lines.append(
            f"| {n['title']} | {_pct(pa['mean'], pa['sd'])} | "
            f"{_pct(pb.get('mean', math.nan), pb.get('sd', math.nan))} |"
        )
    for base, e in bases.items():
        acc, bal = e["accuracy"], e["balanced_accuracy"]
        lines.append(
            f"| baseline: {base} ({BASELINE_TITLES.get(base, base)}) | {_pct(acc['mean'], acc['sd'])} | "
            f"{_pct(bal['mean'], bal['sd'])} |"
        )
    lines += [
        "",
        "Every labelled tick of each participant, as the nets' prequential accuracy; mean (± sd) across "
        "participants. The baselines read labels only: the most frequent label among the ticks before "
        "(no decision before a first label), and the label round(rate) ticks earlier (no decision on "
        "the first second); a tick with no decision counts as wrong. Balanced: mean recall over the "
        "terrains walked.",
    ]
    added = report.get("meta", {}).get("baselines_added_by")
    if added:
        lines.append(
            f"The baselines were added after the nets' run, from the same label streams "
            f"(code {added.get('code_commit')}; `{added.get('command')}`)."
        )
    return lines


def render_markdown(report: dict[str, Any], figures: Sequence[str] = ()) -> str:
    """``report.md``: Table 1 (per-terrain mean ± sd per net, stars), overall accuracies, p-values."""
    nets: dict[str, Any] = report["nets"]
    terrains: list[str] = report["terrains"]
    st: dict[str, Any] = report["stats"]
    ref = REFERENCE_NET if REFERENCE_NET in nets else next(iter(nets), "")
    lines = [
        f"# Evaluation — {report['dataset']}",
        "",
        f"Participants: {', '.join(report['participants'])} ({len(report['participants'])}); "
        f"seeds: {', '.join(map(str, report.get('seeds', [])))}. Decisions scored are the int8 net's.",
        "",
        *_setup(report),
        "## Table 1 — average accuracy per terrain (%), end of training",
        "",
        "| Network | " + " | ".join(t.replace("_", " ") for t in terrains) + " |",
        "|---|" + "---|" * len(terrains),
    ]
    for net, n in nets.items():
        cells = []
        for t in terrains:
            cell = _pct(n["per_terrain"][t]["mean"], n["per_terrain"][t]["sd"])
            if net != ref:
                cell += stats.stars(st["per_terrain"][t]["dunn"].get(net, {}).get(ref, math.nan))
            cells.append(cell)
        lines.append(f"| {n['title']} | " + " | ".join(cells) + " |")
    lines += [
        "",
        f"Mean (± sd) across participants. Stars: Dunn's test with Holm-Sidak correction, {ref} against "
        "each other net, per terrain. *: p<0.05, **: p<0.01, ***: p<0.001.",
        "",
        "## Overall accuracy (%)",
        "",
        "| Network | end of training | prequential (test-then-train) | int8 vs float agreement |",
        "|---|---|---|---|",
    ]
    for n in nets.values():
        fa, pa = n["final_accuracy"], n["prequential_accuracy"]
        agree = n["int8_agreement"]
        agree_s = f"{100 * agree:.1f}" if math.isfinite(agree) else "–"
        lines.append(
            f"| {n['title']} | {_pct(fa['mean'], fa['sd'])} | {_pct(pa['mean'], pa['sd'])} | {agree_s} |"
        )
    lines += _beside_baselines(report)
    pairs = [(a, b) for i, a in enumerate(nets) for b in list(nets)[i + 1 :]]
    lines += ["", *_headline(report, ref)]
    paper = st.get("paper_nets")
    lines += [
        "",
        "## Statistics (end-of-training accuracy)",
        "",
        "Shapiro-Wilk p: " + ", ".join(f"{k} {_p(v)}" for k, v in st["shapiro_p"].items()) + ".",
        f"Kruskal-Wallis across the nets: H = {_p(st['kruskal_h'])}, p = {_p(st['kruskal_p'])}."
        + (
            f" Across the paper's three nets only: H = {_p(paper['kruskal_h'])}, p = {_p(paper['kruskal_p'])}."
            if paper
            else ""
        ),
        "Dunn / Holm-Sidak: " + ", ".join(f"{a} vs {b} p = {_p(st['dunn'][a][b])}" for a, b in pairs) + ".",
        "",
        "| Terrain | Kruskal-Wallis p | " + " | ".join(f"{a} vs {b}" for a, b in pairs) + " |",
        "|---|---|" + "---|" * len(pairs),
    ]
    for t in terrains:
        c = st["per_terrain"][t]
        lines.append(
            f"| {t.replace('_', ' ')} | {_p(c['kruskal_p'])} | "
            + " | ".join(_p(c["dunn"][a][b]) for a, b in pairs)
            + " |"
        )
    g = report["gvf_nrmse"]
    pers = g.get("persistence", {})
    lines += [
        "",
        "## GVF prediction quality",
        "",
        f"Normalized RMSE of (1−γ)V against the true discounted return (1−γ)G of its signal, computed "
        f"offline; 0 is perfect, 1 is no better than the return's mean over the whole recording (which "
        f"no online predictor knows). Mean over GVFs: {_p(g['mean'])}. Baseline without learning, "
        f"'persistence' (each return predicted by its signal's value now): {_p(pers.get('mean'))}.",
        "",
        "| GVF | NRMSE | persistence |",
        "|---|---|---|",
        *(f"| {k} | {_p(v)} | {_p(pers.get('per_signal', {}).get(k))} |" for k, v in g["per_signal"].items()),
    ]
    if figures:
        lines += ["", "## Figures", "", *(f"![{Path(f).stem}]({f})" for f in figures)]
    return "\n".join(lines) + "\n"


def write_report(
    out_dir: str | Path, report: dict[str, Any], figures: Sequence[str] = ()
) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.md`` into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "report.json", out / "report.md"
    js.write_text(to_json(report), encoding="utf-8")
    md.write_text(render_markdown(report, figures), encoding="utf-8")
    return js, md
