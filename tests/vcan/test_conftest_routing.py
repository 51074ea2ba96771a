"""tests/conftest.py routing, exercised by a real pytest subprocess on a scratch project."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tools.vm import IN_VM_ENV, vcan0_usable

CONFTEST = Path(__file__).resolve().parents[1] / "conftest.py"
REPO = CONFTEST.parents[1]  # the conftest imports tools/ from the checkout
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
    return run_scratch_again(tmp_path, *args, **env)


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


def run_scratch_again(tmp_path: Path, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    """pytest in the scratch project as it stands (``-rA``: every outcome's reason in the output)."""
    clean = {k: v for k, v in os.environ.items() if k not in (IN_VM_ENV, "CI")}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", *args],
        cwd=tmp_path,
        env={**clean, "PYTHONPATH": str(REPO), **env},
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


SCRATCH_COLLECTION = {
    "test_skips_at_import.py": 'import pytest\npytest.skip("no such tool", allow_module_level=True)\n',
    "test_importorskips.py": 'import pytest\npytest.importorskip("no_such_module_anywhere")\n',
    "test_empty.py": "HELPER = 1\n",
    "test_fixture_skips.py": (
        "import pytest\n\n@pytest.fixture\ndef tool():\n    pytest.skip('no tool')\n\n"
        "def test_uses_tool(tool):\n    pass\n"
    ),
    "test_fine.py": "def test_plain():\n    pass\n",
}


def test_in_ci_a_module_skipped_or_empty_at_collection_fails_the_run(tmp_path: Path) -> None:
    run_scratch(tmp_path)  # lays out the conftest
    (tmp_path / "test_scratch.py").unlink()
    for name, text in SCRATCH_COLLECTION.items():
        (tmp_path / name).write_text(text)
    local = run_scratch_again(tmp_path)
    assert local.returncode == 0 and "1 passed, 3 skipped" in local.stdout, local.stdout
    ci = run_scratch_again(tmp_path, CI="true")
    assert ci.returncode != 0 and "3 errors during collection" in ci.stdout, ci.stdout
    for name in ("test_skips_at_import.py", "test_importorskips.py"):
        assert f"{name}: skipped in CI" in ci.stdout and "at collection" in ci.stdout, ci.stdout
    assert "test_empty.py: collected no test" in ci.stdout, ci.stdout
    fixture = run_scratch_again(tmp_path, "test_fixture_skips.py", "test_fine.py", CI="true")
    assert fixture.returncode == 1 and "1 passed, 1 error" in fixture.stdout, fixture.stdout
    assert "skipped in CI" in fixture.stdout and "no tool" in fixture.stdout


def test_a_test_that_needs_hugadb_where_there_is_none_fails_naming_the_fetch_script(tmp_path: Path) -> None:
    run_scratch(tmp_path)  # lays out the conftest
    (tmp_path / "test_scratch.py").write_text("def test_reads(hugadb_dir):\n    assert hugadb_dir.is_dir()\n")
    out = run_scratch_again(tmp_path, EXO_HUGADB=str(tmp_path / "nowhere"))
    assert out.returncode == 1 and "1 error" in out.stdout, out.stdout  # at setup, in the fixture
    assert f"HuGaDB not found at {tmp_path / 'nowhere'}: run scripts/fetch-hugadb.sh DIR" in out.stdout
    assert "EXO_HUGADB=DIR" in out.stdout and "FileNotFoundError" not in out.stdout
