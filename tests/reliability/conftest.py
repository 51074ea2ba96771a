"""Fault-matrix plumbing: each case records one row; the session writes them all as JSON (docs/reliability.md).

A row's ``passed`` is the test's own outcome. The JSON lands in the session's base temp dir, in
``$EXO_MATRIX_JSON`` when set, and next to ``--junitxml`` when given (how the vcan VM hands its rows
back). ``python -m exo_daemon.reliability.report`` turns the rows into docs/reliability.md; the test
command itself never writes tracked files. Keep this file free of torch: the VM loads it too.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Generator, Iterator
from pathlib import Path
from typing import Any

import pytest

from exo_daemon.reliability.report import MATRIX_ENV, MATRIX_NAME

ROWS = pytest.StashKey[dict[str, dict[str, Any]]]()
Record = Callable[..., None]


def _rows(config: pytest.Config) -> dict[str, dict[str, Any]]:
    return config.stash.setdefault(ROWS, {})


@pytest.fixture(scope="session")
def _matrix_writer(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[None]:
    yield
    rows = list(_rows(request.config).values())
    if not rows:
        return
    targets = [tmp_path_factory.getbasetemp() / MATRIX_NAME]
    if os.environ.get(MATRIX_ENV):
        targets.append(Path(os.environ[MATRIX_ENV]))
    xml = getattr(request.config.option, "xmlpath", None)
    if xml:
        targets.append(Path(xml).parent / MATRIX_NAME)
    for path in targets:
        path.parent.mkdir(parents=True, exist_ok=True)
        old = json.loads(path.read_text(encoding="utf-8")) if path.is_file() and path != targets[0] else []
        merged = {r["test"]: r for r in [*old, *rows]}
        path.write_text(json.dumps(list(merged.values()), indent=1) + "\n", encoding="utf-8")


@pytest.fixture
def matrix_row(request: pytest.FixtureRequest, _matrix_writer: None) -> Record:
    """``matrix_row(fault=..., injection=..., expected=..., ...)`` records this case's result row."""

    def record(**fields: Any) -> None:
        _rows(request.config)[request.node.nodeid] = {"test": request.node.nodeid, **fields, "passed": False}

    return record


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    report = yield
    row = _rows(item.config).get(item.nodeid)
    if row is not None and report.when == "call":
        row["passed"] = report.passed
    return report
