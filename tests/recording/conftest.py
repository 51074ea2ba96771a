"""One short recorded demo, shared by the recording tests (the demo's real loop, virtual bus, Zenoh).

The demo runs in a fresh interpreter (:func:`_exo_cli`), as a user records a session and replays it
later: process-wide numerical state that other tests leave behind in this one (BLAS thread pools,
the floating-point control word) must not decide whether a lockstep replay comes out bit for bit."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


def _exo_cli(*args: str) -> subprocess.CompletedProcess[str]:
    """``exo-daemon ARGS`` in a fresh interpreter (this one's environment), its output captured."""
    code = "import sys; from exo_daemon import cli; raise SystemExit(cli.main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture
def exo_cli() -> Callable[..., subprocess.CompletedProcess[str]]:
    """:func:`_exo_cli`, for the tests that replay the recording."""
    return _exo_cli


@pytest.fixture(scope="session")
def demo_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """(the demo's JSON summary, its session file): a 4 s demo from the shipped model, no warm-up."""
    d = tmp_path_factory.mktemp("demo")
    out = d / "demo.json"
    args = ["demo", "--seconds", "4", "--warmup-seconds", "0", "--json", str(out), "--record", str(d / "rec")]
    run = _exo_cli(*args)
    assert run.returncode == 0, run.stderr[-2000:]
    (path,) = (d / "rec").glob("*.mcap")
    return json.loads(out.read_text(encoding="utf-8")), path
