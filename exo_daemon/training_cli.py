"""``exo-daemon train``: a population-trained model from labelled recordings (docs/models.md).

    exo-daemon train --dataset synthetic|hugadb|logs|csv --data DIR --out MODEL [--montage full|acc_emg]
                     [--config PATH] [--participants 01 02 ...] [--nets NET,...] [--seed N]

Streams every participant's recording through the label-free stages (each from the fresh GVFs, in
parallel: --jobs local processes or a Dask --scheduler), trains the policy nets offline on all labelled
ticks, fills their replay buffers with a class-balanced sample, builds the int8 nets and writes one
safetensors model file. Exit status: 0 written, 2 bad arguments or unreadable data.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from exo_daemon.cli_options import (
    add_executor_options,
    add_recording_options,
    data_folder,
    dataset_config,
    git_commit,
    participants,
)
from exo_daemon.config import ConfigError, to_mapping
from exo_daemon.datasets.errors import SourceError
from exo_daemon.runtime import flushed_denormals

MODEL_SUFFIX = ".safetensors"


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register the ``train`` subcommand."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "train",
        help="train a model (GVFs and policy nets) offline on labelled participants",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    add_recording_options(p)
    p.add_argument("--out", metavar="MODEL", required=True, help=f"the model file to write ({MODEL_SUFFIX})")
    p.add_argument("--nets", help="comma-separated nets to train (default: the config's policy.net)")
    p.add_argument("--seed", type=int, default=0, help="offset of the policy's random seeds (default 0)")
    add_executor_options(p, "worker processes for the label-free stages")
    p.set_defaults(func=run_train)
    return p


@flushed_denormals()
def run_train(args: argparse.Namespace) -> int:
    """Train and write the model the arguments describe."""
    from exo_daemon.evaluation.executor import run_tasks
    from exo_daemon.evaluation.heldout import HeldoutTask, sense_task
    from exo_daemon.evaluation.runner import with_seed
    from exo_daemon.model import save_model
    from exo_daemon.pipeline import Pipeline
    from exo_daemon.policy.nets import NET_KINDS, deployed_net
    from exo_daemon.training import train

    try:
        data = data_folder(args)
        if args.jobs < 1:
            raise SourceError("--jobs must be >= 1")
        config = dataset_config(args)
        nets = [n.strip() for n in (args.nets or config.policy.net).split(",") if n.strip()]
        bad = [n for n in nets if n not in NET_KINDS]
        if bad:
            raise SourceError(f"--nets: unknown {bad}; allowed: {', '.join(NET_KINDS)}")
        deployed = deployed_net(nets, config.policy.net)
        nets = [deployed, *(n for n in nets if n != deployed)]
        config = dataclasses.replace(config, policy=dataclasses.replace(config.policy, net=deployed))  # type: ignore[arg-type]
        pids = participants(args, data)
    except (SourceError, ConfigError) as err:
        print(f"exo-daemon train: {err}", file=sys.stderr)
        return 2
    started = time.monotonic()
    mapping = to_mapping(config)
    tasks = [
        HeldoutTask("sense", mapping, args.dataset, data, p, (), 0, (), "", args.max_steps,
                    args.montage or "full", args.scenario)
        for p in pids
    ]  # fmt: skip
    done, failed = run_tasks(
        sense_task,
        tasks,
        None,
        args.jobs,
        args.scheduler,
        desc="label-free stages",
        name=lambda t: t.participant,
    )
    if failed:
        for i, why in sorted(failed.items()):
            print(f"exo-daemon train: participant {pids[i]}: {why}", file=sys.stderr)
        return 2
    recs = [done[i] for i in range(len(tasks))]
    total = sum(r.labels.size for r in recs)
    config = with_seed(config, args.seed, prototypes=False)
    pipe = Pipeline(config, nets=tuple(nets))
    opts = config.training
    try:
        steps = train(config, recs, pipe, opts, args.seed)
    except ValueError as err:
        print(f"exo-daemon train: {err}", file=sys.stderr)
        return 2
    info = {
        "trained_on": args.dataset,
        "participants": pids,
        "ticks": total,
        "labelled_ticks": int(sum((r.labels >= 0).sum() for r in recs)),
        "scenario": args.scenario if args.dataset == "synthetic" else None,
        "fit": dataclasses.asdict(opts),
        "optimizer_steps": steps,
        "seed": args.seed,
        "code_commit": git_commit(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    out = save_model(Path(args.out), pipe, info)
    print(
        f"wrote {out}: nets {', '.join(nets)} trained on {len(pids)} {args.dataset} participants "
        f"({total} ticks) in {time.monotonic() - started:.0f} s"
    )
    return 0
