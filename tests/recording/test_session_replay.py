"""Replaying a recorded session: lockstep reproduces its decisions; its frames replay like any CAN log."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from exo_daemon import cli
from exo_daemon.canbus.replay import LogError, read_log
from exo_daemon.recording.reader import read_session
from exo_daemon.recording.replay import replay_file


def test_lockstep_replay_reproduces_the_recorded_decisions_bit_for_bit(
    demo_recording: tuple[dict[str, Any], Path], tmp_path: Path, exo_cli: Callable[..., Any]
) -> None:
    out = tmp_path / "replay.json"  # in a fresh interpreter, as the recording was made (conftest.py)
    run = exo_cli("replay", str(demo_recording[1]), "--lockstep", "--json", str(out))
    assert run.returncode == 0, run.stderr[-2000:]
    r = json.loads(out.read_text(encoding="utf-8"))
    live = demo_recording[0]
    assert r["ticks"] == live["ticks"] > 100
    assert r["exact"] and r["decisions_matched"] == r["ticks"] and r["not_expected_to_match"] == []
    assert r["learner_updates"] == live["learner_updates"]  # it learned from the same selections
    assert r["mode_switches"] == live["mode_switches"] and r["faults"] == live["faults"]


def test_replay_with_another_model_does_not_match(
    demo_recording: tuple[dict[str, Any], Path], tmp_path: Path
) -> None:
    config = read_session(demo_recording[1]).config()
    untrained = dataclasses.replace(config, policy=dataclasses.replace(config.policy, init=""))
    r = replay_file(str(demo_recording[1]), untrained)
    assert r["ticks"] == demo_recording[0]["ticks"]
    assert not r["exact"] and r["first_mismatch_tick"] is not None
    out = tmp_path / "untrained.json"  # the same through the command line's --init
    assert cli.main(["replay", str(demo_recording[1]), "--lockstep", "--init", "", "--json", str(out)]) == 0
    assert json.loads(out.read_text(encoding="utf-8"))["decisions_matched"] == r["decisions_matched"]


def test_the_recorded_frames_read_as_a_can_log(demo_recording: tuple[dict[str, Any], Path]) -> None:
    frames = list(read_log(demo_recording[1]))
    session = read_session(demo_recording[1])
    assert [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in frames] == [
        (m.timestamp, m.arbitration_id, bytes(m.data)) for m in session.frames
    ]
    assert len(frames) > 10 * demo_recording[0]["ticks"]


def test_a_file_that_is_not_a_session_is_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert cli.main(["replay", str(bad), "--lockstep"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.mcap" in err
    with pytest.raises(LogError, match=r"bad\.mcap"):
        list(read_log(bad))
