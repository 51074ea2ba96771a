"""The results pages, written from the committed ``report.json``, ``bench.json`` and ``demo.json`` files (``exo-daemon report``).

- Every run folder's ``report.md`` is re-rendered from its ``report.json`` by the renderer its protocol
  writes (prequential: :func:`.report.render_markdown`, with the figures the folder holds; held-out:
  :func:`.heldout.render_heldout_markdown`).
- In a page, the text between ``<!-- generated: NAME -->`` and ``<!-- /generated -->`` is replaced by the
  block NAME (:data:`BLOCKS`): the accuracy of every run in one table, the runs with their code, run time
  and figures, the lopo table of the README and the benchmark's figures. Everything else in a page is
  kept as written. An unknown NAME is refused.

A key a renderer does not know is left out of its tables, and a missing one is shown as "–": the
benchmark's full table lists every key ``bench.json`` holds.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .figures import FIGURES

PROTOCOL_ORDER = ("lopo", "frozen", "split", "prequential")
DATASET_TITLES = {"hugadb": "HuGaDB", "synthetic": "synthetic"}
BLOCK = re.compile(r"(<!-- generated: ([\w-]+) -->\n)(.*?)(<!-- /generated -->)", re.DOTALL)


class PageError(ValueError):
    """A results folder or page the generator cannot use; the message names it."""


#: The results folder's other JSON files, by name (``NAME.json``): the bench's and the demo's.
JSON_FILES = ("bench", "demo")
Files = dict[str, dict[str, Any] | None]


@dataclass(frozen=True)
class Run:
    """One run folder: its path below the results root, its report and the figures it holds."""

    path: str
    report: dict[str, Any]
    figures: tuple[str, ...] = ()

    @property
    def protocol(self) -> str:
        return str(self.report.get("protocol", ""))

    @property
    def dataset(self) -> str:
        return str(self.report.get("dataset", ""))

    @property
    def title(self) -> str:
        return f"{DATASET_TITLES.get(self.dataset, self.dataset)} {self.path.split('/', 1)[-1]}"


def read_runs(root: Path) -> list[Run]:
    """Every ``report.json`` below ``root``, by dataset, protocol (:data:`PROTOCOL_ORDER`), path."""
    runs = []
    for js in sorted(root.rglob("report.json")):
        try:
            report = json.loads(js.read_text(encoding="utf-8"))
        except (OSError, ValueError) as err:
            raise PageError(f"cannot read {js}: {err}") from err
        if not isinstance(report, dict) or not isinstance(report.get("nets"), dict):
            raise PageError(f"{js} is no evaluation report (no 'nets' mapping)")
        runs.append(Run(js.parent.relative_to(root).as_posix(), report, tuple(figures_of(js.parent))))

    def rank(r: Run) -> tuple[str, int, str]:
        p = r.protocol
        return r.dataset, PROTOCOL_ORDER.index(p) if p in PROTOCOL_ORDER else len(PROTOCOL_ORDER), r.path

    return sorted(runs, key=rank)


def figures_of(folder: Path) -> list[str]:
    """The figures a run folder holds, in the order its report.md shows them."""
    return [f for f in FIGURES if (folder / f).is_file()]


def render_run(run: Run) -> str:
    """A run's ``report.md``, as its protocol's writer renders it."""
    if run.protocol == "prequential":
        from .report import render_markdown

        return render_markdown(run.report, run.figures)
    from .heldout import render_heldout_markdown

    return render_heldout_markdown(run.report)


# ---------------------------------------------------------------- numbers


def _num(x: Any) -> float:
    return float(x) if isinstance(x, int | float) and not isinstance(x, bool) else math.nan


def pct(summary: Any, sd: bool = True) -> str:
    """A ``{"mean", "sd"}`` summary of a fraction as "92.3 ± 4.6"; "–" where it is missing or null."""
    s = summary if isinstance(summary, Mapping) else {"mean": summary}
    m, d = _num(s.get("mean")), _num(s.get("sd"))
    if not math.isfinite(m):
        return "–"
    return f"{100 * m:.1f} ± {100 * d:.1f}" if sd and math.isfinite(d) else f"{100 * m:.1f}"


def _get(tree: Any, path: str) -> Any:
    for part in path.split("."):
        if not isinstance(tree, Mapping) or part not in tree:
            return None
        tree = tree[part]
    return tree


def _value(x: Any) -> str:
    if x is None:
        return "–"
    if isinstance(x, float):
        return f"{x:g}"
    return str(x) if not isinstance(x, list | dict) else json.dumps(x, ensure_ascii=False)


def leaves(tree: Any, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Every leaf of a JSON tree as (dotted path, value), in the tree's order."""
    if isinstance(tree, Mapping) and tree:
        for k, v in tree.items():
            yield from leaves(v, f"{prefix}.{k}" if prefix else str(k))
    else:
        yield prefix, tree


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


