"""Session-wide test plumbing: where ``@pytest.mark.vcan`` tests run (docs/method.md §10).

With a usable vcan0 (AF_CAN + vcan0 up, or inside the test VM: EXO_IN_VCAN_VM=1) vcan tests run here;
otherwise they are deselected and tests/vcan/test_vcan_in_vm.py runs them all inside one VM. In CI
(CI=true) any skip is a failure — ``skip``/``skipif`` marks, ``pytest.skip()`` and ``importorskip``
alike, raised in a test, a fixture or while a module is collected — and so is a test module or class
that collects no test: a missing tool, data set or privilege cannot hide behind a skip, nor a module
drop out unseen; ``scripts/setup.sh`` installs what the suite needs. Inside the VM torch is blocked
(about 60 s to import there). ``hugadb_dir`` is the HuGaDB folder: ``$EXO_HUGADB``, by default the
data folder the CI machine keeps beside the repository (``scripts/fetch-hugadb.sh`` fetches it).
Keep this file free of heavy imports: the VM loads it too.
"""

from __future__ import annotations

import importlib.abc
import os
import sys
from collections.abc import Generator, Sequence
from pathlib import Path
from types import ModuleType

import pytest

from tools.vm import IN_VM_ENV, vcan0_usable

IN_VM = os.environ.get(IN_VM_ENV) == "1"
IN_CI = os.environ.get("CI", "").lower() == "true"
CI_SKIP = "skipped in CI (CI=true: a skip counts as a failure)"
HUGADB_ENV = "EXO_HUGADB"
HUGADB_DEFAULT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "hugadb"
DESELECTED_FILES = pytest.StashKey[set[Path]]()
VM_REPORT = pytest.StashKey[list[str]]()


class _NoTorchInVm(importlib.abc.MetaPathFinder):
    """Refuse ``import torch`` inside the VM: vcan tests must stay lean."""

    def find_spec(self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None) -> None:
        if fullname == "torch" or fullname.startswith("torch."):
            raise ImportError("torch must not be imported by vcan tests (the VM emulates the CPU: ~60 s)")
        return None


if IN_VM:
    sys.meta_path.insert(0, _NoTorchInVm())


def pytest_configure(config: pytest.Config) -> None:
    config.stash[DESELECTED_FILES] = set()
    config.stash[VM_REPORT] = []


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if vcan0_usable():
        return
    vcan = [item for item in items if item.get_closest_marker("vcan")]
    if vcan:
        config.stash[DESELECTED_FILES] = {item.path for item in vcan}
        config.hook.pytest_deselected(items=vcan)
        items[:] = [item for item in items if not item.get_closest_marker("vcan")]


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    report = yield
    if IN_CI and report.skipped and not hasattr(report, "wasxfail"):
        kind = "vcan test" if item.get_closest_marker("vcan") else "test"
        report.outcome = "failed"
        report.longrepr = f"{kind} {CI_SKIP}: {_skip_reason(report)}"
    return report


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(
    collector: pytest.Collector,
) -> Generator[None, pytest.CollectReport, pytest.CollectReport]:
    """In CI, a module skipped while collected (module-level ``pytest.skip``, ``importorskip``) and a
    test module or class that collects no test are collection errors: the run fails, it does not shrink."""
    report = yield
    if not IN_CI:
        return report
    if report.skipped:
        report.outcome = "failed"
        report.longrepr = f"{collector.nodeid}: {CI_SKIP} at collection: {_skip_reason(report)}"
    elif report.passed and isinstance(collector, pytest.Module | pytest.Class) and not report.result:
        report.outcome = "failed"
        report.longrepr = f"{collector.nodeid}: collected no test (CI=true: an empty test module fails)"
    return report


def _skip_reason(report: pytest.TestReport | pytest.CollectReport) -> str:
    return str(report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr)


@pytest.fixture(scope="session")
def hugadb_dir() -> Path:
    """The HuGaDB v1 folder (``$EXO_HUGADB``); a test that needs it fails, naming how to get it."""
    root = Path(os.environ.get(HUGADB_ENV) or HUGADB_DEFAULT)
    if not (root / "corrupted_gyro_files.txt").is_file():
        pytest.fail(
            f"HuGaDB not found at {root}: run scripts/fetch-hugadb.sh DIR, then set {HUGADB_ENV}=DIR",
            pytrace=False,
        )
    return root


@pytest.fixture
def deselected_vcan_files(request: pytest.FixtureRequest) -> set[Path]:
    """Files of the vcan tests this session deselected (the VM runner must cover them)."""
    return request.config.stash[DESELECTED_FILES]


@pytest.fixture
def vcan_vm_report(request: pytest.FixtureRequest) -> list[str]:
    """Lines appended here are printed in the terminal summary (CI logs)."""
    return request.config.stash[VM_REPORT]


def pytest_terminal_summary(terminalreporter: pytest.TerminalReporter) -> None:
    lines = terminalreporter.config.stash.get(VM_REPORT, [])
    if lines:
        terminalreporter.section("vcan tests in the VM")
        for line in lines:
            terminalreporter.write_line(line)
