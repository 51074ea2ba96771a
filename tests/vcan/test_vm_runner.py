"""The VM runner's pure parts (tools/vm.py), on the host, without booting anything."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from tools.vm import (
    KERNEL_ENV,
    TIMEOUT_ENV,
    RunCounts,
    VmError,
    VmRunResult,
    find_kernel,
    find_vcan_test_files,
    inner_script,
    parse_junit,
    run_vcan_tests_in_vm,
)
from tools.vm import _Follower as Follower

MARK = "pytest.mark." + "vcan"  # spelled apart so this file is not itself picked up as a vcan test file

JUNIT = """<?xml version="1.0" encoding="utf-8"?><testsuites name="pytest tests">
<testsuite name="pytest" errors="1" failures="2" skipped="3" tests="12" time="4.5">
<testcase classname="a" name="t" time="0.1"/></testsuite></testsuites>"""


def result(counts: RunCounts | None, rc: int | None = 0, timed_out: bool = False) -> VmRunResult:
    return VmRunResult(
        wall_time_s=12.0,
        timed_out=timed_out,
        vm_returncode=0,
        setup_log="modprobe: FATAL: Module vcan not found",
        pytest_returncode=rc,
        counts=counts,
        pytest_output="",
        console_log="",
    )


def test_parse_junit_sums_the_testsuite_totals() -> None:
    counts = parse_junit(JUNIT)
    assert counts == RunCounts(tests=12, failures=2, errors=1, skipped=3, time_s=4.5)
    assert counts.passed == 6


def test_parse_junit_rejects_a_report_without_testsuite() -> None:
    with pytest.raises(ValueError, match="testsuite"):
        parse_junit("<testsuites/>")


def test_clean_run_has_no_problems_and_reports_wall_time() -> None:
    run = result(RunCounts(tests=9, time_s=3.0))
    assert run.problems(ci=True) == []
    assert "9 passed" in run.summary() and "12.0 s" in run.summary()


@pytest.mark.parametrize(
    ("run", "needle"),
    [
        (result(RunCounts(tests=0), rc=5), "zero vcan tests ran"),
        (result(RunCounts(tests=4, skipped=4)), "zero vcan tests ran"),
        (result(RunCounts(tests=4, failures=1), rc=1), "1 vcan test(s) failed"),
        (result(None, rc=None), "Module vcan not found"),
        (result(None, rc=None, timed_out=True), "hard timeout"),
        (result(None, rc=2), "no readable JUnit"),
    ],
)
def test_failed_runs_say_why(run: VmRunResult, needle: str) -> None:
    assert any(needle in p for p in run.problems(ci=False)), run.problems(ci=False)


def test_a_skip_fails_only_in_ci() -> None:
    run = result(RunCounts(tests=4, skipped=1))
    assert run.problems(ci=False) == []
    assert any("skipped" in p for p in run.problems(ci=True))


def test_vcan_test_files_are_found_by_their_marker(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    marked = tmp_path / "a" / "test_marked.py"
    marked.write_text(f"import pytest\npytestmark = {MARK}\n")
    decorated = tmp_path / "test_decorated.py"
    decorated.write_text(f"import pytest\n@{MARK}\ndef test_x(): pass\n")
    (tmp_path / "test_plain.py").write_text("def test_y(): pass  # mentions vcan0 only\n")
    (tmp_path / "helper.py").write_text(f"X = '{MARK}'\n")
    runner = tmp_path / "test_runner.py"
    runner.write_text(f"# {MARK}\n")
    assert find_vcan_test_files(tmp_path, exclude=[runner]) == sorted([marked, decorated])


def _fake_kernel(boot: Path, modules: Path, version: str, with_vcan: bool) -> Path:
    vmlinuz = boot / f"vmlinuz-{version}"
    vmlinuz.write_bytes(b"\0")
    can_dir = modules / version / "kernel/drivers/net/can"
    can_dir.mkdir(parents=True)
    if with_vcan:
        (can_dir / "vcan.ko.xz").write_bytes(b"\0")
    return vmlinuz


def test_find_kernel_takes_the_newest_with_vcan(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KERNEL_ENV, raising=False)
    boot, modules = tmp_path / "boot", tmp_path / "modules"
    boot.mkdir()
    _fake_kernel(boot, modules, "6.1.0-9-amd64", with_vcan=True)
    newest_with_vcan = _fake_kernel(boot, modules, "6.1.0-58-amd64", with_vcan=True)
    _fake_kernel(boot, modules, "6.12.0-1-amd64", with_vcan=False)
    assert find_kernel(boot, modules) == newest_with_vcan


def test_find_kernel_without_one_names_the_packages(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(KERNEL_ENV, raising=False)
    with pytest.raises(VmError, match="linux-image-amd64"):
        find_kernel(tmp_path, tmp_path)
    monkeypatch.setenv(KERNEL_ENV, str(tmp_path / "nope"))
    with pytest.raises(VmError, match="not a file"):
        find_kernel(tmp_path, tmp_path)


def test_inner_script_is_valid_sh_and_runs_only_the_given_files(tmp_path: Path) -> None:
    files = [tmp_path / "tests dir" / "test_a.py", tmp_path / "test_b.py"]
    script = inner_script(Path("/repo"), Path("/venv/bin/python"), files, tmp_path, ci=True, timeout_s=540)
    path = tmp_path / "inner.sh"
    path.write_text(script)
    subprocess.run(["sh", "-n", str(path)], check=True)
    assert "modprobe vcan" in script and "ip link set up vcan0" in script
    assert "-m pytest -m vcan" in script and "timeout -s KILL 540" in script
    assert f"'{files[0]}'" in script and str(files[1]) in script
    assert "EXO_IN_VCAN_VM=1" in script and "export CI=true" in script
    assert "unset CI" in inner_script(Path("/r"), Path("/p"), files, tmp_path, ci=False, timeout_s=9)


def test_follower_hands_over_only_new_text(tmp_path: Path) -> None:
    log = tmp_path / "pytest.log"
    seen: list[str] = []
    follower = Follower(log, seen.append)
    follower.poll()  # file not there yet
    log.write_text("collected 2 items\n")
    follower.poll()
    with log.open("a") as f:
        f.write("a.py::t PASSED\n")
    follower.poll()
    follower.poll()
    assert seen == ["collected 2 items\n", "a.py::t PASSED\n"]


def test_bad_timeout_setting_is_a_clear_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(TIMEOUT_ENV, "ten minutes")
    with pytest.raises(VmError, match=TIMEOUT_ENV):
        run_vcan_tests_in_vm(tmp_path, [tmp_path / "test_x.py"], share=tmp_path, ci=False)
    monkeypatch.delenv(TIMEOUT_ENV)
    with pytest.raises(VmError, match="no vcan test files"):
        run_vcan_tests_in_vm(tmp_path, [], share=tmp_path, ci=False)
