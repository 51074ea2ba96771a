"""Shared fixtures: small synthetic HuGaDB-format folders (the real one is ``hugadb_dir``, tests/conftest.py)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.datasets.hugadb import RAW_COLUMNS

WriteFile = Callable[[Path, "np.ndarray | Sequence[str]"], None]
MakeRows = Callable[[int], np.ndarray]


def _write_hugadb_file(path: Path, rows: np.ndarray | Sequence[str]) -> None:
    head = ["#Activity\twalking ", "#ActivityID\t1 ", "#Date 10-26-17-47", "\t".join(RAW_COLUMNS)]
    body = [r if isinstance(r, str) else "\t".join(str(int(v)) for v in r) for r in rows]
    path.write_text("\n".join(head + body) + "\n", encoding="utf-8")


@pytest.fixture
def write_hugadb_file() -> WriteFile:
    """Writes a file in HuGaDB's layout: 3 '#' header lines, the column names, tab-separated rows."""
    return _write_hugadb_file


@pytest.fixture
def quiet_rows() -> MakeRows:
    """``n`` plausible rows: acc at 1 g on z, gyro still, EMG 100, walking."""

    def make(n: int) -> np.ndarray:
        rows = np.zeros((n, len(RAW_COLUMNS)), dtype=np.int64)
        for c, name in enumerate(RAW_COLUMNS):
            if name.startswith("acc_") and name.endswith("_z"):
                rows[:, c] = 16384
            elif name.startswith("EMG"):
                rows[:, c] = 100
        rows[:, -1] = 1
        return rows

    return make
