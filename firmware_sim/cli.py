"""``firmware-sim``: run the simulated sensor nodes onto a bus, or record them to a log file.

``firmware-sim run --interface virtual|socketcan --channel vcan0 --scenario NAME --participant N
[--fault KIND:key=value,...]``; ``firmware-sim record ... --out FILE`` (.blf/.asc/.csv/.log via
``can.Logger``, simulation timestamps, no bus). ``convert`` comes from :mod:`firmware_sim.convert`
when that module exists.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import can
import yaml

from exo_daemon.canbus.ingest import open_bus
from exo_daemon.canbus.replay import check_log_path
from exo_daemon.config import Config, ConfigError, default_config, load_config

from .scenario import packaged_scenarios
from .sender import send_ticks
from .session import sim_session


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scenario", default="default", help=f"packaged ({', '.join(packaged_scenarios())}) or a YAML path"
    )
    p.add_argument("--participant", type=int, default=0, help="participant number (seeds the person)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and faults")
    p.add_argument("--fault", action="append", default=[], help="KIND[:key=value,...], repeatable")
    p.add_argument("--labels", choices=("always", "sometimes", "never"), default="always")
    p.add_argument("--config", default=None, help="daemon config YAML (montage, terrains, DBC)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")


def frames_from_args(args: argparse.Namespace, t0: float) -> Iterator[list[can.Message]]:
    """The frames of every tick the arguments describe."""
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be a positive number of seconds; got {args.duration:g}")
    config: Config = load_config(args.config) if args.config else default_config()
    session = sim_session(
        args.scenario, args.participant, args.fault, args.labels, args.seed, config, args.duration, t0
    )
    return (frames for _, frames in session)


def run(args: argparse.Namespace) -> int:
    """Send onto a live bus at 33 Hz (or as fast as possible with ``--fast``)."""
    frames = frames_from_args(args, t0=time.time())
    with open_bus(args.interface, args.channel, args.bitrate) as bus:
        stats = send_ticks(bus, frames, realtime=not args.fast)
    print(f"ticks={stats.ticks} sent={stats.sent} send_errors={stats.send_errors} late={stats.late_ticks}")
    return 0


def record(args: argparse.Namespace) -> int:
    """Write the frames to a log file, stamped in simulation time from ``--t0``; only formats that
    ``exo-daemon replay`` reads back (checked before anything is simulated or written)."""
    check_log_path(args.out)
    ticks = frames_from_args(args, t0=args.t0)
    n = 0
    with can.Logger(str(Path(args.out))) as logger:
        for frames in ticks:
            for msg in frames:
                logger.on_message_received(msg)
                n += 1
    print(f"wrote {n} frames to {args.out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argparse tree (``run``, ``record``, and ``convert`` if :mod:`firmware_sim.convert` exists)."""
    parser = argparse.ArgumentParser(prog="firmware-sim", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="send simulated sensor frames onto a CAN bus")
    p.add_argument("--interface", default="virtual", help="python-can interface (virtual, socketcan, ...)")
    p.add_argument("--channel", default="exo")
    p.add_argument("--bitrate", type=int, default=1_000_000)
    p.add_argument("--fast", action="store_true", help="do not pace at 33 Hz")
    _common(p)
    p.set_defaults(func=run)
    p = sub.add_parser("record", help="write simulated sensor frames to a python-can log file")
    p.add_argument("--out", required=True, help="FILE.blf | .asc | .csv | .log | .trc | .db | .mf4 (.gz too)")
    p.add_argument("--t0", type=float, default=0.0, help="timestamp of the first tick (s)")
    _common(p)
    p.set_defaults(func=record)
    if importlib.util.find_spec("firmware_sim.convert") is not None:
        importlib.import_module("firmware_sim.convert").add_convert_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; bad arguments or inputs give a one-line error and exit status 2."""
    logging.basicConfig(level=logging.WARNING)
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, ConfigError, OSError, can.CanError, yaml.YAMLError) as exc:
        print(f"firmware-sim: error: {_one_line(exc, args)}", file=sys.stderr)
        return 2


def _one_line(exc: BaseException, args: argparse.Namespace) -> str:
    """The error on one line, naming the scenario file when the error came from reading it."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    config = getattr(args, "config", None)
    if isinstance(exc, ConfigError) and config and config not in text:
        return f"{config}: {text}"
    scenario = getattr(args, "scenario", "")
    if isinstance(exc, yaml.YAMLError | UnicodeDecodeError) and scenario and scenario not in text:
        what = "not valid YAML" if isinstance(exc, yaml.YAMLError) else "not UTF-8 text"
        return f"{scenario}: {what}: {text}"
    return text


if __name__ == "__main__":
    raise SystemExit(main())
