"""Stream participants through the daemon's own :class:`~exo_daemon.pipeline.Pipeline` (issue 5 §1).

Each participant's recording is streamed once, in order, tick by tick, exactly as the daemon runs it:
the nets listed train side by side on the same GVF predictions; every tick is decided by each int8 net
before that tick's label is learned (test-then-train). At the end, each final int8 net decides every
tick of the recording again (end-of-training accuracy, paper §Results). Participants (× seeds) run in
parallel worker processes (``spawn``; one torch thread each), each with its own tqdm bar; a worker
returns its scores as JSON text and writes ``participants/<id>_seed<k>.json``.

Nets of :data:`.variant.VARIANT_NETS` run in a second pipeline under the variant config (their own GVF
timescales), on the same ticks; the GVF scores and figures come from the dataset config's pipeline.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from exo_daemon.config import Config, to_mapping
from exo_daemon.config.loader import from_mapping
from exo_daemon.pipeline import Pipeline

from . import sources
from .scoring import ParticipantResult, StreamRecord, score_stream
from .variant import VARIANT_NETS

Progress = Callable[[int], None]


def with_seed(config: Config, seed: int) -> Config:
    """The config with every random seed (prototypes, net init, replay) offset by ``seed``."""
    if seed == 0:
        return config
    return dataclasses.replace(
        config,
        skc=dataclasses.replace(config.skc, seed=config.skc.seed + seed),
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
    windowed = [np.zeros((n_t, sum(w.size for w in p.windows) if p.uses_windows else 0)) for p, _ in pipes]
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
    final = {
        n: np.argmax(
            pipe.policies[n].int8.logits_batch(win if pipe.policies[n].windowed else arrays[0], arrays[1]),
            axis=1,
        ).astype(np.int64)
        for (pipe, names), arrays, win in zip(pipes, inputs, windowed, strict=True)
        for n in names
    }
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


_BAR_SLOT = 0  # this worker's tqdm row (1..jobs; row 0 is the overall bar)


def _init_worker(slots: Any) -> None:
    global _BAR_SLOT
    _BAR_SLOT = int(slots.get())
    torch.set_num_threads(1)


def run_task(task: Task) -> str:
    """Stream, score and save one participant × seed; returns the result as JSON text."""
    from .report import to_json

    config = from_mapping(Config, task.config)
    variant = None if task.variant is None else from_mapping(Config, task.variant)
    ticks = sources.open_participant(
        task.dataset, task.data, task.participant, config, task.max_steps, task.montage, task.scenario
    )
    with tqdm(
        total=ticks.steps,
        desc=f"{task.participant} s{task.seed}",
        position=_BAR_SLOT,
        leave=False,
        unit="tick",
        file=sys.stderr,
        disable=None,
    ) as bar:
        result = score_stream(stream(config, ticks, task.nets, task.seed, bar.update, variant))
    text = to_json(result.to_dict())
    path = Path(task.out) / "participants" / f"{task.participant}_seed{task.seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return text


def run_all(tasks: Sequence[Task], jobs: int = 1) -> tuple[list[ParticipantResult], dict[str, str]]:
    """Run the tasks (in-process when ``jobs == 1``); returns results in task order and failures by id.

    A participant that fails (unreadable file, bad data) is reported by name and does not stop the rest.
    """
    texts: dict[int, str] = {}
    failures: dict[str, str] = {}
    overall = tqdm(
        total=len(tasks), desc="participants", position=0, unit="run", file=sys.stderr, disable=None
    )
    if jobs <= 1:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for i, task in enumerate(tasks):
                try:
                    texts[i] = run_task(task)
                except Exception as err:  # reported per participant, like a worker's failure
                    failures[f"{task.participant}_seed{task.seed}"] = f"{type(err).__name__}: {err}"
                overall.update(1)
        finally:
            torch.set_num_threads(threads)
    else:
        ctx = mp.get_context("spawn")
        slots = ctx.Queue()
        for k in range(jobs):
            slots.put(k + 1)
        with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker, initargs=(slots,)) as pool:
            futures = {pool.submit(run_task, t): i for i, t in enumerate(tasks)}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    texts[i] = fut.result()
                except Exception as err:  # a worker's failure is that participant's, not the run's
                    t = tasks[i]
                    failures[f"{t.participant}_seed{t.seed}"] = f"{type(err).__name__}: {err}"
                overall.update(1)
    overall.close()
    results = [ParticipantResult.from_dict(json.loads(texts[i])) for i in sorted(texts)]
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
