"""``exo-daemon eval``: evaluate the policy nets on recorded or simulated participants (docs/results/README.md).

    exo-daemon eval --dataset synthetic|hugadb|logs|csv --data DIR --out DIR [--montage full|acc_emg]
                    [--participants 01 02 ...] [--nets control,input_gvf,latent_gvf,multiscale_gvf]
                    [--variant-config FILE] [--seeds N] [--jobs N]

The paper's three nets run with the dataset's config; ``multiscale_gvf`` (the 4th row) runs with that
config plus the variant overlay (packaged ``evaluation/variant.yaml`` unless ``--variant-config``).

Writes ``report.json``, ``report.md``, the PNG figures and ``participants/*.json`` into ``--out``.
``--rebuild`` re-renders them from ``participants/*.json``; with ``--add-baselines`` (prequential) it first
computes the label-only baselines of a report streamed before they existed (:func:`add_baselines`).
Exit status: 0 all participants ran, 1 some failed (the report covers the rest), 2 bad arguments.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from exo_daemon.cli_options import (
    add_executor_options,
    add_recording_options,
    data_folder,
    dataset_config,
    git_commit,
    participants,
)
from exo_daemon.config import Config, ConfigError, digest
from exo_daemon.model import Model, ModelError
from exo_daemon.policy.nets import deployed_net

from . import sources, variant

PROTOCOLS = ("prequential", "split", "lopo", "frozen")  # --protocol: one function each in .protocols
ALL_NETS = ("control", "input_gvf", "latent_gvf", *variant.VARIANT_NETS, "windowed_latent_gvf")


def add_eval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``eval`` subcommand on an argparse subparsers object."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "eval",
        help="evaluate the policy nets on participants (paper's Table 1, figures, statistics)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    add_recording_options(p)
    p.add_argument("--out", metavar="DIR", required=True, help="where the report and figures go")
    p.add_argument(
        "--nets",
        default=",".join(ALL_NETS),
        help="comma-separated nets (default: prequential every one of "
        f"{', '.join(ALL_NETS)}; split and lopo the paper's three and windowed_latent_gvf; frozen the "
        "nets the --init model holds)",
    )
    p.add_argument("--seeds", type=int, default=1, help="repetitions with different seeds (default 1)")
    add_executor_options(p, "parallel worker processes")
    p.add_argument(
        "--variant-config", metavar="PATH", help="overlay for the multiscale_gvf net (default: packaged)"
    )
    p.add_argument(
        "--protocol",
        choices=PROTOCOLS,
        default="prequential",
        help="prequential (test-then-train, the paper's), split (first 2/3 of each terrain learned, the "
        "rest held out), lopo (trained on the others, held out; then adapted), frozen (--init, no labels)",
    )
    p.add_argument(
        "--init", metavar="MODEL", help="frozen: the model to decide with (packaged:NAME or a path)"
    )
    p.add_argument(
        "--allow-in-sample",
        action="store_true",
        help="frozen: score participants the --init model was trained on (refused otherwise); the report "
        "then says in-sample",
    )
    p.add_argument(
        "--development",
        nargs="+",
        metavar="ID",
        default=[],
        help="held-out protocols: the participants used for any choice (method, parameters, model); the "
        "report's headline gives the mean over the others beside the mean over all",
    )
    p.add_argument(
        "--lopo-pool",
        nargs="+",
        metavar="ID",
        help="lopo: the participants each fold trains from, the held-out one left out (default: --participants)",
    )
    p.add_argument(
        "--rebuild",
        action="store_true",
        help="no streaming: re-render the report and figures in --out from its participants/*.json",
    )
    p.add_argument(
        "--add-baselines",
        action="store_true",
        help="with --rebuild, prequential: compute the label-only baselines from the dataset's label "
        "streams (same --dataset/--data/--montage/--scenario/--config as the run) into participants/*.json "
        "first; the nets are not re-run and the figures are kept",
    )
    p.set_defaults(func=run_eval)
    return p


def _nets(text: str) -> list[str]:
    nets = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in nets if n not in ALL_NETS]
    if bad or not nets:
        raise sources.SourceError(f"--nets: unknown {bad or text!r}; allowed: {', '.join(ALL_NETS)}")
    return list(dict.fromkeys(nets))


def add_baselines(out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Write :func:`.protocols.prequential_baselines` into each ``out/participants/*.json``, from the
    label streams of the run's own sources; returns the ``meta.baselines_added_by`` entry.

    The baselines read labels only, so the nets need not run again. Refused (:class:`.sources.SourceError`)
    unless the scenario and every rebuilt stream's length equal the run's ``meta``, and either the config
    digest is the run's or (a run of older code, whose config had other keys) every rebuilt stream holds,
    per terrain, as many labelled ticks as the rows of the run's own prequential confusion matrices
    (:func:`_check_label_counts`).
    """
    import json

    from .protocols import prequential_baselines
    from .report import to_json

    try:
        meta = json.loads((out / "report.json").read_text(encoding="utf-8"))["meta"]
    except (OSError, ValueError, KeyError) as err:
        raise sources.SourceError(f"cannot read {out / 'report.json'}: {err}") from None
    config = dataset_config(args)
    config_digest = digest(config)
    same_config = config_digest == meta.get("config_digest")
    if args.dataset == "synthetic" and meta.get("scenario") not in (None, args.scenario):
        raise sources.SourceError(f"--scenario {args.scenario}: the run walked {meta['scenario']!r}")
    data = args.data or meta.get("data") or ""
    files = sorted((out / "participants").glob("*.json"))
    if not files:
        raise sources.SourceError(f"no participants/*.json in {out}")
    for f in files:
        d = json.loads(f.read_text(encoding="utf-8"))
        ticks = sources.open_participant(
            args.dataset, data, str(d["participant"]), config, args.max_steps, args.montage or "full",
            args.scenario,
        )  # fmt: skip
        labels = sources.stream_labels(ticks)
        want = meta.get("steps", {}).get(f"{d['participant']}_seed{d['seed']}")
        if labels.size != d["n_steps"] or labels.size != want:
            raise sources.SourceError(
                f"{f.name}: the rebuilt stream has {labels.size} ticks, the run {d['n_steps']} (meta {want})"
            )
        if not same_config:
            _check_label_counts(d, labels, len(config.terrains), f.name, config_digest, meta)
        d["baselines"] = prequential_baselines(labels, len(config.terrains), config.loop.rate_hz)
        f.write_text(to_json(d), encoding="utf-8")
    check = (
        "lengths checked against meta.steps"
        if same_config
        else "config digest differs from the run's; lengths checked against meta.steps and per-terrain "
        "label counts against each net's prequential confusion matrix"
    )
    return {
        "code_commit": git_commit(),
        "command": "exo-daemon eval --rebuild --add-baselines",
        "note": f"computed after the nets' run from the same label streams ({check}); the nets were not re-run",
    }


