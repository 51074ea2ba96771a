"""The options ``exo-daemon train`` and ``exo-daemon eval`` share: which recordings, read how, run where.

Both commands read participants through :mod:`exo_daemon.evaluation.sources` with the dataset's packaged
config (docs/datasets.md); these helpers turn the shared options into that config, data folder and
participant list, so the two commands cannot drift apart.
"""

from __future__ import annotations

import argparse
import os
import subprocess
from pathlib import Path

from exo_daemon.config import Config, load_config, packaged_config
from exo_daemon.datasets.errors import SourceError
from exo_daemon.datasets.hugadb import MONTAGES
from exo_daemon.evaluation import sources

HUGADB_ENV = "EXO_HUGADB"  # the HuGaDB folder when --data is not given (scripts/fetch-hugadb.sh fetches it)
MONTAGE_HELP = "HuGaDB montage (--dataset hugadb, or logs recorded from HuGaDB; default full)"


def add_recording_options(p: argparse.ArgumentParser) -> None:
    """``--dataset --data --montage --config --participants --scenario --max-steps``."""
    p.add_argument("--dataset", required=True, choices=sources.DATASETS)
    p.add_argument("--data", metavar="DIR", help=f"dataset folder (hugadb default: ${HUGADB_ENV})")
    p.add_argument("--montage", choices=MONTAGES, help=MONTAGE_HELP)
    p.add_argument("--config", metavar="PATH", help="a config file instead of the dataset's packaged one")
    p.add_argument("--participants", nargs="+", metavar="ID", help="participant ids (default: all)")
    p.add_argument("--scenario", default=sources.DEFAULT_SCENARIO, help="firmware_sim scenario (synthetic)")
    p.add_argument("--max-steps", type=int, metavar="N", help="at most N ticks per participant")


def add_executor_options(p: argparse.ArgumentParser, jobs_help: str) -> None:
    """``--jobs N`` local worker processes (default 2) or ``--scheduler ADDRESS`` of a Dask cluster."""
    p.add_argument("--jobs", type=int, default=2, help=f"{jobs_help} (default 2)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="send the tasks to this Dask distributed scheduler (tcp://host:port) instead of --jobs",
    )


def data_folder(args: argparse.Namespace) -> str:
    """``--data``; for hugadb without it, ``$EXO_HUGADB``; "" for ``synthetic``; SourceError if none is given."""
    data = args.data or (os.environ.get(HUGADB_ENV, "") if args.dataset == "hugadb" else "")
    if args.dataset == "hugadb" and not data:
        raise SourceError(
            f"--dataset hugadb needs --data DIR or {HUGADB_ENV}=DIR (bash scripts/fetch-hugadb.sh DIR fetches it)"
        )
    if args.dataset != "synthetic" and not data:
        raise SourceError(f"--dataset {args.dataset} needs --data DIR")
    return str(data)


def dataset_config(args: argparse.Namespace) -> Config:
    """``--config``, else the csv folder's montage.yaml, else the dataset's (and montage's) packaged config."""
    if args.montage and args.dataset in ("synthetic", "csv"):
        raise SourceError(
            f"--montage is HuGaDB's (hugadb, logs); --dataset {args.dataset} has its own montage "
            + ("(the folder's montage.yaml, docs/datasets.md)" if args.dataset == "csv" else "(the paper's)")
        )
    if args.config:
        return load_config(args.config)
    if args.dataset == "csv":  # the folder's own montage.yaml (docs/datasets.md)
        from exo_daemon.datasets.csv_recordings import load_montage

        return load_montage(args.data or "")
    if args.dataset == "hugadb" or (args.dataset == "logs" and args.montage):
        return packaged_config(f"hugadb_{args.montage or 'full'}")
    return packaged_config("default")


def participants(args: argparse.Namespace, data: str) -> list[str]:
    """``--participants`` (comma- or space-separated), checked against the dataset's; default: all."""
    requested = [p for item in args.participants or () for p in item.split(",") if p]
    if args.dataset == "synthetic" and requested:
        if not all(p.isdigit() for p in requested):
            raise SourceError(f"synthetic participant ids are numbers; got {requested}")
        return requested
    return sources.check_participants(requested, sources.list_participants(args.dataset, data))


def _git(*args: str) -> str | None:
    try:
        res = subprocess.run(
            ["git", *args], cwd=Path(__file__).parent, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def git_commit() -> str | None:
    """The commit of the checkout this package runs from (reports say which code made them), if any;
    suffixed ``+modified`` when the code (``exo_daemon/``, ``firmware_sim/``) differs from it."""
    commit = _git("rev-parse", "HEAD")
    if not commit:
        return None
    changed = _git("status", "--porcelain", "--untracked-files=no", "--", ":/exo_daemon", ":/firmware_sim")
    return commit + ("+modified" if changed else "")
