"""The lab's loop: record simulated participants, train on their recordings, evaluate frozen on another."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from exo_daemon import cli
from exo_daemon.config import default_config
from exo_daemon.daemon.service import LABEL_MAX_AGE_S
from exo_daemon.evaluation import sources
from exo_daemon.model import load_model
from exo_daemon.recording import schemas as S
from exo_daemon.recording.reader import read_session


def _fresh_labels(path: Path) -> int:
    """Ticks whose selection the daemon would learn from, counted from the recorded selection channel."""
    sel = read_session(path).topic(S.SELECTION)
    return sum(
        r["selection"] is not None and r["age_s"] is not None and r["age_s"] <= LABEL_MAX_AGE_S for r in sel
    )


@pytest.fixture(scope="module")
def train_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("train")
    for p in ("1", "2"):
        args = ["demo", "--seconds", "3", "--warmup-seconds", "0", "--participant", p, "--record", str(d)]
        assert cli.main(args) == 0
    return d


def test_train_on_recordings_then_eval_frozen_on_another(
    train_dir: Path, demo_recording: tuple[dict[str, Any], Path], tmp_path: Path
) -> None:
    assert sources.list_participants("mcap", str(train_dir)) == ["01", "02"]  # from the files' metadata
    quick = tmp_path / "quick.yaml"
    quick.write_text("training:\n  epochs: 20\n  augment: 0\n", encoding="utf-8")
    model = tmp_path / "model.safetensors"
    args = [
        "train",
        "--dataset",
        "mcap",
        "--data",
        str(train_dir),
        "--config",
        str(quick),
        "--out",
        str(model),
    ]
    assert cli.main([*args, "--jobs", "1"]) == 0
    m = load_model(str(model))
    assert m.trained_on == "mcap" and m.header["participants"] == ["01", "02"]
    fresh = sum(_fresh_labels(p) for p in train_dir.glob("*.mcap"))
    assert m.header["labelled_ticks"] == fresh > 100  # the online freshness rule, not every selection

    test_dir = demo_recording[1].parent  # participant 00's recording: never trained on
    out = tmp_path / "eval"
    args = [
        "eval",
        "--dataset",
        "mcap",
        "--data",
        str(test_dir),
        "--protocol",
        "frozen",
        "--init",
        str(model),
    ]
    assert cli.main([*args, "--config", str(quick), "--out", str(out), "--jobs", "1"]) == 0
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["dataset"] == "mcap" and report["participants"] == ["00"]
    acc = report["nets"][report["deployed_net"]]["heldout"]["accuracy"]["per_participant"]["00"]
    assert 0.0 <= acc <= 1.0


def test_a_tick_is_labelled_only_while_its_selection_is_fresh(
    demo_recording: tuple[dict[str, Any], Path],
) -> None:
    path = demo_recording[1]
    ticks = sources.open_participant("mcap", str(path.parent), "00", default_config())
    labels = [y for _, y in ticks]
    assert sum(y is not None for y in labels) == _fresh_labels(path)
    selections = [r["selection"] for r in read_session(path).topic(S.SELECTION)]
    assert sum(s is not None for s in selections) > sum(y is not None for y in labels)  # withheld: stale
    assert all(y is None or y == s for y, s in zip(labels, selections, strict=True))


def test_a_folder_without_recordings_has_no_participants(tmp_path: Path) -> None:
    assert sources.list_participants("mcap", str(tmp_path)) == []
    with pytest.raises(sources.SourceError, match="no recording of participant"):
        sources.open_participant("mcap", str(tmp_path), "01", default_config())
