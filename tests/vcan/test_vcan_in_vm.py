"""Host side: run every vcan test of tests/ inside one throwaway VM (docs/method.md §10; tests/conftest.py).

Fails — never skips — when the VM cannot boot, a vcan test fails, or none ran; in CI a skipped vcan
test fails too. When this session can reach vcan0 itself the vcan tests run here and this one passes
at once, with a line saying so.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from tools.vm import VmError, find_vcan_test_files, run_vcan_tests_in_vm, vcan0_usable

TESTS_DIR = Path(__file__).resolve().parents[1]
IN_CI = os.environ.get("CI", "").lower() == "true"


def _write_live(text: str) -> None:
    sys.stdout.write(text)
    sys.stdout.flush()


@pytest.mark.slow
@pytest.mark.long
def test_vcan_tests_pass_inside_vm(
    request: pytest.FixtureRequest,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    deselected_vcan_files: set[Path],
    vcan_vm_report: list[str],
) -> None:
    if vcan0_usable():
        vcan_vm_report.append("vcan0 is usable in this session: the vcan tests ran directly, no VM")
        return
    files = find_vcan_test_files(TESTS_DIR, exclude=[Path(__file__)])
    missing = {f.resolve() for f in deselected_vcan_files} - {f.resolve() for f in files}
    files = sorted({*files, *missing})
    assert files, "no test file under tests/ carries pytest.mark.vcan"
    with capsys.disabled():  # stream the inner pytest live, so CI logs show progress
        print(f"\n--- vcan VM: booting, then pytest -m vcan on {len(files)} file(s) ---", flush=True)
        try:
            result = run_vcan_tests_in_vm(
                request.config.rootpath, files, share=tmp_path, ci=IN_CI, on_output=_write_live
            )
        except VmError as error:
            pytest.fail(f"cannot boot the vcan VM: {error}")
        print(f"--- {result.summary()} ---", flush=True)
    tail = result.pytest_output.rstrip().splitlines()[-1:]
    vcan_vm_report.extend([*tail, result.summary()])
    problems = result.problems(ci=IN_CI)
    assert not problems, (
        "; ".join(problems)
        + f"\n{result.summary()}\n--- inner pytest ---\n{result.pytest_output[-6000:]}"
        + f"\n--- VM console (tail) ---\n{result.console_log[-3000:]}"
    )
