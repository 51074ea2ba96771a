"""tests/conftest.py routing, exercised by a real pytest subprocess on a scratch project."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tools.vm import IN_VM_ENV, vcan0_usable

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"
MARK = "pytest.mark." + "vcan"  # spelled apart so this file is not itself picked up as a vcan test file

SCRATCH_TESTS = f"""
import pytest

@{MARK}
def test_on_vcan():
    pass

@{MARK}
def test_vcan_that_skips():
    pytest.skip("no vcan0")

def test_plain():
    pass

def test_imports_torch():
    import torch  # noqa: F401
"""


def run_scratch(tmp_path: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    shutil.copy(CONFTEST, tmp_path / "conftest.py")
    (tmp_path / "pytest.ini").write_text("[pytest]\nmarkers =\n    vcan: needs vcan0\n")
    (tmp_path / "test_scratch.py").write_text(SCRATCH_TESTS)
    clean = {k: v for k, v in os.environ.items() if k not in (IN_VM_ENV, "CI")}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
        cwd=tmp_path,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_host_without_vcan_deselects_vcan_tests(tmp_path: Path) -> None:
    out = run_scratch(tmp_path, "-k", "not torch")
    if vcan0_usable():  # this host has vcan0: nothing is deselected, the vcan tests run here
        assert "deselected" not in out.stdout.replace("1 deselected", ""), out.stdout
        return
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 3 deselected" in out.stdout


SCRATCH_PLAIN = """
import pytest

def test_skips():
    pytest.skip("no such tool")

@pytest.mark.skipif(True, reason="marked")
def test_marked():
    pass

def test_importorskip():
    pytest.importorskip("no_such_module_anywhere")

@pytest.mark.xfail(reason="known")
def test_xfail():
    assert False

def test_plain():
    pass
"""


def test_in_ci_any_skip_fails_and_outside_ci_it_is_a_skip(tmp_path: Path) -> None:
    run_scratch(tmp_path)  # lays out the conftest
    (tmp_path / "test_scratch.py").write_text(SCRATCH_PLAIN)
    local = run_scratch_again(tmp_path)
    assert local.returncode == 0 and "1 passed, 3 skipped, 1 xfailed" in local.stdout, local.stdout
    ci = run_scratch_again(tmp_path, CI="true")
    assert ci.returncode == 1 and "2 failed, 1 passed, 1 xfailed, 1 error" in ci.stdout, (
        ci.stdout
    )  # skipif: at setup
    assert ci.stdout.count("skipped in CI") >= 3 and "no_such_module_anywhere" in ci.stdout


def run_scratch_again(tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if k not in (IN_VM_ENV, "CI")}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider"],
        cwd=tmp_path,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_in_vm_vcan_tests_run_and_a_skip_is_only_a_skip_outside_ci(tmp_path: Path) -> None:
    out = run_scratch(tmp_path, "-m", "vcan", **{IN_VM_ENV: "1"})
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 1 skipped" in out.stdout


def test_in_ci_a_skipped_vcan_test_fails(tmp_path: Path) -> None:
    out = run_scratch(tmp_path, "-m", "vcan", **{IN_VM_ENV: "1", "CI": "true"})
    assert out.returncode == 1
    assert "1 failed, 1 passed" in out.stdout
    assert "skipped in CI" in out.stdout


def test_in_vm_torch_is_refused(tmp_path: Path) -> None:
    out = run_scratch(tmp_path, "-k", "torch", **{IN_VM_ENV: "1"})
    assert out.returncode == 1
    assert "torch must not be imported by vcan tests" in out.stdout