# ---------------------------------------------------------------- the runs


def _rows(run: Run) -> dict[str, str]:
    """Row name → the run's headline accuracy: held out (``lopo``, ``split``, ``frozen``), or
    prequential (test-then-train) for the prequential protocol; baselines scored on the same ticks."""
    r = run.report
    out: dict[str, str] = {}
    for net, e in r["nets"].items():
        out[net] = pct(
            e.get("prequential_accuracy") if run.protocol == "prequential" else _get(e, "heldout.accuracy")
        )
    for base, e in (r.get("baselines") or {}).items():
        out[f"baseline: {base}"] = pct(e.get("accuracy") if isinstance(e, Mapping) else None)
    return out


def accuracy_block(runs: Sequence[Run], files: Files) -> list[str]:
    """One table: every net and baseline (rows) in every run (columns)."""
    cells = {run.path: _rows(run) for run in runs}
    names: list[str] = []
    for c in cells.values():
        names += [n for n in c if n not in names and not n.startswith("baseline")]
    for c in cells.values():
        names += [n for n in c if n not in names]
    header = ["row", *(f"[{run.title}]({run.path}/report.md)" for run in runs)]
    return table(header, [[n, *(cells[run.path].get(n, "") for run in runs)] for n in names])


def _wall(meta: Mapping[str, Any]) -> str:
    wall = _num(meta.get("wall_s"))
    if not math.isfinite(wall):
        return "–"
    jobs = meta.get("jobs")
    return f"{wall:.0f} s" + (f", {jobs} worker{'s' if jobs != 1 else ''}" if jobs else "")


def runs_block(runs: Sequence[Run], files: Files) -> list[str]:
    """Each run: participants, seeds, nets, code, run time and figures."""
    rows = []
    for run in runs:
        r, meta = run.report, run.report.get("meta") or {}
        code = str(meta.get("code_commit") or "–")[:7]
        figs = ", ".join(f"[{Path(f).stem}]({run.path}/{f})" for f in run.figures)
        rows.append([
            f"[{run.path}]({run.path}/report.md)", run.protocol,
            f"{', '.join(r.get('participants', []))} ({len(r.get('participants', []))})",
            ", ".join(map(str, r.get("seeds", []))), ", ".join(r["nets"]), code, _wall(meta), figs or "–",
        ])  # fmt: skip
    return table(["folder", "protocol", "participants", "seeds", "nets", "code", "run time", "figures"], rows)


README_FIELDS = (
    ("accuracy", "heldout.accuracy", True),
    ("balanced", "heldout.balanced_accuracy", False),
    ("steady state", "heldout.steady_state_accuracy", False),
    ("transitions", "heldout.transition_accuracy", False),
)


def heldout_block(runs: Sequence[Run], files: Files) -> list[str]:
    """The README's table: the lopo runs side by side, nets then baselines (% of ticks)."""
    lopo = [r for r in runs if r.protocol == "lopo"]
    header, names = ["row"], []
    for run in lopo:
        n = len(run.report.get("participants", []))
        header += [f"{DATASET_TITLES.get(run.dataset, run.dataset)} ({n}), {f}" for f, _, _ in README_FIELDS]
        for net in run.report["nets"]:
            names += [] if (net, "nets") in names else [(net, "nets")]
    for run in lopo:
        names += [
            (b, "baselines") for b in run.report.get("baselines") or {} if (b, "baselines") not in names
        ]
    rows = []
    for name, kind in names:
        deployed = any(r.report.get("deployed_net") == name for r in lopo) and kind == "nets"
        row = [
            f"**{name}** (deployed)" if deployed else (f"baseline: {name}" if kind == "baselines" else name)
        ]
        for run in lopo:
            e = (run.report.get(kind) or {}).get(name)
            for _, path, sd in README_FIELDS:
                if kind == "baselines":
                    path = path.removeprefix("heldout.")
                row.append(pct(_get(e, path), sd) if e is not None else "")
        rows.append(row)
    return table(header, rows)


