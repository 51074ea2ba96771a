"""One short recorded demo, shared by the recording tests (the demo's real loop, virtual bus, Zenoh)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from exo_daemon import cli


@pytest.fixture(scope="session")
def demo_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """(the demo's JSON summary, its session file): a 4 s demo from the shipped model, no warm-up."""
    d = tmp_path_factory.mktemp("demo")
    out = d / "demo.json"
    args = ["demo", "--seconds", "4", "--warmup-seconds", "0", "--json", str(out), "--record", str(d / "rec")]
    assert cli.main(args) == 0
    (path,) = (d / "rec").glob("*.mcap")
    return json.loads(out.read_text(encoding="utf-8")), path
