"""The prequential protocol's label-only baselines (protocols.prequential_baselines) and their report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.config import config_from_dict, to_mapping
from exo_daemon.evaluation import metrics, protocols, sources


def _streams(seed: int = 0) -> list[np.ndarray]:
    """Small label streams: runs of terrains, some unlabelled ticks, one stream with none labelled."""
    rng = np.random.default_rng(seed)
    out = [
        np.array([], dtype=np.int64),
        np.array([-1, -1, -1], dtype=np.int64),
        np.array([2], dtype=np.int64),
    ]
    for _ in range(30):
        runs = [np.full(rng.integers(1, 6), rng.integers(-1, 4)) for _ in range(rng.integers(1, 8))]
        out.append(np.concatenate(runs).astype(np.int64))
    return out


def _brute_majority(y: np.ndarray, k: int) -> list[int]:
    votes = []
    for t in range(y.size):
        seen = [int(v) for v in y[:t] if v >= 0]
        if not seen:
            votes.append(-1)
            continue
        counts = [seen.count(c) for c in range(k)]
        votes.append(counts.index(max(counts)))  # ties: the lower terrain index
    return votes


def _brute_persistence(y: np.ndarray, lag: int) -> list[int]:
    return [int(y[t - lag]) if t >= lag and y[t - lag] >= 0 else -1 for t in range(y.size)]


def _brute_scores(votes: list[int], y: np.ndarray, k: int) -> tuple[float, float]:
    scored = [(v, int(c)) for v, c in zip(votes, y, strict=True) if c >= 0]
    if not scored:
        return float("nan"), float("nan")
    acc = sum(v == c for v, c in scored) / len(scored)
    recalls = [
        sum(v == c for v, c in scored if c == cls) / sum(c == cls for _, c in scored)
        for cls in range(k)
        if any(c == cls for _, c in scored)
    ]
    return acc, sum(recalls) / len(recalls)


def test_running_majority_matches_brute_force() -> None:
    for y in _streams():
        assert protocols.running_majority_votes(y, 4).tolist() == _brute_majority(y, 4)


@pytest.mark.parametrize("lag", [1, 2, 3, 33])
def test_persistence_matches_brute_force(lag: int) -> None:
    for y in _streams(1):
        assert protocols.persistence_votes(y, lag).tolist() == _brute_persistence(y, lag)


def test_persistence_needs_a_lag() -> None:
    with pytest.raises(ValueError, match="lag"):
        protocols.persistence_votes(np.array([0, 1], dtype=np.int64), 0)


def test_baseline_scores_count_no_decision_as_wrong() -> None:
    for y in _streams(2):
        got = protocols.prequential_baselines(y, 4, rate_hz=2.6)  # round(2.6) = 3 ticks
        for name, votes in (
            ("majority", _brute_majority(y, 4)),
            ("persistence_1s", _brute_persistence(y, 3)),
        ):
            acc, bal = _brute_scores(votes, y, 4)
            np.testing.assert_allclose(got[name]["accuracy"], acc, equal_nan=True)
            np.testing.assert_allclose(got[name]["balanced_accuracy"], bal, equal_nan=True)
            assert len(got[name]["per_terrain"]) == 4


def test_no_decision_is_wrong_in_per_class_recall() -> None:
    rec = metrics.per_class_accuracy([metrics.NO_DECISION, 0, 1, metrics.NO_DECISION], [0, 0, 1, 1], 3)
    np.testing.assert_array_equal(rec[:2], [0.5, 0.5])
    assert np.isnan(rec[2])
    with pytest.raises(ValueError, match="class index"):
        metrics.per_class_accuracy([0, 0], [0, 3], 3)


SMALL = {"skc": {"prototypes": 300, "active": [30, 10, 3]}, "learner": {"requantize_every": 50}}
STEPS = 120


def test_small_prequential_run_reports_the_baselines(tmp_path: Path) -> None:
    import yaml

    from exo_daemon.cli import main

    cfg = tmp_path / "small.yaml"
    mapping = to_mapping(config_from_dict(SMALL))
    mapping.pop("montage")
    cfg.write_text(yaml.safe_dump(mapping), encoding="utf-8")
    out = tmp_path / "out"
    common = [
        "eval",
        "--dataset",
        "synthetic",
        "--config",
        str(cfg),
        "--out",
        str(out),
        "--max-steps",
        str(STEPS),
    ]
    argv = [*common, "--participants", "01", "02", "--nets", "control", "--jobs", "1"]
    assert main(argv) == 0
    data = json.loads((out / "report.json").read_text())
    assert data["protocol"] == "prequential"
    config = config_from_dict(SMALL)
    for pid in ("01", "02"):
        labels = sources.synthetic_ticks(pid, config, max_steps=STEPS).labels
        want = protocols.prequential_baselines(labels, len(config.terrains), config.loop.rate_hz)
        for base in ("majority", "persistence_1s"):
            for field in ("accuracy", "balanced_accuracy"):
                entry = data["baselines"][base][field]
                assert set(entry) == {"mean", "sd", "per_participant"}
                assert entry["per_participant"][pid] == pytest.approx(want[base][field])
    pp = data["baselines"]["persistence_1s"]["accuracy"]["per_participant"]
    assert data["baselines"]["persistence_1s"]["accuracy"]["mean"] == pytest.approx(
        np.mean(list(pp.values()))
    )
    assert "prequential_balanced_accuracy" in data["nets"]["control"]
    md = (out / "report.md").read_text()
    assert "| baseline: majority " in md and "| baseline: persistence_1s " in md
    assert "| Policy Net (control) | " in md.split("beside label-only baselines")[1]

    # a report streamed before the baselines existed: --rebuild --add-baselines restores them, keeps
    # the figures byte for byte and says so in meta
    for f in (out / "participants").glob("*.json"):
        d = json.loads(f.read_text())
        d.pop("baselines")
        f.write_text(json.dumps(d))
    figures = {p.name: p.read_bytes() for p in out.glob("*.png")}
    assert main([*common, "--rebuild", "--add-baselines"]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["baselines"] == data["baselines"] and again["nets"] == data["nets"]
    assert again["meta"]["baselines_added_by"]["command"].endswith("--add-baselines")
    assert {p.name: p.read_bytes() for p in out.glob("*.png")} == figures
    assert "added after the nets' run" in (out / "report.md").read_text()
    # streams that differ from the run's (here, cut shorter) are refused
    short = [*common[:-1], str(STEPS - 10), "--rebuild", "--add-baselines"]
    assert main(short) == 2
    assert main([*common, "--add-baselines"]) == 2  # only with --rebuild

    # a run of older code, whose config had other keys (another digest): accepted when every rebuilt
    # stream holds, per terrain, the run's confusion-matrix row sums; refused when one differs
    def older_digest() -> None:
        rep = json.loads((out / "report.json").read_text())
        rep["meta"]["config_digest"] = "0" * 64
        (out / "report.json").write_text(json.dumps(rep))

    older_digest()
    assert main([*common, "--rebuild", "--add-baselines"]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["baselines"] == data["baselines"]
    assert "per-terrain label counts" in again["meta"]["baselines_added_by"]["note"]
    first = sorted((out / "participants").glob("*.json"))[0]
    d = json.loads(first.read_text())
    conf = d["nets"]["control"]["confusion_prequential"]
    walked = [r for r, row in enumerate(conf) if sum(row) > 0]
    col = next(c for c, v in enumerate(conf[walked[0]]) if v > 0)
    conf[walked[0]][col] -= 1  # one tick's label moved to another terrain's row
    conf[(walked[0] + 1) % len(conf)][col] += 1
    first.write_text(json.dumps(d))
    older_digest()
    assert main([*common, "--rebuild", "--add-baselines"]) == 2
