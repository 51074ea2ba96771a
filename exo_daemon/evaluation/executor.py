"""Where independent evaluation tasks run (docs/results/README.md, "Runs beyond one machine").

Two executors behind one function, :func:`run_tasks`:

- **local** (the default): ``jobs`` worker processes of this machine (``spawn``; one torch thread
  each), or this process when ``jobs == 1``;
- **Dask distributed** (``scheduler="tcp://host:port"``): the same tasks sent to a Dask scheduler and
  its workers, on this machine or others.

Every task is ``fn(task, shared)``: ``shared`` is data every task reads (the label-free stages' output
of every participant). It crosses to each worker once, not once per task: the local pool hands it to
each worker at start-up; Dask scatters it to every worker (``broadcast=True``). A task that raises is
reported by its index with the error, and the others go on. Results come back to the caller, which
writes any files (so workers on other machines need no shared file system).
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

from tqdm import tqdm

from exo_daemon.runtime import flushed_denormals

T = TypeVar("T")
R = TypeVar("R")
Results = tuple[dict[int, Any], dict[int, str]]

Report = Callable[[int, Any], None]
_FAILED = object()  # what a failed task reports
_SHARED: Any = None  # a local worker's copy of ``shared`` (set by _init_worker)


def _init_worker(shared: Any) -> None:
    import torch

    global _SHARED
    torch.set_num_threads(1)
    _SHARED = shared


def _run_task(fn: Callable[[Any, Any], Any], task: Any, shared: Any) -> Any:
    """One task as the daemon's loop computes: subnormals flushed (:func:`~exo_daemon.runtime.flushed_denormals`)."""
    with flushed_denormals():
        return fn(task, shared)


def _call(fn: Callable[[Any, Any], Any], task: Any) -> Any:
    return _run_task(fn, task, _SHARED)


def _error(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}"


def run_tasks(
    fn: Callable[[T, Any], R],
    tasks: Sequence[T],
    shared: Any = None,
    jobs: int = 1,
    scheduler: str | None = None,
    desc: str = "tasks",
    on_result: Callable[[int, Any], None] | None = None,
    name: Callable[[T], str] = lambda task: "",
) -> Results:
    """Run ``fn(task, shared)`` for every task; ``({index: result}, {index: error})``.

    ``fn`` must be importable by name (a module-level function) so that workers can run it.
    ``on_result(index, result)`` runs here, in the caller's process, as each result arrives.
    Progress goes to stderr: a bar on a terminal, else a line per finished task (``name(task)``).
    """
    bar = tqdm(total=len(tasks), desc=desc, unit="task", file=sys.stderr, disable=None)
    started, count = time.monotonic(), 0

    def finished(i: int, result: Any) -> None:
        nonlocal count
        count += 1
        bar.update(1)
        if bar.disable:  # stderr is no terminal (a log file, a job queue): a line per task, not a bar
            state = "failed" if result is _FAILED else "done"
            print(f"{desc}: {count}/{len(tasks)} ({name(tasks[i]) or f'task {i}'} {state}) after "
                  f"{time.monotonic() - started:.0f} s", file=sys.stderr, flush=True)  # fmt: skip
        if on_result is not None and result is not _FAILED:
            on_result(i, result)

    try:
        if scheduler:
            return _run_dask(fn, tasks, shared, scheduler, finished)
        if jobs <= 1 or len(tasks) <= 1:
            return _run_here(fn, tasks, shared, finished)
        return _run_local(fn, tasks, shared, min(jobs, len(tasks)), finished)
    finally:
        bar.close()


def _collect(finished: Iterable[tuple[int, Callable[[], Any]]], report: Report) -> Results:
    """Each finished task's ``(index, result getter)`` as it comes: results and errors by index."""
    done: dict[int, Any] = {}
    failed: dict[int, str] = {}
    for i, result in finished:
        try:
            done[i] = result()
        except Exception as err:  # one task's failure is reported; the rest go on
            failed[i] = _error(err)
        report(i, done.get(i, _FAILED))
    return done, failed


def _run_here(fn: Callable[[T, Any], R], tasks: Sequence[T], shared: Any, report: Report) -> Results:
    return _collect(((i, partial(_run_task, fn, task, shared)) for i, task in enumerate(tasks)), report)


def _run_local(
    fn: Callable[[T, Any], R], tasks: Sequence[T], shared: Any, jobs: int, report: Report
) -> Results:
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker, initargs=(shared,)) as pool:
        futures = {pool.submit(_call, fn, task): i for i, task in enumerate(tasks)}
        return _collect(((futures[f], f.result) for f in as_completed(futures)), report)


def _run_dask(
    fn: Callable[[T, Any], R], tasks: Sequence[T], shared: Any, address: str, report: Report
) -> Results:
    from distributed import Client
    from distributed import as_completed as dask_completed

    with Client(address, timeout="30s") as client:
        data = client.scatter(shared, broadcast=True) if shared is not None else None
        futures = [client.submit(_run_task, fn, task, data, pure=False) for task in tasks]
        index = {f.key: i for i, f in enumerate(futures)}
        return _collect(((index[f.key], f.result) for f in dask_completed(futures)), report)


def write_participant(out: str | Path, participant: str, seed: int, text: str) -> None:
    """``out/participants/<participant>_seed<seed>.json`` (written by the caller as results arrive)."""
    path = Path(out) / "participants" / f"{participant}_seed{seed}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
