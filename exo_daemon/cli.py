"""The ``exo-daemon`` command line: one subcommand per job."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence


def _bench(args: argparse.Namespace) -> int:
    from exo_daemon.bench import format_table, run_full_bench, write_json
    from exo_daemon.config import ConfigError, default_config, load_config

    try:
        config = load_config(args.config) if args.config else default_config()
    except ConfigError as err:
        print(f"exo-daemon bench: {args.config}: {err}", file=sys.stderr)
        return 2
    from exo_daemon.model import PAPER_MODEL, ModelError

    init = (
        args.init
        if args.init is not None
        else (config.policy.init or (PAPER_MODEL if not args.config else ""))
    )
    try:
        result = run_full_bench(config, n=args.ticks, realtime_s=args.realtime_seconds, init=init)
    except ModelError as err:
        print(f"exo-daemon bench: --init {init}: {err}", file=sys.stderr)
        return 2
    print(format_table(result))
    if args.json:
        write_json(result, args.json)
        print(f"wrote {args.json}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from exo_daemon.evaluation.pages import project_readme, write_pages

    root = Path(args.results)
    pages = [Path(p) for p in args.page] or [p for p in (project_readme(root),) if p is not None]
    return write_pages(root, pages, check=args.check)


def _check_config(args: argparse.Namespace) -> int:
    from exo_daemon.config import ConfigError, digest, load_config

    try:
        config = load_config(args.path)
    except ConfigError as err:
        print(f"{args.path}: {err}", file=sys.stderr)
        return 2
    print(
        f"{args.path}: OK — montage {config.montage.name!r} ({len(config.montage.signals)} signals), "
        f"{len(config.terrains)} terrains, net {config.policy.net}, digest {digest(config)[:12]}"
    )
    return 0


def _run(args: argparse.Namespace) -> int:
    from exo_daemon.daemon.run import run_service

    return run_service(args.config, init=args.init, record=args.record)


def _demo(args: argparse.Namespace) -> int:
    from exo_daemon.daemon.demo import run_demo
    from exo_daemon.model import ModelError
    from exo_daemon.zenoh_link.session import ZenohLinkError, check_endpoint

    if not args.seconds > 0:
        print(f"exo-daemon demo: --seconds must be a positive number; got {args.seconds:g}", file=sys.stderr)
        return 2
    if not args.warmup_seconds >= 0:
        print(f"exo-daemon demo: --warmup-seconds must be 0 or more; got {args.warmup_seconds:g}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        if args.listen is not None:
            check_endpoint(args.listen, "listen")
        run_demo(
            seconds=args.seconds,
            json_path=args.json,
            participant=args.participant,
            warmup_s=args.warmup_seconds,
            init=args.init,
            listen=args.listen,
            record=args.record,
        )
    except ZenohLinkError as err:  # e.g. --listen on a port in use
        print(f"exo-daemon demo: {err}", file=sys.stderr)
        return 2
    except ModelError as err:  # an explicit --init that cannot be used stops the run before it starts
        print(f"exo-daemon demo: --init: {err}", file=sys.stderr)
        return 2
    return 0


def _soak(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from exo_daemon.reliability.soak import format_soak, run_soak

    result = run_soak(args.minutes, seed=args.seed, busy=not args.no_busy)
    extra = [f"--seed {args.seed}"] * bool(args.seed) + ["--no-busy"] * args.no_busy
    result["command"] = " ".join(["exo-daemon soak", f"--minutes {args.minutes:g}", *extra])
    print(format_soak(result))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


def _replay(args: argparse.Namespace) -> int:
    from exo_daemon.daemon.run import replay_log

    return replay_log(
        args.log, args.config, lockstep=args.lockstep, json_path=args.json, init=args.init, strict=args.strict
    )


def _record_summary(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from exo_daemon.recording.reader import RecordingError
    from exo_daemon.recording.summary import record_summary

    try:
        summary, text = record_summary(args.session, args.png)
    except RecordingError as err:
        print(f"exo-daemon record-summary: {err}", file=sys.stderr)
        return 2
    print(text)
    if args.png:
        print(f"wrote {args.png}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="exo-daemon",
        description="Adaptive terrain controller for lower-limb exoskeletons: GVF predictions (true online "
        "TD(λ) over selective Kanerva coding) feed an int8 Latent-GVF policy that learns from the user's "
        "own mode selections; modes are published over Zenoh.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("bench", help="benchmark the learning core on the paper's configuration")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    p.add_argument("--config", metavar="PATH", help="a config file instead of the packaged default")
    p.add_argument("--ticks", type=int, default=2000, help="timed ticks per stage (default 2000)")
    p.add_argument(
        "--init",
        metavar="MODEL",
        help="start from this model, as a device does (default: the config's policy.init; with the packaged "
        "config, the shipped packaged:paper_synthetic the demo starts from); '' starts untrained",
    )
    p.add_argument(
        "--realtime-seconds",
        type=float,
        default=120.0,
        help="length of each real-time run (idle, then the other core busy) with end-to-end Zenoh latency; "
        "0 skips them (default 120)",
    )
    p.set_defaults(func=_bench)

    p = sub.add_parser(
        "run", help="run the service (systemd: Type=notify) on the configured CAN bus and Zenoh"
    )
    p.add_argument("--config", metavar="PATH", required=True, help="the YAML config (see check-config)")
    p.add_argument(
        "--init",
        metavar="MODEL",
        help="start from this model when no checkpoint exists (overrides policy.init)",
    )
    p.add_argument(
        "--record",
        metavar="DIR",
        help="record the session into DIR as MCAP: every CAN frame and every tick (docs/recording.md)",
    )
    p.set_defaults(func=_run)

    p = sub.add_parser(
        "demo",
        help="simulated sensor nodes + the daemon + a Zenoh subscriber on loopback; shows it learn",
        description="Runs firmware_sim on a python-can virtual bus, the daemon's real 33 Hz loop and a Zenoh "
        "subscriber (peers on 127.0.0.1, no multicast). The daemon starts from the shipped population model "
        "(trained on other simulated participants); live, the user's selections reach the daemon at first, "
        "then they are withheld (the last four terrain changes of a long enough run) and the controller decides "
        "on its own; "
        "the live line shows each switch and whether it came at a foot contact.",
    )
    p.add_argument("--seconds", type=float, default=90.0, help="how long to run (default 90)")
    p.add_argument("--json", metavar="PATH", help="also write the summary as JSON to PATH")
    p.add_argument("--participant", type=int, default=0, help="simulated participant number (default 0)")
    p.add_argument(
        "--warmup-seconds",
        type=float,
        default=180.0,
        help="simulated seconds of the same participant learned in lockstep before the live run, on top of "
        "the model (the user having worn the exo before; default 180, 0: the model alone)",
    )
    p.add_argument(
        "--init",
        metavar="MODEL",
        default="packaged:paper_synthetic",
        help="the model to start from (default: the shipped packaged:paper_synthetic; '' starts untrained)",
    )
    p.add_argument(
        "--listen",
        metavar="ENDPOINT",
        help="the daemon's Zenoh endpoint, e.g. tcp/127.0.0.1:7447 (default: a free loopback port; printed)",
    )
    p.add_argument(
        "--record",
        metavar="DIR",
        help="record the session into DIR as MCAP: every CAN frame and every tick (docs/recording.md)",
    )
    p.set_defaults(func=_demo)

    p = sub.add_parser(
        "soak",
        help="long real-time run with learning, random injected faults and the other core busy",
        description="The demo's assembly at 33 Hz with learning, firmware_sim injecting random faults from "
        "a seeded schedule, checkpoints, and a busy process on the other core. Reports deadline misses, max "
        "tick time, RSS growth and the faults injected, seen and recovered (docs/reliability.md).",
    )
    p.add_argument("--minutes", type=float, default=10.0, help="how long to run (default 10)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault schedule (default 0)")
    p.add_argument("--no-busy", action="store_true", help="leave the other core idle")
    p.set_defaults(func=_soak)

    p = sub.add_parser("replay", help="replay a recorded CAN log (.blf/.asc/.csv/...) through the daemon")
    p.add_argument("log", metavar="LOG")
    p.add_argument("--config", metavar="PATH", help="config (default: packaged paper config)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="feed the ingest directly, as fast as possible and deterministic (else: onto the configured bus "
        "at recorded timing)",
    )
    p.add_argument("--json", metavar="PATH", help="lockstep: write the summary as JSON to PATH")
    p.add_argument(
        "--init",
        metavar="MODEL",
        help="lockstep: start from this model (packaged:NAME or a path; overrides the config's policy.init; "
        "default: the config's, with the packaged config none, so untrained); refused before the replay if "
        "the config cannot use it",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse a log that ended early (a cut .blf or .asc) instead of replaying what it holds",
    )
    p.set_defaults(func=_replay)

    p = sub.add_parser(
        "record-summary",
        help="what a recorded session holds: duration, ticks, drops, switches, faults (docs/recording.md)",
    )
    p.add_argument("session", metavar="SESSION.mcap")
    p.add_argument("--png", metavar="OUT", help="also plot mode and terrain probabilities over time to OUT")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON to PATH")
    p.set_defaults(func=_record_summary)

    p = sub.add_parser("check-config", help="validate a config file and say what it holds")
    p.add_argument("path", metavar="PATH")
    p.set_defaults(func=_check_config)

    p = sub.add_parser(
        "report",
        help="write the results pages from the committed report.json and bench.json files",
        description="Re-renders every run's report.md under RESULTS from its report.json, and the generated "
        "blocks (<!-- generated: NAME --> ... <!-- /generated -->) of RESULTS/README.md and of the project's "
        "README.md.",
    )
    p.add_argument("results", metavar="RESULTS", help="the results folder, e.g. docs/results")
    p.add_argument(
        "--page",
        action="append",
        default=[],
        metavar="PATH",
        help="a page to fill besides RESULTS/README.md (default: the README.md beside the pyproject.toml "
        "above RESULTS)",
    )
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a page would change")
    p.set_defaults(func=_report)

    from exo_daemon.evaluation.cli import add_eval_parser
    from exo_daemon.training_cli import add_train_parser

    add_train_parser(sub)

    add_eval_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
