"""``--dataset csv`` through ``exo-daemon train`` and ``eval``: every protocol on the example folder, and
HuGaDB converted to csv giving the HuGaDB path's report (docs/datasets.md)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
import yaml

from exo_daemon.cli import main
from exo_daemon.config import packaged_config, to_mapping
from exo_daemon.datasets import csv_recordings as cr
from exo_daemon.datasets import hugadb as h
from exo_daemon.evaluation import sources
from firmware_sim.cli import main as sim_main

EXAMPLE = Path(__file__).parent / "data" / "csv_example"
STEPS = 300  # every participant shows two terrains or more within it
# Small K for speed; no dropout: its masks come from torch's unseeded global generator, so offline
# training (lopo) is not repeatable run to run with it, whatever the dataset.
SAME = {"skc": {"prototypes": 300, "active": [30, 10, 3]}, "training": {"dropout": 0.0}}


def _report(out: Path) -> dict[str, Any]:
    return dict(json.loads((out / "report.json").read_text(encoding="utf-8")))


def test_train_and_every_protocol_run_on_the_example_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = cr.load_montage(EXAMPLE)
    pids = cr.list_participants(EXAMPLE)
    steps = {p: sources.csv_ticks(EXAMPLE, p, config, STEPS).steps for p in pids}
    common = ["--dataset", "csv", "--data", str(EXAMPLE), "--max-steps", str(STEPS), "--jobs", "1"]

    assert main(["eval", *common, "--nets", "control,latent_gvf", "--out", str(tmp_path / "pre")]) == 0
    report = _report(tmp_path / "pre")
    assert report["participants"] == pids and report["terrains"] == list(config.terrains)
    assert report["meta"]["steps"] == {f"{p}_seed0": n for p, n in steps.items()}
    assert report["meta"]["montage"] == config.montage.name

    for protocol in ("split", "lopo"):
        out = tmp_path / protocol
        assert main(["eval", *common, "--protocol", protocol, "--out", str(out)]) == 0
        report = _report(out)
        assert report["protocol"] == protocol and report["participants"] == pids
        for net in report["nets"].values():
            assert set(net["heldout"]["accuracy"]["per_participant"]) == set(pids)

    model = tmp_path / "m.safetensors"
    nets = ["--nets", "control,windowed_latent_gvf"]
    train = ["train", *common[:-2], *nets, "--participants", *pids[:-1], "--out", str(model)]
    assert main(train) == 0 and model.stat().st_size > 0
    frozen = tmp_path / "frozen"
    argv = ["eval", *common, "--protocol", "frozen", "--init", str(model), "--participants", pids[-1]]
    capsys.readouterr()
    assert main([*argv, "--out", str(frozen)]) == 0  # no --nets: the nets the model holds
    report = _report(frozen)
    # the deployed net (the config's policy.net) first, as the model holds them
    assert list(report["nets"]) == ["windowed_latent_gvf", "control"] and report["baselines"] == {}
    held = report["nets"]["windowed_latent_gvf"]["heldout"]["accuracy"]["per_participant"]
    assert set(held) == {pids[-1]}
    assert "No baselines" in capsys.readouterr().out
    text = (frozen / "report.md").read_text(encoding="utf-8")
    assert "No baselines" in text and "Friedman across the nets: not computed" in text
    assert main([*argv, "--nets", "latent_gvf", "--out", str(tmp_path / "none")]) == 2  # before any data
    err = capsys.readouterr().err
    assert "--nets: model" in err and "holds no ['latent_gvf'] net" in err and "label-free" not in err
    assert not (tmp_path / "none").exists()
    assert main(["eval", *common, "--montage", "acc_emg", "--out", str(tmp_path / "m2")]) == 2
    assert "--montage is HuGaDB's" in capsys.readouterr().err


def test_a_malformed_folder_fails_with_the_reason(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = tmp_path / "data"
    shutil.copytree(EXAMPLE, data)
    (data / cr.MONTAGE_FILE).unlink()
    assert main(["train", "--dataset", "csv", "--data", str(data), "--out", str(tmp_path / "m")]) == 2
    assert f"{data / cr.MONTAGE_FILE}: missing" in capsys.readouterr().err
    shutil.copy(EXAMPLE / cr.MONTAGE_FILE, data / cr.MONTAGE_FILE)
    bad = data / "p2_1.csv"
    lines = bad.read_text(encoding="utf-8").splitlines()
    lines[3] = lines[3].rsplit(",", 1)[0] + ",swimming"
    bad.write_text("\n".join(lines) + "\n", encoding="utf-8")
    argv = ["eval", "--dataset", "csv", "--data", str(data), "--max-steps", "40", "--jobs", "1"]
    assert main([*argv, "--participants", "p2", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert f"{bad}: line 4, column {len(lines[0].split(','))} (terrain): 'swimming'" in err
    assert main(["train", "--dataset", "csv", "--data", str(data), "--out", str(tmp_path / "m")]) == 2
    assert f"{bad}: line 4" in capsys.readouterr().err


HUGADB_FILES = {"01": ("01", "02"), "03": ("14", "15")}  # short files; 03 is on the corrupted-gyro list


@pytest.fixture(scope="module")
def hugadb_slice(hugadb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("hugadb")
    for pid, sessions in HUGADB_FILES.items():
        for s in sessions:
            shutil.copy(hugadb_dir / f"HuGaDB_v1_various_{pid}_{s}.txt", root)
    shutil.copy(hugadb_dir / h.DEFECT_LIST_NAME, root)
    return root


@pytest.mark.parametrize("protocol", ["prequential", "lopo"])
def test_hugadb_converted_to_csv_gives_the_hugadb_report(
    hugadb_slice: Path, tmp_path: Path, protocol: str
) -> None:
    data = tmp_path / "csv"
    convert = ["convert", "hugadb", str(hugadb_slice), "--out", str(data), "--format", "csv-dataset"]
    assert sim_main(convert) == 0
    assert {p.name for p in data.glob("*.csv")} == {
        f"{p}_{s}.csv" for p, ss in HUGADB_FILES.items() for s in ss
    }
    with (data / cr.MONTAGE_FILE).open("a", encoding="utf-8") as f:  # the same overlay on both paths
        f.write(yaml.safe_dump(SAME))
    mapping = to_mapping(packaged_config("hugadb_full"))
    mapping["skc"] = SAME["skc"]
    mapping["training"]["dropout"] = 0.0
    (tmp_path / "small.yaml").write_text(yaml.safe_dump(mapping), encoding="utf-8")
    common = ["--max-steps", "400", "--jobs", "1", "--protocol", protocol, "--nets", "control,latent_gvf"]
    hug = ["--dataset", "hugadb", "--data", str(hugadb_slice), "--config", str(tmp_path / "small.yaml")]
    assert main(["eval", *hug, *common, "--out", str(tmp_path / "h")]) == 0
    assert main(["eval", "--dataset", "csv", "--data", str(data), *common, "--out", str(tmp_path / "c")]) == 0
    a, b = _report(tmp_path / "h"), _report(tmp_path / "c")
    assert a["meta"]["config_digest"] == b["meta"]["config_digest"]
    assert (a.pop("dataset"), b.pop("dataset")) == ("hugadb", "csv")
    a.pop("meta"), b.pop("meta")
    assert a["participants"] == list(HUGADB_FILES)
    assert a == b  # every accuracy, count and statistic
