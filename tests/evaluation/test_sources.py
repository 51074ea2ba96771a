"""Tick sources: synthetic participants, HuGaDB folders, CAN-log naming; CLI argument errors."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.config import packaged_config
from exo_daemon.evaluation import sources
from exo_daemon.evaluation.cli import add_eval_parser, run_eval


def test_synthetic_ticks_are_labeled_healthy_sample_sets() -> None:
    config = packaged_config()
    ticks = sources.synthetic_ticks("02", config, max_steps=120)
    assert ticks.steps == 120 and ticks.values.shape == (120, len(config.montage.signals))
    seen = list(ticks)
    assert len(seen) == 120
    ss, label = seen[5]
    assert label == int(ticks.labels[5]) and ss.mode_selection == label
    np.testing.assert_array_equal(ss.values, ticks.values[5])
    assert ss.t == pytest.approx(5 / config.loop.rate_hz)
    again = sources.synthetic_ticks("02", config, max_steps=120)
    np.testing.assert_array_equal(again.values, ticks.values)  # the same participant is the same person
    other = sources.synthetic_ticks("03", config, max_steps=120)
    assert not np.array_equal(other.values, ticks.values)


def test_unknown_things_are_named() -> None:
    with pytest.raises(sources.SourceError, match="numbers"):
        sources.synthetic_ticks("ab", packaged_config())
    with pytest.raises(sources.SourceError, match="unknown participants"):
        sources.check_participants(["99"], ["01", "02"])
    with pytest.raises(sources.SourceError, match="not a directory"):
        sources.list_participants("hugadb", "/nonexistent/dir")


def test_log_files_take_the_two_digit_id(tmp_path: Path) -> None:
    for name in ("hugadb_01_full.blf", "hugadb_06_full.blf", "notes.txt", "p7.asc"):
        (tmp_path / name).write_bytes(b"")
    assert {k: v.name for k, v in sources.log_files(tmp_path).items()} == {
        "01": "hugadb_01_full.blf",
        "06": "hugadb_06_full.blf",
        "p7": "p7.asc",
    }
    (tmp_path / "run_01.csv").write_bytes(b"")
    with pytest.raises(sources.SourceError, match="two CAN logs"):
        sources.log_files(tmp_path)


def test_hugadb_folder_reads_directly(hugadb_dir: Path) -> None:
    config = packaged_config("hugadb_acc_emg")
    assert "01" in sources.list_participants("hugadb", hugadb_dir)
    ticks = sources.hugadb_ticks(hugadb_dir, "01", config, "acc_emg", max_steps=200)
    assert ticks.values.shape == (200, len(config.montage.signals))
    assert ((ticks.labels >= 0) & (ticks.labels < len(config.terrains))).all()
    with pytest.raises(sources.SourceError):
        sources.hugadb_ticks(hugadb_dir, "77", config, "acc_emg")


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_eval_parser(parser.add_subparsers())
    return parser.parse_args(["eval", *argv])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--dataset", "synthetic", "--nets", "control,bogus"], "--nets"),
        (["--dataset", "synthetic", "--seeds", "0"], "--seeds"),
        (["--dataset", "logs"], "needs --data"),
        (["--dataset", "synthetic", "--participants", "x1"], "numbers"),
    ],
)
def test_cli_rejects_bad_arguments(
    argv: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run_eval(_args(*argv, "--out", str(tmp_path))) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "report.json").exists()


def test_can_log_replays_through_ingest_in_lockstep(hugadb_dir: Path, tmp_path: Path) -> None:
    import dataclasses

    from exo_daemon.datasets import hugadb
    from exo_daemon.evaluation.replay import log_ticks
    from firmware_sim.convert import hugadb_codec, recording_frames, write_log

    config = packaged_config("hugadb_acc_emg")
    rec = hugadb.load_participant(hugadb_dir, "01", "acc_emg")
    rec = dataclasses.replace(rec, values=rec.values[:150], labels=rec.labels[:150])
    path = tmp_path / "hugadb_01_acc_emg.blf"
    write_log(recording_frames(rec, hugadb_codec(config)), path)
    assert list(sources.log_files(tmp_path)) == ["01"]
    ticks = sources.open_participant("logs", str(tmp_path), "01", config)
    assert abs(ticks.steps - 150) <= 1
    got = list(ticks)
    cols = [rec.signal_names.index(n) for n in config.montage.names]
    for k in (10, 75, 140):
        ss, label = got[k]
        assert label == int(rec.labels[k])
        np.testing.assert_allclose(ss.values, rec.values[k, cols], atol=0.02 * np.ptp(rec.values[:, cols]))
    assert log_ticks(path, "01", config, max_steps=20).steps == 20
