"""The task executors: in-process, local worker processes and a Dask LocalCluster give the same results."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml

from exo_daemon.cli import main
from exo_daemon.config import config_from_dict, to_mapping
from exo_daemon.evaluation.executor import run_tasks
from exo_daemon.runtime import denormals_flushed

SMALL = {"skc": {"prototypes": 300, "active": [30, 10]}, "learner": {"requantize_every": 50}}


def scaled_sum(task: int, shared: dict[str, np.ndarray]) -> float:
    """A task that reads the shared data; task 3 fails."""
    if task == 3:
        raise ValueError("task three is bad")
    return float(task * shared["x"].sum())


def flushing(task: int, shared: object) -> bool:
    """Whether the thread running this task flushes subnormals to zero."""
    return denormals_flushed()


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        yield cluster.scheduler_address


def test_every_executor_gives_the_same_results_and_reports_the_failure(scheduler: str) -> None:
    shared = {"x": np.arange(10.0)}
    tasks = [1, 2, 3, 4, 5]
    seen: list[dict[int, float]] = [{}, {}, {}]
    runs = [
        run_tasks(scaled_sum, tasks, shared, jobs=1, on_result=seen[0].__setitem__),
        run_tasks(scaled_sum, tasks, shared, jobs=2, on_result=seen[1].__setitem__),
        run_tasks(scaled_sum, tasks, shared, scheduler=scheduler, on_result=seen[2].__setitem__),
    ]
    for (done, failed), arrived in zip(runs, seen, strict=True):
        assert done == {0: 45.0, 1: 90.0, 3: 180.0, 4: 225.0}
        assert arrived == done  # each result handed to the caller as it came, the failure not
        assert list(failed) == [2] and "ValueError: task three is bad" in failed[2]


def test_without_a_terminal_each_finished_task_is_one_progress_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Under capture stderr is no terminal: no bar, a line per task instead (a log file shows progress)."""
    run_tasks(scaled_sum, [1, 2, 3, 4], {"x": np.ones(2)}, jobs=1, desc="participants")
    run_tasks(scaled_sum, [3, 5], {"x": np.ones(2)}, jobs=1, desc="stages", name=lambda t: f"p{t}")
    lines = capsys.readouterr().err.splitlines()
    assert [line.split(" after ")[0] for line in lines] == [
        "participants: 1/4 (task 0 done)",
        "participants: 2/4 (task 1 done)",
        "participants: 3/4 (task 2 failed)",
        "participants: 4/4 (task 3 done)",
        "stages: 1/2 (p3 failed)",
        "stages: 2/2 (p5 done)",
    ]
    assert all(line.endswith(" s") for line in lines)


def test_eval_lopo_on_a_dask_cluster_equals_local_processes(tmp_path: Path, scheduler: str) -> None:
    cfg = tmp_path / "small.yaml"
    mapping = to_mapping(config_from_dict(SMALL))
    mapping.pop("montage")
    cfg.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    common = ["eval", "--dataset", "synthetic", "--config", str(cfg), "--max-steps", "300",
              "--nets", "latent_gvf,windowed_latent_gvf", "--participants", "11", "12", "13",
              "--protocol", "lopo", "--seeds", "2"]  # fmt: skip
    local, dask = tmp_path / "local", tmp_path / "dask"
    assert main([*common, "--jobs", "2", "--out", str(local)]) == 0
    assert main([*common, "--scheduler", scheduler, "--out", str(dask)]) == 0
    a, b = (json.loads((d / "report.json").read_text()) for d in (local, dask))
    assert b["meta"]["scheduler"] == scheduler
    for r in (a, b):
        r.pop("meta")
    assert a == b


def test_every_executor_runs_its_tasks_with_subnormals_flushed_as_the_loop_does(scheduler: str) -> None:
    assert not denormals_flushed()  # pytest's own thread: IEEE gradual underflow
    for kwargs in ({"jobs": 1}, {"jobs": 2}, {"scheduler": scheduler}):
        done, failed = run_tasks(flushing, [0, 1], None, **kwargs)  # type: ignore[arg-type]
        assert done == {0: True, 1: True} and not failed, kwargs
    assert not denormals_flushed()  # the in-process run restored the caller's mode
