"""``exo-daemon record-summary``: the figures of a recorded demo, its PNG, a killed recording's figures."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from exo_daemon import cli


def test_the_summary_agrees_with_the_live_run_and_draws_a_png(
    demo_recording: tuple[dict[str, Any], Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    live, path = demo_recording
    png, out = tmp_path / "session.png", tmp_path / "summary.json"
    assert cli.main(["record-summary", str(path), "--png", str(png), "--json", str(out)]) == 0
    s = json.loads(out.read_text(encoding="utf-8"))
    assert s["ticks"] == live["ticks"] and s["dropped"] == 0 and not s["truncated"]
    assert s["switches"] == live["mode_switches"] and s["faults"] == live["faults"]
    assert s["deadline_misses"] == live["deadline_misses"] and s["model_version"] == live["model_version"]
    assert abs(s["duration_s"] - (live["ticks"] - 1) / 33.0) < 0.5
    assert sum(s["sources"].values()) == s["ticks"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert f"{s['ticks']} ticks, 0 dropped" in printed and "mode switches" in printed


def test_a_missing_session_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["record-summary", str(tmp_path / "none.mcap")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "none.mcap" in err
