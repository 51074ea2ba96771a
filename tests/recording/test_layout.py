"""The committed Foxglove layout plots fields a recording holds; the unit's sandbox and the recording directory."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import pytest

from exo_daemon.config import default_config
from exo_daemon.recording import schemas as S
from exo_daemon.recording.reader import read_session
from exo_daemon.recording.recorder import recording_directory

ROOT = Path(__file__).resolve().parents[2]


def _paths(layout: dict[str, Any]) -> list[str]:
    out = []
    for panel in layout["configById"].values():
        out += [p["value"] for p in panel.get("paths", [])]
        if "topicPath" in panel:
            out.append(panel["topicPath"])
    return out


def _resolve(record: Any, path: str) -> Any:
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", path):
        record = record[int(part[1:-1])] if part.startswith("[") else record[part]
    return record


def test_every_path_of_the_foxglove_layout_is_in_a_recording(
    demo_recording: tuple[dict[str, Any], Path],
) -> None:
    layout = json.loads((ROOT / "docs" / "foxglove_layout.json").read_text(encoding="utf-8"))
    session = read_session(demo_recording[1])
    paths = _paths(layout)
    assert len(paths) >= 8
    panels = set(re.sub(r"!.*", "", k) for k in layout["configById"])
    assert {"StateTransitions", "Plot", "RawMessages"} <= panels
    leaves = json.dumps(layout["layout"])
    assert all(k in leaves for k in layout["configById"])  # every panel is placed
    for p in paths:
        topic = next(t for t in S.SCHEMAS if p == t or p.startswith(t + "."))
        field = p[len(topic) + 1 :]
        record = session.topic(topic)[-1]
        if field:
            _resolve(record, field)  # KeyError / IndexError: the layout plots nothing
    assert {f"/exo/probs.probs.{t}" for t in default_config().terrains} <= set(paths)


def test_the_recordings_go_inside_the_units_only_writable_directory(monkeypatch: pytest.MonkeyPatch) -> None:
    unit = (ROOT / "systemd" / "exo-daemon.service").read_text(encoding="utf-8")
    active = [line for line in unit.splitlines() if line and not line.startswith("#")]
    assert "ProtectSystem=strict" in active and "StateDirectory=exo-daemon" in active
    assert not [
        line for line in active if line.startswith(("ReadWritePaths=", "LogsDirectory=", "CacheDirectory="))
    ]
    monkeypatch.setenv("STATE_DIRECTORY", "/var/lib/exo-daemon")
    assert recording_directory(default_config()) == Path("/var/lib/exo-daemon/recordings")