#: The change figures of :func:`switching_block`: (figure, net, path in the net's entry, fraction?).
SWITCHING_FIELDS = (
    ("transitional accuracy, int8 votes (%)", None, "heldout.transition_accuracy", True),
    ("the same without GVF inputs (no_gvf, %)", "no_gvf", "heldout.transition_accuracy", True),
    ("gate: false switches per minute, steady state", None, "gate.transitions.false_switches_per_min_steady", False),
    ("gate: false switches per minute, within 1 s of a change", None,
     "gate.transitions.false_switches_per_min_transition", False),
    ("gate: changes decided by the 2nd foot contact (%)", None, "gate.transitions.by_second_contact", True),
    ("the same without GVF inputs (no_gvf, %)", "no_gvf", "gate.transitions.by_second_contact", True),
    ("gate: changes decided within 0.5 s (%)", None, "gate.transitions.within_0_5_s", True),
    ("gate: changes never reached (%)", None, "gate.transitions.never_reached", True),
    ("gate: median latency of a change (s)", None, "gate.transitions.latency_s_median", False),
)  # fmt: skip


def _both(summary: Any, fraction: bool, split: bool) -> str:
    """A summary's mean over all participants, and over the never-used ones where the run had any
    development participants: "2.25 / 1.10"."""
    if not isinstance(summary, Mapping):
        return "–"
    k = 100.0 if fraction else 1.0
    out = []
    for key in ("mean", "mean_never_used") if split else ("mean",):
        v = _num(summary.get(key))
        out.append(
            f"{k * v:.1f}" if fraction and math.isfinite(v) else f"{v:.2f}" if math.isfinite(v) else "–"
        )
    return " / ".join(out)


def switching_block(runs: Sequence[Run], files: Files) -> list[str]:
    """The README's change figures: the deployed controller on every lopo run (mean over all
    participants / over those never used for a choice, where some were)."""
    lopo = [r for r in runs if r.protocol == "lopo"]
    header = ["figure"]
    for run in lopo:
        dev = run.report.get("development") or []
        header.append(
            f"{DATASET_TITLES.get(run.dataset, run.dataset)}" + (", all / never used" if dev else "")
        )
    rows = []
    for figure, net, path, fraction in SWITCHING_FIELDS:
        row = [figure]
        for run in lopo:
            entry = run.report["nets"].get(net or run.report.get("deployed_net"))
            row.append(_both(_get(entry, path), fraction, bool(run.report.get("development"))))
        rows.append(row)
    return table(header, rows)


#: Figures shown for information under the targets: (figure, the bench.json keys, joined by " / ").
BENCH_INFO = (
    ("SKC / GVF update / one int8 net / float net (p50, µs)",
     ("stages_us.skc.p50", "stages_us.gvf_update.p50", "stages_us.policy_int8.p50", "stages_us.policy_fp32.p50")),
    ("the int8 decision, every member and their mean (p50 / p99, µs)",
     ("stages_us.decision_int8.p50", "stages_us.decision_int8.p99")),
    ("tick with learning, back to back (p50 / p99, µs)",
     ("stages_us.tick_with_learn.p50", "stages_us.tick_with_learn.p99")),
    ("throughput without / with learning / from an untrained start (ticks/s)",
     ("throughput_ticks_per_s.no_learn", "throughput_ticks_per_s.learn", "throughput_ticks_per_s.learn_untrained")),
    ("real time, idle: ticks / int8 hot swaps / misses on their ticks",
     ("realtime.idle.ticks", "realtime.idle.int8_swaps", "realtime.idle.misses_after_swap")),
    ("real time, other core busy: ticks / that core's measured share",
     ("realtime.loaded.ticks", "realtime.loaded.busy_cpu_share")),
)  # fmt: skip


def bench_block(runs: Sequence[Run], files: Files) -> list[str]:
    """The bench's own ``targets`` (figure, measured, target, pass), then figures for information."""
    bench = files.get("bench")
    if bench is None:
        return ["No `bench.json` in the results folder."]
    verdict = {True: "pass", False: "**FAIL**", None: "not run"}
    rows = [
        [t["figure"], str(t.get("measured", _value(t.get("value")))), t["target"], verdict[t.get("pass")]]
        for t in bench.get("targets", [])
    ]
    rows += [
        [label, " / ".join(_value(_get(bench, k)) for k in keys), "", ""]
        for label, keys in BENCH_INFO
        if any(_get(bench, k) is not None for k in keys)
    ]
    start = bench.get("init")
    lines = (
        [f"Started from: {f'`{start}`' if start else 'nothing (untrained)'}.", ""] if "init" in bench else []
    )
    return lines + table(["figure", "measured", "target", "pass"], rows)


def bench_all_block(runs: Sequence[Run], files: Files) -> list[str]:
    """Every key of ``bench.json``, as it holds it."""
    bench = files.get("bench")
    if bench is None:
        return ["No `bench.json` in the results folder."]
    return table(["key", "value"], [[f"`{k}`", _value(v)] for k, v in leaves(bench)])


