"""Stream participants through the daemon's own :class:`~exo_daemon.pipeline.Pipeline` (paper §Methods).

Each participant's recording is streamed once, in order, tick by tick, exactly as the daemon runs it:
the nets listed train side by side on the same GVF predictions; every tick is decided by each int8 net
before that tick's label is learned (test-then-train). At the end, each final int8 net decides every
tick of the recording again (end-of-training accuracy, paper §Results). Beside the nets, on the same
ticks, the label-only rows of :func:`.protocols.prequential_baselines`. Participants (× seeds) are
independent tasks for :func:`.executor.run_tasks` (local worker processes or a Dask scheduler); a task
returns its scores as JSON text, written to ``participants/<id>_seed<k>.json`` as it arrives.

Nets of :data:`.variant.VARIANT_NETS` run in a second pipeline under the variant config (their own GVF
timescales), on the same ticks; the GVF scores and figures come from the dataset config's pipeline.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from exo_daemon.config import Config, to_mapping
from exo_daemon.config.loader import from_mapping
from exo_daemon.pipeline import Pipeline
from exo_daemon.policy.ensemble import PolicyUnit

from . import protocols, sources
from .executor import run_tasks, write_participant
from .scoring import ParticipantResult, StreamRecord, score_stream
from .variant import VARIANT_NETS

Progress = Callable[[int], None]


def with_seed(config: Config, seed: int, prototypes: bool = True) -> Config:
    """The config with every random seed (prototypes, net init, replay) offset by ``seed``.

    ``prototypes=False`` keeps the SKC prototypes (the label-free stages) and offsets only the policy's
    seeds: the held-out protocols' seeds repeat the policy's training on the same sensed recordings.
    """
    if seed == 0:
        return config
    skc = dataclasses.replace(config.skc, seed=config.skc.seed + seed) if prototypes else config.skc
    return dataclasses.replace(
        config,
        skc=skc,
        policy=dataclasses.replace(config.policy, seed=config.policy.seed + seed),
        learner=dataclasses.replace(config.learner, seed=config.learner.seed + seed),
    )


def _pipelines(
    config: Config, nets: Sequence[str], seed: int, variant: Config | None
) -> list[tuple[Pipeline, tuple[str, ...]]]:
    """(pipeline, the nets it scores): the dataset config's first, then the variant config's, if any."""
    base = tuple(n for n in nets if n not in VARIANT_NETS)
    extra = tuple(n for n in nets if n in VARIANT_NETS)
    if extra and variant is None:
        raise ValueError(f"nets {list(extra)} need a variant config")
    out = [(Pipeline(with_seed(config, seed), nets=base, with_fp32=True), base)] if base else []
    if extra and variant is not None:
        out += [(Pipeline(with_seed(variant, seed), nets=extra, with_fp32=True), extra)]
    return out


def stream(
    config: Config,
    ticks: sources.TickSource,
    nets: Sequence[str],
    seed: int = 0,
    progress: Progress | None = None,
    variant: Config | None = None,
) -> StreamRecord:
    """One pass of a participant's recording through the pipeline(s); everything the scores need."""
    pipes = _pipelines(config, nets, seed, variant)
    main = pipes[0][0]
    n_t = ticks.steps
    labels = np.full(n_t, -1, dtype=np.int64)
    inputs = [
        (np.zeros((n_t, len(p.config.montage.signals))), np.zeros((n_t, p.gvfs.n_gvfs))) for p, _ in pipes
    ]
    windowed = [np.zeros((n_t, p.windows.size if p.uses_windows else 0)) for p, _ in pipes]
    live = {n: np.zeros(n_t, dtype=np.int64) for n in nets}
    live_fp32 = {n: np.zeros(n_t, dtype=np.int64) for n in nets}
    for t, (sample_set, label) in enumerate(ticks):
        labels[t] = -1 if label is None else label
        for (pipe, names), (states, predictions), win in zip(pipes, inputs, windowed, strict=True):
            res = pipe.step(sample_set, label)
            states[t], predictions[t], win[t] = res.state, res.predictions, res.windowed
            for n in names:
                live[n][t] = int(np.argmax(res.net_probs[n]))
                live_fp32[n][t] = int(np.argmax(res.net_probs_fp32[n]))
        if progress is not None and (t + 1) % 100 == 0:
            progress(100)
    if progress is not None:
        progress(n_t % 100)
    final: dict[str, np.ndarray] = {}
    for (pipe, names), (sts, preds), win in zip(pipes, inputs, windowed, strict=True):

        def rows(u: PolicyUnit, s: np.ndarray = sts, p: np.ndarray = preds, w: np.ndarray = win) -> tuple:
            return (w if u.windowed else s), p

        for n in names:
            final[n] = np.argmax(pipe.batch_probs(n, rows)[0], axis=1).astype(np.int64)
    states, predictions = inputs[0]
    config = main.config
    return StreamRecord(
        participant=ticks.participant,
        seed=seed,
        labels=labels,
        states=states,
        predictions=predictions,
        gammas=np.repeat([g.gamma for g in config.gvf.groups], len(config.montage.signals)),
        signal_names=config.montage.names,
        n_terrains=len(config.terrains),
        decisions=live,
        decisions_fp32=live_fp32,
        final_decisions=final,
    )


