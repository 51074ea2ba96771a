"""``exo-daemon bench``: it starts from a model as a device does, and reports the untrained start too."""

from __future__ import annotations

import pytest

from exo_daemon.bench import run_bench
from exo_daemon.cli import main
from exo_daemon.model import PAPER_MODEL


def test_the_bench_starts_from_the_shipped_model_and_also_times_an_untrained_start() -> None:
    r = run_bench(n=40, warmup=30)
    assert r["init"] == PAPER_MODEL
    tp = r["throughput_ticks_per_s"]
    assert tp["learn"] > 0 and tp["learn_untrained"] > 0 and tp["no_learn"] > 0
    untrained = run_bench(n=40, warmup=30, init="")
    assert (
        untrained["init"] == ""
        and untrained["throughput_ticks_per_s"]["learn_untrained"]
        == (untrained["throughput_ticks_per_s"]["learn"])
    )


def test_an_unusable_model_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            ["bench", "--init", "/nonexistent/model.safetensors", "--ticks", "10", "--realtime-seconds", "0"]
        )
        == 2
    )
    assert "--init /nonexistent/model.safetensors" in capsys.readouterr().err
