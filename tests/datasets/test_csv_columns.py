"""``convert hugadb --format csv-dataset --columns``: a montage no packaged config has (one shank IMU)."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.cli import main
from exo_daemon.datasets import csv_recordings as cr
from exo_daemon.datasets import hugadb as h
from firmware_sim.cli import main as sim_main

SHANK = ("acc_rs_x", "acc_rs_y", "acc_rs_z", "gyro_rs_x", "gyro_rs_y", "gyro_rs_z")
FILES = {"01": ("01",), "03": ("14",)}  # short files; 03's gyros are on the corrupted-gyro list


@pytest.fixture(scope="module")
def hugadb_slice(hugadb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("hugadb")
    for pid, sessions in FILES.items():
        for s in sessions:
            shutil.copy(hugadb_dir / f"HuGaDB_v1_various_{pid}_{s}.txt", root)
    shutil.copy(hugadb_dir / h.DEFECT_LIST_NAME, root)
    return root


def _columns(path: Path) -> dict[str, list[str]]:
    with path.open(encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    return {name: [r[i] for r in rows[1:]] for i, name in enumerate(rows[0])}


def test_one_shank_imu_as_a_csv_dataset_evaluates_held_out(hugadb_slice: Path, tmp_path: Path) -> None:
    full, shank = tmp_path / "full", tmp_path / "shank"
    convert = ["convert", "hugadb", str(hugadb_slice), "--format", "csv-dataset"]
    assert sim_main([*convert, "--out", str(full)]) == 0
    # given out of order: the montage keeps its own order (x, y, z of each sensor side by side)
    assert sim_main([*convert, "--out", str(shank), "--columns", ",".join(reversed(SHANK))]) == 0
    config = cr.load_montage(shank)
    assert config.montage.names == SHANK and config.montage.name == "hugadb_full_columns"
    assert [s.kind for s in config.montage.signals] == ["accelerometer"] * 3 + ["gyroscope"] * 3
    assert config.terrains == h.TERRAINS
    for p, ss in FILES.items():
        for s in ss:
            a, b = _columns(full / f"{p}_{s}.csv"), _columns(shank / f"{p}_{s}.csv")
            assert list(b) == ["t", *SHANK, "terrain"]
            assert all(a[k] == b[k] for k in b), (p, s)  # the same cells as the full conversion's
    assert all(v == "" for v in _columns(shank / "03_14.csv")["gyro_rs_x"])  # a corrupted gyro: empty
    out = tmp_path / "lopo"
    assert main(["eval", "--dataset", "csv", "--data", str(shank), "--protocol", "lopo", "--max-steps", "300",
                 "--nets", "windowed_latent_gvf", "--jobs", "1", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["participants"] == list(FILES) and report["meta"]["montage"] == "hugadb_full_columns"
    assert set(report["nets"]) == {"windowed_latent_gvf", "no_gvf"}
    assert np.isfinite(report["nets"]["no_gvf"]["heldout"]["accuracy"]["mean"])


def test_unknown_columns_and_columns_on_a_can_log_are_refused(
    hugadb_slice: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    convert = ["convert", "hugadb", str(hugadb_slice), "--out", str(tmp_path / "o")]
    assert sim_main([*convert, "--format", "csv-dataset", "--columns", "acc_rs_x,knee_r"]) == 2
    err = capsys.readouterr().err
    assert "--columns: knee_r not in montage hugadb_full" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()
    assert sim_main([*convert, "--columns", "acc_rs_x"]) == 2
    assert "--columns needs --format csv-dataset" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
