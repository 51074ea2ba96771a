"""``exo-daemon bench``: its figures are measured, each in its own run, and every target is judged on them.

No figure is held to a speed here (speed is the bench's to report); what is checked is what holds on any
host: percentiles in order, shares of a core in (0, 1], a learning tick costing more than a tick, the
busy core named and busy, and each target's verdict following from its figure.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from exo_daemon.bench import STAGES, TARGETS, run_bench
from exo_daemon.cli import main
from exo_daemon.model import PAPER_MODEL


def test_the_stages_and_the_untrained_start_are_timed_each_on_its_own() -> None:
    r = run_bench(n=100, warmup=30)
    assert r["init"] == PAPER_MODEL
    assert set(r["stages_us"]) == set(STAGES)
    for name, st in r["stages_us"].items():
        assert 0.0 < st["p50"] <= st["p99"], name
    tp = r["throughput_ticks_per_s"]
    # an untrained start learns every layer of every member and re-quantizes them all (docs/method.md §5):
    # several times the work of a model start's labelled tick, which itself does a tick's work and more
    assert 0.0 < tp["learn_untrained"] < tp["learn"] < tp["no_learn"]
    assert r["stages_us"]["tick"]["p50"] < r["stages_us"]["tick_with_learn"]["p50"]
    untrained = run_bench(n=20, warmup=10, init="")
    assert untrained["init"] == ""
    assert untrained["throughput_ticks_per_s"]["learn_untrained"] is None  # `learn` is that figure
    assert untrained["throughput_ticks_per_s"]["learn"] > 0.0


def test_a_short_real_time_bench_reports_cpu_shares_and_judges_every_target(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "bench.json"
    seconds = 3.0
    assert main(["bench", "--ticks", "50", "--realtime-seconds", str(seconds), "--json", str(out)]) == 0
    table = capsys.readouterr().out
    r = json.loads(out.read_text(encoding="utf-8"))
    cpus = os.sched_getaffinity(0)
    for name in ("idle", "loaded"):
        run = r["realtime"][name]
        assert 0.8 * seconds * 33 <= run["ticks"] <= 1.1 * seconds * 33, name
        assert run["labels_used"] > 0 and run["learn_steps"] > 0, name  # learning was on
        assert 0.0 < run["work_p50_ms"] <= run["work_p99_ms"] <= run["work_max_ms"], name
        # the loop's thread is one of the process's threads, measured over the same window
        assert 0.0 < run["loop_thread_cpu_share"] <= run["cpu_share"] <= 1.0, name
    idle, loaded = r["realtime"]["idle"], r["realtime"]["loaded"]
    assert idle["busy_cpu"] is None and idle["busy_cpu_share"] is None
    e2e = idle["e2e_ms"]
    assert e2e["samples"] > 0 and 0.0 < e2e["p50"] <= e2e["p99"]
    if len(cpus) > 1:  # the busy process spun on the core the loop was not on
        assert loaded["busy_cpu"] in cpus and loaded["loop_cpu"] in cpus
        assert loaded["busy_cpu"] != loaded["loop_cpu"]
        assert 0.0 < loaded["busy_cpu_share"] <= 1.0
    assert [row["key"] for row in r["targets"]] == [t.key for t in TARGETS]
    for row in r["targets"]:
        assert row["value"] is not None, row["key"]  # every target's figure was measured
        assert row["pass"] == (row["value"] <= row["limit"]), row["key"]
        verdict = "pass" if row["pass"] else "FAIL"
        assert any(line.startswith(row["figure"]) and line.endswith(verdict) for line in table.splitlines())


def test_without_the_real_time_runs_their_targets_are_not_judged(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--ticks", "10", "--realtime-seconds", "0"]) == 0
    table = capsys.readouterr().out
    for t in TARGETS:
        line = next(line for line in table.splitlines() if line.startswith(t.figure))
        measured = t.path[0] != "realtime"
        assert line.endswith(("pass", "FAIL") if measured else "-"), line
        assert ("not run" in line) is not measured, line


def test_an_unusable_model_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            ["bench", "--init", "/nonexistent/model.safetensors", "--ticks", "10", "--realtime-seconds", "0"]
        )
        == 2
    )
    assert "--init /nonexistent/model.safetensors" in capsys.readouterr().err