def _check_label_counts(
    d: dict[str, Any],
    labels: NDArray[np.int64],
    n_terrains: int,
    name: str,
    config_digest: str,
    meta: dict[str, Any],
) -> None:
    """SourceError unless ``labels`` has, per terrain, the labelled ticks of every row sum of the run's
    prequential confusion matrices in ``d`` (each labelled tick is one entry of each)."""
    counts = np.bincount(labels[labels >= 0], minlength=n_terrains).tolist()
    rows = [
        np.asarray(v.get("confusion_prequential", []), dtype=np.int64) for v in d.get("nets", {}).values()
    ]
    if not rows or any(r.shape != (n_terrains, n_terrains) or r.sum(axis=1).tolist() != counts for r in rows):
        raise sources.SourceError(
            f"config digest {config_digest} is not the run's {meta.get('config_digest')} and {name}: the "
            f"rebuilt stream's labels per terrain {counts} are not the run's: pass its --config"
        )


def rebuild(out: Path, baselines: dict[str, Any] | None = None) -> int:
    """Re-render ``report.json``/``report.md`` and the figures of ``out`` from its participants' files.

    The streamed results stay; only the report code runs (``meta.code_commit`` keeps the commit that
    streamed them, ``meta.report_commit`` is the one that rendered this report). ``baselines``: the
    ``meta.baselines_added_by`` entry of :func:`add_baselines`; the figures (nets only) are then kept.
    """
    import json

    from .figures import FIGURES, write_figures
    from .report import build_report, write_report
    from .scoring import ParticipantResult

    try:
        old = json.loads((out / "report.json").read_text(encoding="utf-8"))
        files = sorted((out / "participants").glob("*.json"))
        results = [ParticipantResult.from_dict(json.loads(f.read_text(encoding="utf-8"))) for f in files]
        dataset, terrains, nets, meta = old["dataset"], old["terrains"], list(old["nets"]), old["meta"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        print(f"exo-daemon eval --rebuild: cannot read {out}: {err}", file=sys.stderr)
        return 2
    if not results:
        print(f"exo-daemon eval --rebuild: no participants/*.json in {out}", file=sys.stderr)
        return 2
    meta["report_commit"] = git_commit()
    if baselines is not None:
        meta["baselines_added_by"] = baselines
    report = build_report(results, dataset, terrains, nets, meta)
    if baselines is None:
        names = write_figures(out, results, nets, terrains)
    else:
        names = [f for f in FIGURES if (out / f).is_file()]
    js, md = write_report(out, report, names)
    print(f"rebuilt {js}, {md} and {len(names)} figures from {len(results)} participant files")
    return 0


def rebuild_heldout(out: Path, development: list[str] | None = None) -> int:
    """Re-render a held-out run's report from ``out/participants/*.json`` (runs of several invocations,
    e.g. participants added later, merge here; ``meta.rebuilt_from`` lists the files). ``development``:
    the development participants, if given (else the report's own)."""
    import json

    from .heldout import build_heldout_report, render_heldout_markdown
    from .report import to_json

    files = sorted((out / "participants").glob("*.json"))
    try:
        results = [json.loads(f.read_text(encoding="utf-8")) for f in files]
        old = (
            json.loads((out / "report.json").read_text(encoding="utf-8"))
            if (out / "report.json").exists()
            else {}
        )
        protocol = {str(r["protocol"]) for r in results}
        nets = list(results[0]["nets"]) if results else []
    except (OSError, ValueError, KeyError, TypeError) as err:
        print(f"exo-daemon eval --rebuild: cannot read {out}: {err}", file=sys.stderr)
        return 2
    if not results or len(protocol) != 1:
        print(f"exo-daemon eval --rebuild: need participant files of one protocol in {out}", file=sys.stderr)
        return 2
    meta = dict(old.get("meta", {}))
    meta["rebuilt_from"] = [f.name for f in files]
    meta["report_commit"] = git_commit()
    deployed = old.get("deployed_net", "windowed_latent_gvf" if "windowed_latent_gvf" in nets else nets[0])
    report = build_heldout_report(
        protocol.pop(), results, old.get("dataset", ""), old.get("terrains", []), nets, deployed, meta,
        development or old.get("development", []), old.get("in_sample", []),
    )  # fmt: skip
    (out / "report.json").write_text(to_json(report), encoding="utf-8")
    (out / "report.md").write_text(render_heldout_markdown(report), encoding="utf-8")
    print(f"rebuilt {out / 'report.json'} and report.md from {len(files)} participant files")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    """Run the evaluation the arguments describe; print where the report went."""
    if args.add_baselines and not (args.rebuild and args.protocol == "prequential"):
        print("exo-daemon eval: --add-baselines goes with --rebuild --protocol prequential", file=sys.stderr)
        return 2
    if args.rebuild and args.protocol != "prequential":
        return rebuild_heldout(Path(args.out), args.development)
    if args.rebuild and args.add_baselines:
        try:
            added = add_baselines(Path(args.out), args)
        except (sources.SourceError, ConfigError) as err:
            print(f"exo-daemon eval --add-baselines: {err}", file=sys.stderr)
            return 2
        return rebuild(Path(args.out), added)
    if args.rebuild:
        return rebuild(Path(args.out))
    try:
        if args.seeds < 1 or args.jobs < 1 or (args.max_steps is not None and args.max_steps < 2):
            raise sources.SourceError("--seeds and --jobs must be >= 1, --max-steps >= 2")
        data = data_folder(args)
        config = dataset_config(args)
        nets = _nets(args.nets)
        pids = participants(args, data)
        var_config = None
        if any(n in variant.VARIANT_NETS for n in nets):
            var_config = variant.variant_config(config, variant.overlay(args.variant_config))
    except (sources.SourceError, ConfigError) as err:
        print(f"exo-daemon eval: {err}", file=sys.stderr)
        return 2
    if args.protocol != "prequential":
        return _run_heldout(args, config, nets, pids, data)
    from .figures import write_figures
    from .report import build_report, write_report
    from .runner import make_tasks, run_all

    out = Path(args.out)
    tasks = make_tasks(
        config,
        args.dataset,
        data,
        pids,
        nets,
        args.seeds,
        out,
        args.max_steps,
        args.montage or "full",
        args.scenario,
        var_config,
    )
    started, commit = time.monotonic(), git_commit()  # the code as it streams, not as it ends
    results, failures = run_all(tasks, min(args.jobs, len(tasks)), args.scheduler)
    for key, why in failures.items():
        print(f"exo-daemon eval: participant {key} failed: {why}", file=sys.stderr)
    if not results:
        print("exo-daemon eval: no participant could be evaluated", file=sys.stderr)
        return 1
    meta = {
        "config_digest": digest(config),
        "gvf_gammas": [g.gamma for g in config.gvf.groups],
        "variant_config_digest": None if var_config is None else digest(var_config),
        "variant_gvf_gammas": None if var_config is None else [g.gamma for g in var_config.gvf.groups],
        "montage": config.montage.name,
        "scenario": args.scenario if args.dataset == "synthetic" else None,
        "data": data or None,
        "steps": {f"{r.participant}_seed{r.seed}": r.n_steps for r in results},
        "failures": failures,
        "deployed_net": config.policy.net,
        "jobs": min(args.jobs, len(tasks)),
        "code_commit": commit,
        "wall_s": round(time.monotonic() - started, 1),
    }
    report = build_report(results, args.dataset, config.terrains, nets, meta)
    names = write_figures(out, results, nets, config.terrains)
    js, md = write_report(out, report, names)
    for net in nets:
        n = report["nets"][net]
        print(
            f"{net:>11}: end-of-training {100 * n['final_accuracy']['mean']:.1f} %, "
            f"prequential {100 * n['prequential_accuracy']['mean']:.1f} %, int8 agreement "
            f"{100 * n['int8_agreement']:.1f} %"
        )
    print(f"Kruskal-Wallis p = {report['stats']['kruskal_p']:.3g}; wrote {js}, {md} and {len(names)} figures")
    return 1 if failures else 0


def _print_changes(report: dict[str, Any]) -> None:
    """The deployed net's change figures and headline, one line each."""

    def pct(v: float) -> str:
        return f"{100 * v:.1f} %" if np.isfinite(v) else "—"

    def num(v: float, unit: str = "") -> str:
        return f"{v:.2f}{unit}" if np.isfinite(v) else "—"

    e = report["nets"][report["deployed_net"]]
    for part in ("heldout", "gate"):
        t = {k: v["mean"] for k, v in e[part].get("transitions", {}).items()}
        if t:
            print(f"{report['deployed_net'] + ' ' + ('votes' if part == 'heldout' else 'gate'):>28}: "
                  f"latency {num(t['latency_s_median'], ' s')}, by 2nd contact {pct(t['by_second_contact'])}, "
                  f"within 0.5 s {pct(t['within_0_5_s'])}, never reached {pct(t['never_reached'])}, false "
                  f"switches/min steady {num(t['false_switches_per_min_steady'])}, at changes "
                  f"{num(t['false_switches_per_min_transition'])}")  # fmt: skip
    hl = report["headline"]
    print(f"headline accuracy: {pct(hl['accuracy']['never_used'])} over never-used {hl['never_used']}, "
          f"{pct(hl['accuracy']['all'])} over all"
          + (f" (in-sample: {report['in_sample']})" if report["in_sample"] else ""))  # fmt: skip


HELDOUT_DEFAULT_NETS = ("control", "input_gvf", "latent_gvf", "windowed_latent_gvf")


def _frozen_nets(
    args: argparse.Namespace, config: Config, nets: list[str], pids: list[str]
) -> tuple[list[str], list[str]]:
    """The nets ``--protocol frozen`` decides with: ``--nets`` if given, else every net the ``--init``
    model holds; the model is read and checked against ``config`` here (montage, shaping, and the
    deployed net's ``policy.members``), before any data are loaded.
    Also the participants of ``pids`` the model was trained on (its header's ``participants``, of the
    same dataset): refused unless ``--allow-in-sample``."""
    import dataclasses

    from exo_daemon.model import check_compatible, check_members, load_model

    if not args.init:
        raise sources.SourceError("--protocol frozen needs --init MODEL")
    model = load_model(args.init)
    check_compatible(model, config)
    trained = {str(p) for p in model.header.get("participants", [])}
    same_data = model.trained_on in ("", args.dataset)
    in_sample = [p for p in pids if p in trained] if same_data else []
    if in_sample and not args.allow_in_sample:
        many = len(in_sample) > 1
        raise sources.SourceError(
            f"--protocol frozen: model {model.path} was trained on participant{'s' if many else ''} "
            f"{', '.join(in_sample)}: not held out (--allow-in-sample scores {'them' if many else 'it'}, "
            "marked in-sample)"
        )
    nets = _model_nets(args, model, nets)
    deployed = deployed_net(nets, config.policy.net)  # as each participant's task will deploy it
    check_members(model, dataclasses.replace(config, policy=dataclasses.replace(config.policy, net=deployed)))  # type: ignore[arg-type]
    return nets, in_sample


def _model_nets(args: argparse.Namespace, model: Model, nets: list[str]) -> list[str]:
    held = [n for n in model.header.get("nets", []) if n in ALL_NETS]
    if args.nets == ",".join(ALL_NETS):  # not given
        if not held:
            raise ModelError(f"model {model.path}: holds no policy net")
        nets = held
    missing = [n for n in nets if n not in held]
    if missing:
        raise sources.SourceError(
            f"--nets: model {model.path} holds no {missing} net (it has {held}); leave --nets out to "
            "decide with the model's own nets"
        )
    return nets


def _run_heldout(
    args: argparse.Namespace, config: Config, nets: list[str], pids: list[str], data: str
) -> int:
    """``--protocol split|lopo|frozen``: tasks, report.json and report.md in ``--out``."""
    import dataclasses

    from .heldout import (
        NO_BASELINES,
        build_heldout_report,
        make_heldout_tasks,
        render_heldout_markdown,
        run_heldout,
    )
    from .report import to_json

    if args.nets == ",".join(ALL_NETS):  # not given: the paper's three and the deployed windowed net
        nets = list(HELDOUT_DEFAULT_NETS)
    if any(n in variant.VARIANT_NETS for n in nets):
        print(f"exo-daemon eval: --protocol {args.protocol} runs one pipeline; drop {variant.VARIANT_NETS}",
              file=sys.stderr)  # fmt: skip
        return 2
    in_sample: list[str] = []
    if args.protocol == "frozen":
        try:
            nets, in_sample = _frozen_nets(args, config, nets, pids)
        except (sources.SourceError, ModelError) as err:
            print(f"exo-daemon eval: {err}", file=sys.stderr)
            return 2
    if args.protocol == "lopo" and len(pids) < 2:
        print("exo-daemon eval: lopo needs at least two participants", file=sys.stderr)
        return 2
    deployed = deployed_net(nets, config.policy.net)
    config = dataclasses.replace(config, policy=dataclasses.replace(config.policy, net=deployed))  # type: ignore[arg-type]
    out = Path(args.out)
    tasks = make_heldout_tasks(
        args.protocol, config, args.dataset, data, pids, nets, args.seeds, out, args.max_steps,
        args.montage or "full", args.scenario, args.init or "", args.lopo_pool,
    )  # fmt: skip
    started, commit = time.monotonic(), git_commit()
    results, failures, stage_wall = run_heldout(tasks, min(args.jobs, len(tasks)), args.scheduler)
    for key, why in failures.items():
        print(f"exo-daemon eval: participant {key} failed: {why}", file=sys.stderr)
    if not results:
        print("exo-daemon eval: no participant could be evaluated", file=sys.stderr)
        return 1
    meta = {
        "config_digest": digest(config), "montage": config.montage.name, "data": data or None,
        "scenario": args.scenario if args.dataset == "synthetic" else None, "init": args.init,
        "failures": failures, "jobs": min(args.jobs, len(tasks)), "scheduler": args.scheduler,
        "stage_wall_s": stage_wall,
        "code_commit": commit,
        "wall_s": round(time.monotonic() - started, 1),
    }  # fmt: skip
    report = build_heldout_report(
        args.protocol, results, args.dataset, config.terrains, nets, deployed, meta,
        args.development, in_sample,
    )  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.json").write_text(to_json(report), encoding="utf-8")
    (out / "report.md").write_text(render_heldout_markdown(report), encoding="utf-8")
    for net in report["nets"]:  # the nets, then the no-GVF row (lopo, split)
        h = report["nets"][net]["heldout"]
        print(f"{net:>20}: held out {100 * h['accuracy']['mean']:.1f} % (balanced "
              f"{100 * h['balanced_accuracy']['mean']:.1f} %, steady state "
              f"{100 * h['steady_state_accuracy']['mean']:.1f} %), gate {100 * report['nets'][net]['gate']['accuracy']:.1f} %")  # fmt: skip
    for base, e in report["baselines"].items():
        print(f"{'baseline ' + base:>20}: {100 * e['accuracy']['mean']:.1f} % (balanced "
              f"{100 * e['balanced_accuracy']['mean']:.1f} %, steady state {100 * e['steady_state_accuracy']['mean']:.1f} %)")  # fmt: skip
    if not report["baselines"]:
        print(NO_BASELINES.get(args.protocol, "no baselines in this run"))
    _print_changes(report)
    print(f"wrote {out / 'report.json'} and {out / 'report.md'} in {meta['wall_s']} s")
    return 1 if failures else 0
