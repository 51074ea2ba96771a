"""The csv dataset reader (docs/datasets.md): parsing, session order, resampling, and malformed folders."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import yaml

from exo_daemon.config import ConfigError
from exo_daemon.datasets import csv_recordings as cr
from exo_daemon.datasets.resample import resample_file, resample_ratio
from exo_daemon.evaluation import sources

EXAMPLE = Path(__file__).parent / "data" / "csv_example"
MONTAGE = {
    "montage": {
        "name": "two",
        "signals": [
            {"name": "x", "kind": "accelerometer", "unit": "g", "min": -4.0, "max": 4.0},
            {"name": "z", "kind": "gyroscope", "unit": "deg/s", "min": -500.0, "max": 500.0},
        ],
    },
    "terrains": ["flat", "stairs"],
}


def _folder(tmp_path: Path, files: dict[str, str], montage: object = MONTAGE) -> Path:
    root = tmp_path / "data"
    root.mkdir()
    if montage is not None:
        text = montage if isinstance(montage, str) else yaml.safe_dump(montage)
        (root / cr.MONTAGE_FILE).write_text(text, encoding="utf-8")
    for name, body in files.items():
        (root / name).write_text(body, encoding="utf-8")
    return root


GOOD = "t,x,z,terrain\n0.0,0.1,1.0,flat\n0.01,0.2,2.0,\n0.02,0.3,3.0,stairs\n"


def test_example_folder_reads_with_its_own_montage() -> None:
    overlay = yaml.safe_load((EXAMPLE / cr.MONTAGE_FILE).read_text(encoding="utf-8"))
    config = cr.load_montage(EXAMPLE)
    assert config.montage.names == tuple(s["name"] for s in overlay["montage"]["signals"])
    assert config.terrains == tuple(overlay["terrains"])
    assert cr.list_participants(EXAMPLE) == sorted({p.stem.rsplit("_", 1)[0] for p in EXAMPLE.glob("*.csv")})
    for pid in cr.list_participants(EXAMPLE):
        ticks = sources.open_participant("csv", str(EXAMPLE), pid, config, max_steps=50)
        assert ticks.steps == 50 and ticks.participant == pid
        sample, _ = next(iter(ticks))
        assert sample.values.shape == (len(config.montage.names),)


def test_a_file_round_trips_exactly_with_a_missing_signal_and_unlabelled_rows(tmp_path: Path) -> None:
    root = _folder(tmp_path, {})
    config = cr.load_montage(root)
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.005, 0.006, 40))
    values = np.column_stack([rng.normal(size=40) / 3, np.full(40, np.nan)])
    labels = rng.integers(-1, 2, 40)
    cr.write_file(root / "a_1.csv", config, t, values, labels)
    f = cr.read_file(root / "a_1.csv", config)
    assert np.array_equal(f.t, t) and np.array_equal(f.labels, labels)
    assert np.array_equal(f.values, values, equal_nan=True) and f.missing == ("z",)
    with (root / "a_1.csv").open(newline="") as fh:
        assert next(csv.reader(fh)) == ["t", "x", "z", "terrain"]


def test_sessions_concatenate_in_numeric_order(tmp_path: Path) -> None:
    def session(v: float) -> str:
        rows = "".join(f"{k / 33},{v},0,flat\n" for k in range(40))
        return "t,x,z,terrain\n" + rows

    root = _folder(tmp_path, {"p_10.csv": session(0.3), "p_2.csv": session(0.2), "p_1.csv": session(0.1)})
    config = cr.load_montage(root)
    assert [p.name for p in cr.participant_files(root)["p"]] == ["p_1.csv", "p_2.csv", "p_10.csv"]
    values, labels = cr.load_participant(root, "p", config)
    assert values.shape == (120, 2) and (labels == 0).all()
    assert np.allclose(values[:, 0], np.repeat([0.1, 0.2, 0.3], 40))  # at 33 Hz already: untouched


def test_a_participant_with_empty_signals_is_loaded_with_a_warning_naming_them(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    def session(z: str) -> str:
        return "t,x,z,terrain\n" + "".join(f"{k / 33},0.1,{z},flat\n" for k in range(40))

    root = _folder(tmp_path, {"p_1.csv": session("1.0"), "p_2.csv": session(""), "q_1.csv": session("2.0")})
    config = cr.load_montage(root)
    with caplog.at_level("WARNING", logger=cr.__name__):
        values, _ = cr.load_participant(root, "p", config)
        cr.load_participant(root, "q", config)
    assert np.isnan(values[40:, 1]).all() and not np.isnan(values[:40]).any()
    assert [r.getMessage().split(";")[0] for r in caplog.records] == [
        "csv participant p: z empty in 1 of 2 files"
    ]


def test_each_file_is_resampled_with_the_shared_anti_aliasing_filter(tmp_path: Path) -> None:
    rate = 200.0
    t = np.arange(1000) / rate
    slow = 0.5 * np.sin(2 * np.pi * 1.0 * t)  # 1 Hz: kept
    fast = 100 * np.sin(2 * np.pi * 40.0 * t)  # 40 Hz, above the 16.5 Hz Nyquist of 33 Hz: removed
    labels = (t >= 2.5).astype(np.int64)
    root = _folder(tmp_path, {})
    config = cr.load_montage(root)
    cr.write_file(root / "a_1.csv", config, t, np.column_stack([slow, fast]), labels)
    y, lab = cr.resample(cr.read_file(root / "a_1.csv", config), config)
    up, down = resample_ratio(config.loop.rate_hz, rate)
    expect, expect_labels = resample_file(np.column_stack([slow, fast]), labels, up, down)
    assert np.allclose(y, expect) and np.array_equal(lab, expect_labels)
    assert y.shape[0] == pytest.approx(1000 * config.loop.rate_hz / rate, abs=1)
    k = np.arange(y.shape[0]) / config.loop.rate_hz
    inner = slice(10, -10)  # away from the file's edges
    assert np.abs(y[inner, 0] - 0.5 * np.sin(2 * np.pi * k[inner])).max() < 0.02
    assert np.abs(y[inner, 1]).max() < 2.0  # the 100 deg/s alias is filtered out
    assert np.array_equal(lab, (k >= 2.5 - 0.5 / rate).astype(np.int64))


def test_jittered_timestamps_are_put_on_an_even_grid_first(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.006, 0.014, 800))  # 100 Hz on average, ±40 % jitter
    root = _folder(tmp_path, {})
    config = cr.load_montage(root)
    signal = np.column_stack([np.sin(2 * np.pi * 0.5 * t), np.zeros_like(t)])
    cr.write_file(root / "a_1.csv", config, t, signal, np.zeros(800, dtype=np.int64))
    y, _ = cr.resample(cr.read_file(root / "a_1.csv", config), config)
    step = (t[-1] - t[0]) / 799  # the even grid's step: the mean step of t
    up, down = resample_ratio(config.loop.rate_hz, 1 / step)
    k = t[0] + np.arange(y.shape[0]) * step * down / up
    assert np.abs(y[10:-10, 0] - np.sin(2 * np.pi * 0.5 * k[10:-10])).max() < 0.05


def _error(tmp_path: Path, body: str, name: str = "p_1.csv") -> str:
    root = _folder(tmp_path, {name: body})
    config = cr.load_montage(root)
    with pytest.raises(sources.SourceError) as err:
        for pid in cr.list_participants(root):
            cr.load_participant(root, pid, config)
    assert isinstance(err.value, cr.CsvFormatError)
    assert str(root / name) in str(err.value)
    return str(err.value)


@pytest.mark.parametrize(
    ("body", "where", "what"),
    [
        ("t,x,y,terrain\n0,0,0,flat\n0.1,0,0,flat\n", "line 1, column 3", "'y', expected 'z'"),
        ("t,x,z\n0,0,0\n0.1,0,0\n", "line 1, column 4", "missing column 'terrain'"),
        ("t,x,z,terrain,extra\n", "line 1, column 5", "extra column 'extra'"),
        ("", "line 1", "no header"),
        (GOOD + "0.03,abc,1,flat\n", "line 5, column 2 (x)", "'abc' is not a number"),
        (GOOD + "0.03,0.1,nan,flat\n", "line 5, column 3 (z)", "not a finite number"),
        (GOOD + "0.03,inf,0,flat\n", "line 5, column 2 (x)", "not a finite number"),
        (GOOD + "0.02,0.1,0,flat\n", "line 5, column 1 (t)", "does not increase"),
        (GOOD + "x,0.1,0,flat\n", "line 5, column 1 (t)", "not a number"),
        (GOOD + "0.03,0.1,0,swimming\n", "line 5, column 4 (terrain)", "'swimming' is not one of terrains"),
        (GOOD + "0.03,0.1,flat\n", "line 5:", "3 columns, expected 4"),
        (GOOD + "0.03,0.1,0,flat,1\n", "line 5:", "5 columns, expected 4"),
        (GOOD + "0.03,,0,flat\n", "line 5, column 2 (x)", "empty value"),
        ("t,x,z,terrain\n0,0,0,flat\n", "", "1 data rows; a file needs at least 2"),
    ],
)
def test_a_malformed_file_names_file_line_and_column(
    tmp_path: Path, body: str, where: str, what: str
) -> None:
    message = _error(tmp_path, body)
    assert where in message and what in message


def test_a_badly_named_file_is_named(tmp_path: Path) -> None:
    assert "<participant>_<session>.csv" in _error(tmp_path, GOOD, name="notes.csv")


@pytest.mark.parametrize(
    ("montage", "what"),
    [
        (None, "missing"),
        ({"terrains": ["a", "b"]}, "config key 'montage'"),
        ({**MONTAGE, "terrains": ["flat"]}, "config key 'terrains'"),
        (
            {
                "montage": {
                    "name": "m",
                    "signals": [{"name": "x", "kind": "laser", "unit": "", "min": 0, "max": 1}],
                }
            },
            "config key 'montage.signals[0].kind'",
        ),
        ({**MONTAGE, "loop": {"rate_hz": "fast"}}, "config key 'loop.rate_hz'"),
        ("montage: [unclosed\n", "line 2, column 1"),
    ],
)
def test_a_bad_montage_yaml_names_the_file_and_key(tmp_path: Path, montage: object, what: str) -> None:
    root = _folder(tmp_path, {"p_1.csv": GOOD}, montage=montage)
    with pytest.raises(cr.CsvFormatError) as err:
        cr.load_montage(root)
    assert str(root / cr.MONTAGE_FILE) in str(err.value) and what in str(err.value)
    assert not isinstance(err.value, ConfigError)


def test_an_empty_or_missing_folder_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(cr.CsvFormatError, match=r"no <participant>_<session>\.csv"):
        cr.list_participants(_folder(tmp_path, {}))
    with pytest.raises(cr.CsvFormatError, match="not a directory"):
        cr.list_participants(tmp_path / "nowhere")