@dataclass(frozen=True, slots=True)
class Task:
    """One worker job: plain data only (the config travels as its YAML mapping)."""

    config: dict[str, Any]
    dataset: str
    data: str
    participant: str
    seed: int
    nets: tuple[str, ...]
    out: str
    max_steps: int | None = None
    montage: str = "full"
    scenario: str = sources.DEFAULT_SCENARIO
    variant: dict[str, Any] | None = None  # the variant config's YAML mapping (VARIANT_NETS only)


def run_task(task: Task, _shared: Any = None) -> str:
    """Stream and score one participant × seed; returns the result as JSON text."""
    from .report import to_json

    config = from_mapping(Config, task.config)
    variant = None if task.variant is None else from_mapping(Config, task.variant)
    ticks = sources.open_participant(
        task.dataset, task.data, task.participant, config, task.max_steps, task.montage, task.scenario
    )
    with tqdm(
        total=ticks.steps,
        desc=f"{task.participant} s{task.seed}",
        leave=False,
        unit="tick",
        file=sys.stderr,
        disable=None,
    ) as bar:
        rec = stream(config, ticks, task.nets, task.seed, bar.update, variant)
    result = score_stream(rec)
    result.baselines = protocols.prequential_baselines(rec.labels, rec.n_terrains, config.loop.rate_hz)
    return to_json(result.to_dict())


def run_all(
    tasks: Sequence[Task], jobs: int = 1, scheduler: str | None = None
) -> tuple[list[ParticipantResult], dict[str, str]]:
    """Run the tasks (:func:`.executor.run_tasks`); returns results in task order and failures by id.

    A participant that fails (unreadable file, bad data) is reported by name and does not stop the rest.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # in-process runs too: one torch thread per task, as in a worker
    try:
        done, failed = run_tasks(
            run_task, tasks, None, jobs, scheduler, desc="participants",
            on_result=lambda i, text: write_participant(tasks[i].out, tasks[i].participant, tasks[i].seed, text),
            name=lambda task: f"{task.participant} seed {task.seed}",
        )  # fmt: skip
    finally:
        torch.set_num_threads(threads)
    failures = {f"{tasks[i].participant}_seed{tasks[i].seed}": why for i, why in failed.items()}
    results = [ParticipantResult.from_dict(json.loads(done[i])) for i in sorted(done)]
    return results, failures


def make_tasks(
    config: Config,
    dataset: str,
    data: str | Path,
    participants: Sequence[str],
    nets: Sequence[str],
    seeds: int,
    out: str | Path,
    max_steps: int | None = None,
    montage: str = "full",
    scenario: str = sources.DEFAULT_SCENARIO,
    variant: Config | None = None,
) -> list[Task]:
    """One task per participant and seed, participant-major."""
    mapping = to_mapping(config)
    var = None if variant is None else to_mapping(variant)
    return [
        Task(mapping, dataset, str(data), p, s, tuple(nets), str(out), max_steps, montage, scenario, var)
        for p in participants
        for s in range(seeds)
    ]
