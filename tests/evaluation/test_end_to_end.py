"""``exo-daemon eval`` end to end: synthetic participants through the real pipeline, small K."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.cli import main
from exo_daemon.config import config_from_dict, to_mapping
from exo_daemon.evaluation import runner, sources
from exo_daemon.evaluation.report import to_json

SMALL = {"skc": {"prototypes": 500, "active": [50, 10, 3]}, "learner": {"requantize_every": 50}}
STEPS = 200


@pytest.fixture(scope="module")
def small_config_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import yaml

    path = tmp_path_factory.mktemp("cfg") / "small.yaml"
    mapping = to_mapping(config_from_dict(SMALL))
    mapping.pop("montage")  # the packaged montage stays (load_config replaces a given one whole)
    path.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    return path


def test_stream_is_test_then_train_and_deterministic() -> None:
    config = config_from_dict(SMALL)
    ticks = sources.synthetic_ticks("01", config, max_steps=80)
    a = runner.stream(config, ticks, ("control", "latent_gvf"))
    b = runner.stream(config, ticks, ("control", "latent_gvf"))
    np.testing.assert_array_equal(a.predictions, b.predictions)
    for net in ("control", "latent_gvf"):
        np.testing.assert_array_equal(a.decisions[net], b.decisions[net])
        assert a.final_decisions[net].shape == (80,)
    np.testing.assert_array_equal(a.labels, ticks.labels)
    assert ((a.states >= 0) & (a.states <= 1)).all()
    other = runner.stream(config, ticks, ("control",), seed=1)
    assert not np.array_equal(other.predictions, a.predictions)  # another seed, other prototypes


def test_eval_cli_writes_a_consistent_report(small_config_file: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = [
        "eval",
        "--dataset",
        "synthetic",
        "--participants",
        "01",
        "02",
        "--config",
        str(small_config_file),
    ]
    argv += ["--out", str(out), "--max-steps", str(STEPS), "--jobs", "1"]
    assert main(argv) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["dataset"] == "synthetic" and data["participants"] == ["01", "02"]
    assert data["terrains"] == list(config_from_dict(SMALL).terrains)
    assert set(data["nets"]) == {
        "control",
        "input_gvf",
        "latent_gvf",
        "multiscale_gvf",
        "windowed_latent_gvf",
    }
    assert data["meta"]["variant_gvf_gammas"] == [0.94, 0.8, 0.5, 0.98]  # the packaged overlay
    for net in data["nets"].values():
        for key in ("prequential_accuracy", "final_accuracy"):
            pp = net[key]["per_participant"]
            assert set(pp) == {"01", "02"} and all(0 <= v <= 1 for v in pp.values())
            assert net[key]["mean"] == pytest.approx(np.mean(list(pp.values())))
        assert set(net["per_terrain"]) == set(data["terrains"])
        assert 0 <= net["int8_agreement"] <= 1
    assert {"kruskal_p", "dunn"} <= set(data["stats"])
    assert set(data["gvf_nrmse"]["per_signal"]) == set(config_from_dict(SMALL).montage.names)
    # the participants' own files agree with the report
    for pid in ("01", "02"):
        own = json.loads((out / "participants" / f"{pid}_seed0.json").read_text())
        assert own["n_steps"] == STEPS
        got = data["nets"]["latent_gvf"]["final_accuracy"]["per_participant"][pid]
        assert own["nets"]["latent_gvf"]["final_accuracy"] == pytest.approx(got)
    md = (out / "report.md").read_text()
    assert "| Latent GVF Policy Net |" in md and "| Multi-timescale GVF Policy Net (ours) |" in md
    for png in ("convergence.png", "confusion.png", "gvf_predictions.png"):
        assert (out / png).stat().st_size > 1000
    assert "| Multi-timescale GVF Policy Net (ours) | " in md.split("## Against")[1]  # the Δ table
    # --rebuild re-renders the same numbers from the participants' files alone
    (out / "report.md").unlink()
    (out / "confusion.png").unlink()
    assert main(["eval", "--dataset", "synthetic", "--out", str(out), "--rebuild"]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["nets"] == data["nets"] and again["stats"]["kruskal_p"] == data["stats"]["kruskal_p"]
    assert "paper_nets" in again["stats"] and (out / "confusion.png").is_file()
    assert (out / "report.md").read_text().startswith("# Evaluation — synthetic")
    assert main(["eval", "--dataset", "synthetic", "--out", str(tmp_path / "none"), "--rebuild"]) == 2


def test_worker_processes_give_the_in_process_results(tmp_path: Path) -> None:
    config = config_from_dict(SMALL)
    tasks = runner.make_tasks(config, "synthetic", "", ["03", "ab", "04"], ["latent_gvf"], 1, tmp_path, 60)
    here, failed_here = runner.run_all(tasks, jobs=1)
    there, failed_there = runner.run_all(tasks, jobs=2)
    assert [r.participant for r in here] == [r.participant for r in there] == ["03", "04"]
    assert set(failed_here) == set(failed_there) == {"ab_seed0"}
    assert "numbers" in failed_there["ab_seed0"]
    for a, b in zip(here, there, strict=True):
        assert to_json(a.to_dict()) == to_json(
            b.to_dict()
        )  # bit-identical: same config, seed and data in another process


def test_eval_cli_on_a_hugadb_participant(hugadb_dir: Path, tmp_path: Path) -> None:
    import yaml

    from exo_daemon.config import packaged_config

    mapping = to_mapping(packaged_config("hugadb_acc_emg"))
    mapping.update(SMALL)
    cfg = tmp_path / "hugadb_small.yaml"
    cfg.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    out = tmp_path / "out"
    argv = ["eval", "--dataset", "hugadb", "--data", str(hugadb_dir), "--montage", "acc_emg"]
    argv += ["--participants", "02", "--config", str(cfg), "--out", str(out), "--max-steps", "150"]
    assert main([*argv, "--jobs", "1", "--nets", "control,multiscale_gvf"]) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["participants"] == ["02"] and set(data["nets"]) == {"control", "multiscale_gvf"}
    assert data["terrains"][:4] == ["walking", "stairs_up", "stairs_down", "standing"]
    assert data["meta"]["montage"] == "hugadb_acc_emg"
    assert len(data["gvf_nrmse"]["per_signal"]) == 20


@pytest.mark.parametrize("command", ["eval", "train"])
def test_hugadb_without_data_or_exo_hugadb_is_one_line_naming_both(
    command: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("EXO_HUGADB", raising=False)
    assert main([command, "--dataset", "hugadb", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "EXO_HUGADB" in err and "scripts/fetch-hugadb.sh" in err, err
    assert not (tmp_path / "out").exists()


# The shipped demo model (trained on simulated participants 11-20) deciding participants it never saw,
# frozen: no learning and no seed, so this run's figures are fixed by the code and the model. Here they
# are 82.0 % held out (01 90.7 %, 02 73.3 %) and a gate 80.6 %; docs/results/README.md reports the
# deployed net held out at 80.8 ± 3.0 % and its gate at 79.9 % (lopo, participants 01-04, whole sessions).
# ±5 points: wider than that table's spread across participants, as two participants and one circuit are
# fewer (01 and 02 differ by 17 points); a change that moves the mean further changes what ships.
FROZEN_STEPS = 5000  # one circuit of the paper scenario: every terrain, 29 % of it the commonest
DOCUMENTED_HELD_OUT, DOCUMENTED_GATE, TOLERANCE = 0.808, 0.810, 0.05
MARGIN_OVER_MAJORITY = 0.30  # the documented margin is 52 points (80.8 % against 29.0 %)


def test_the_shipped_model_decides_unseen_participants_near_its_documented_accuracy(tmp_path: Path) -> None:
    from exo_daemon.config import default_config

    out = tmp_path / "frozen"
    argv = ["eval", "--dataset", "synthetic", "--protocol", "frozen", "--init", "packaged:paper_synthetic"]
    argv += ["--participants", "01", "02", "--max-steps", str(FROZEN_STEPS), "--jobs", "1", "--out", str(out)]
    assert main([*argv, "--nets", "windowed_latent_gvf"]) == 0
    net = json.loads((out / "report.json").read_text())["nets"]["windowed_latent_gvf"]
    held_out = net["heldout"]["accuracy"]
    assert held_out["mean"] == pytest.approx(DOCUMENTED_HELD_OUT, abs=TOLERANCE)
    assert net["gate"]["accuracy"] == pytest.approx(DOCUMENTED_GATE, abs=TOLERANCE)
    for pid, acc in held_out["per_participant"].items():  # a constant answer scores its terrain's share
        labels = sources.synthetic_ticks(pid, default_config(), max_steps=FROZEN_STEPS).labels
        majority = np.bincount(labels).max() / labels.size
        assert acc >= majority + MARGIN_OVER_MAJORITY, (pid, acc, majority)
