"""scripts/setup.sh on a fresh Debian 12 and .ci/run, with stub tools on PATH (no network, no root needed).

- setup.sh asks apt for python3-venv (stock Debian's ``python3 -m venv`` fails without it) and the
  tools the suite needs, when run as root;
- it prints which torch build it installed and fails on a CUDA build;
- .ci/run exports CI=true and runs setup.sh once, not twice (scripts/test.sh skips it then).
The stubs stand in for dpkg/apt-get/id and for the venv's python, ruff and mypy: each logs its call.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _stub(path: Path, body: str) -> None:
    path.write_text("#!/usr/bin/env bash\n" + body)
    path.chmod(0o755)


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the scripts with a stub venv (torch reported by $TORCH_REPORT) and stub system tools."""
    root = tmp_path / "repo"
    for rel in ("scripts/setup.sh", "scripts/test.sh", ".ci/run", "pyproject.toml"):
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / rel, root / rel)
    log = tmp_path / "calls.log"
    venv = root / ".venv/bin"
    venv.mkdir(parents=True)
    _stub(
        venv / "python",
        f'echo "python $* CI=${{CI:-}}" >> {log}\n'
        'case "$*" in *"import torch"*) echo "$TORCH_REPORT" ;; esac\n',
    )
    for tool in ("ruff", "mypy"):
        _stub(venv / tool, f'echo "{tool} $*" >> {log}\n')
    bin_ = tmp_path / "bin"
    bin_.mkdir()
    _stub(bin_ / "id", 'if [ "$1" = -u ]; then echo 0; else /usr/bin/id "$@"; fi\n')
    _stub(bin_ / "dpkg", "exit 1\n")  # nothing installed: a fresh machine
    _stub(bin_ / "apt-get", f'echo "apt-get $*" >> {log}\n')
    _stub(bin_ / "python3", f'echo "python3 $*" >> {log}\n')
    (root / "scripts/setup.sh").touch()
    return root


def _run(
    tree: Path, script: str, torch: str = "2.13.0+cpu none"
) -> tuple[subprocess.CompletedProcess[str], str]:
    env = {
        "PATH": f"{tree.parent / 'bin'}:/usr/bin:/bin",
        "HOME": str(tree.parent),
        "TORCH_REPORT": torch,
    }
    p = subprocess.run(["bash", script], cwd=tree, env=env, capture_output=True, text=True, timeout=60)
    log = tree.parent / "calls.log"
    return p, log.read_text() if log.is_file() else ""


def test_setup_installs_python3_venv_as_root_and_reports_the_cpu_torch(tree: Path) -> None:
    p, calls = _run(tree, "scripts/setup.sh")
    assert p.returncode == 0, p.stdout + p.stderr
    install = next(line for line in calls.splitlines() if line.startswith("apt-get") and " install " in line)
    for pkg in ("python3-venv", "debootstrap", "openssl", "systemd", "qemu-system-x86", "chromium"):
        assert f" {pkg}" in install, install
    assert "setup: torch 2.13.0+cpu, CPU build" in p.stdout


def test_setup_fails_on_a_cuda_torch(tree: Path) -> None:
    p, _ = _run(tree, "scripts/setup.sh", torch="2.13.0 12.4")
    assert p.returncode != 0
    assert "is a CUDA build (CUDA 12.4), not the CPU build" in p.stderr


def test_ci_run_sets_ci_true_and_runs_setup_once(tree: Path) -> None:
    p, calls = _run(tree, ".ci/run")
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count("setup: torch 2.13.0+cpu, CPU build") == 1, p.stdout
    assert calls.count("apt-get update") == 1
    pytest_calls = [line for line in calls.splitlines() if " -m pytest" in line]
    assert len(pytest_calls) == 1 and pytest_calls[0].endswith("CI=true"), calls
    assert "ruff check ." in calls and "ruff format --check ." in calls and "mypy" in calls


def test_test_sh_alone_still_runs_setup(tree: Path) -> None:
    p, calls = _run(tree, "scripts/test.sh")
    assert p.returncode == 0 and "setup: torch" in p.stdout and "-m pytest" in calls
