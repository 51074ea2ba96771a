"""The ``exo-daemon`` command line: what a device's ``exo-daemon run`` loads."""

from __future__ import annotations

import json
import subprocess
import sys

# Evaluation and training machinery: a device running the daemon never uses it.
OFFLINE_ONLY = (
    "scipy.signal",
    "scipy.stats",
    "sklearn",
    "matplotlib",
    "distributed",
    "exo_daemon.evaluation.protocols",
)


def test_the_parser_and_the_daemon_load_no_evaluation_machinery() -> None:
    code = (
        "import json, sys\n"
        "from exo_daemon.cli import build_parser\n"
        "build_parser().parse_args(['run', '--config', 'x.yaml'])\n"
        "import exo_daemon.daemon.run\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    loaded = set(json.loads(out.stdout))
    assert "exo_daemon.pipeline" in loaded  # the daemon itself is there
    assert {m for m in OFFLINE_ONLY if m in loaded} == set()