def demo_block(runs: Sequence[Run], files: Files) -> list[str]:
    """The documented demo run (``exo-daemon demo --json docs/results/demo.json``), while withheld."""
    demo = files.get("demo")
    if demo is None:
        return ["No `demo.json` in the results folder."]
    wh = demo.get("withheld", {})
    rows = [
        ["published mode right (the gate, %)", pct(demo.get("accuracy"))],
        ["the int8 net's raw votes right (%)", pct(demo.get("policy_accuracy_withheld"))],
        ["the scored window's majority share (a constant answer, %)", pct(wh.get("majority_share"))],
        ["terrain changes scored / ticks", f"{_value(wh.get('changes'))} / {_value(wh.get('ticks'))}"],
        ["median transition latency (s)", _value(demo.get("transition_latency_s_median"))],
        ["changes decided by the 2nd foot contact (%)", pct(wh.get("by_second_contact"))],
        ["false switches per minute, steady / within 1 s of a change",
         f"{_value(wh.get('false_switches_per_min_steady'))} / {_value(wh.get('false_switches_per_min_transition'))}"],
        ["switches at a foot contact / all", f"{_value(wh.get('switches_at_contact'))} / {_value(wh.get('switches'))}"],
        ["deadline misses / ticks", f"{_value(demo.get('deadline_misses'))} / {_value(demo.get('ticks'))}"],
    ]  # fmt: skip
    return table(["while the user's selections are withheld", "figure"], rows)


BLOCKS: dict[str, Callable[[Sequence[Run], Files], list[str]]] = {
    "accuracy": accuracy_block,
    "runs": runs_block,
    "heldout": heldout_block,
    "switching": switching_block,
    "bench": bench_block,
    "bench-all": bench_all_block,
    "demo": demo_block,
}


def fill(text: str, runs: Sequence[Run], files: Files, page: str = "page") -> str:
    """``text`` with every generated block replaced; refuses a block name not in :data:`BLOCKS`."""

    def one(m: re.Match[str]) -> str:
        name = m.group(2)
        if name not in BLOCKS:
            raise PageError(f"{page}: unknown generated block {name!r} (known: {', '.join(BLOCKS)})")
        return m.group(1) + "\n".join(BLOCKS[name](runs, files)) + "\n" + m.group(4)

    return BLOCK.sub(one, text)


def generate(root: Path, pages: Sequence[Path] = ()) -> dict[Path, str]:
    """What the results folder ``root`` and ``pages`` (besides ``root/README.md``) should hold: path → text.
    Reads ``root/NAME.json`` for each of :data:`JSON_FILES` present."""
    if not root.is_dir():
        raise PageError(f"{root} is not a folder")
    files: Files = {}
    for name in JSON_FILES:
        path = root / f"{name}.json"
        try:
            files[name] = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None
        except (OSError, ValueError) as err:
            raise PageError(f"cannot read {path}: {err}") from err
    runs = read_runs(root)
    out: dict[Path, str] = {}
    for run in runs:
        try:
            out[root / run.path / "report.md"] = render_run(run)
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise PageError(
                f"{root / run.path / 'report.json'}: its renderer cannot use it ({err!r})"
            ) from err
    for page in [root / "README.md", *pages]:
        try:
            text = page.read_text(encoding="utf-8")
        except OSError as err:
            raise PageError(f"cannot read {page}: {err}") from err
        out[page] = fill(text, runs, files, str(page))
    return out


def project_readme(root: Path) -> Path | None:
    """The README.md of the project ``root`` is in: beside the first ``pyproject.toml`` above it."""
    for d in root.resolve().parents:
        if (d / "pyproject.toml").is_file():
            return d / "README.md" if (d / "README.md").is_file() else None
    return None


def write_pages(root: Path, pages: Sequence[Path] = (), check: bool = False) -> int:
    """``exo-daemon report``: write what :func:`generate` makes (``check``: write nothing, and exit 1 if a
    page would change); 2 with a one-line reason when the folder or a page cannot be used."""
    import sys

    try:
        wanted = generate(root, pages)
    except PageError as err:
        print(f"exo-daemon report: {err}", file=sys.stderr)
        return 2
    changed = [p for p, text in wanted.items() if not p.is_file() or p.read_text(encoding="utf-8") != text]
    if check:
        for p in changed:
            print(f"exo-daemon report: {p} is not what {root} generates", file=sys.stderr)
        return 1 if changed else 0
    for p in changed:
        p.write_text(wanted[p], encoding="utf-8")
    print(f"{len(wanted)} pages from {root}: {len(changed)} rewritten")
    return 0
