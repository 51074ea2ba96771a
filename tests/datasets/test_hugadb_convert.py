"""firmware_sim.convert: HuGaDB → CAN logs, decoded back with cantools and compared with the reader."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import can
import numpy as np
import pytest

from exo_daemon.canbus.frames import COUNTER_MODULO, FrameStatus
from exo_daemon.datasets import hugadb as h
from firmware_sim import convert as cv

FILES = ("HuGaDB_v1_various_03_14.txt", "HuGaDB_v1_various_03_15.txt")


@pytest.fixture(scope="module")
def small_root(hugadb_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two short real files of participant 03 (on the corrupted-gyro list) and the list itself."""
    root = tmp_path_factory.mktemp("hugadb")
    for name in (*FILES, h.DEFECT_LIST_NAME):
        shutil.copy(hugadb_dir / name, root / name)
    return root


def _decode_ticks(path: Path, montage: str) -> tuple[np.ndarray, list[str | None], list[can.Message]]:
    """Rebuild per-tick values and the latest mode selection from a log, checking every frame."""
    config = cv.hugadb_config(montage)
    codec = cv.hugadb_codec(config)
    names = h.montage_signals(montage)  # type: ignore[arg-type]
    period = 1.0 / config.loop.rate_hz
    msgs = list(can.LogReader(str(path)))
    ticks = round(msgs[-1].timestamp / period) + 1
    values = np.full((ticks, len(names)), -999.0)
    labels: list[str | None] = [None] * ticks
    last_counter: dict[int, int] = {}
    for m in msgs:
        assert codec.check(m.arbitration_id, m.data) is FrameStatus.OK
        c = m.data[6] & 0x0F
        if m.arbitration_id in last_counter:
            assert c == (last_counter[m.arbitration_id] + 1) % COUNTER_MODULO
        last_counter[m.arbitration_id] = c
        k = math.floor(m.timestamp / period + 1e-6)
        for sig, v in codec.decode(m.arbitration_id, m.data).items():  # cantools decode_message
            if sig in names:
                values[k, names.index(sig)] = math.nan if v == "invalid" else float(v)
            elif sig == "terrain":
                labels[k] = str(v)
    for k in range(1, ticks):  # mode selection is sample-and-hold, as the ingest keeps it
        labels[k] = labels[k] or labels[k - 1]
    return values, labels, msgs


@pytest.fixture(scope="module")
def converted_full(small_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("logs")
    cv.convert_hugadb(small_root, out, "full", "blf")
    return out


Decoded = tuple[np.ndarray, list[str | None], list[can.Message]]


@pytest.fixture(scope="module")
def decoded_full(converted_full: Path) -> Decoded:
    return _decode_ticks(converted_full / "hugadb_03_full.blf", "full")


def test_round_trip_within_quantization(small_root: Path, decoded_full: Decoded) -> None:
    rec = h.load_participant(small_root, "03", "full")
    codec = cv.hugadb_codec(cv.hugadb_config("full"))
    values, labels, _ = decoded_full
    assert values.shape == rec.values.shape
    expected = np.array(
        [
            [codec.quantize(n, float(v)) for n, v in zip(rec.signal_names, row, strict=True)]
            for row in rec.values
        ]
    )
    np.testing.assert_array_equal(np.isnan(values), np.isnan(rec.values))  # masked gyros travel as invalid
    ok = ~np.isnan(rec.values)
    np.testing.assert_allclose(values[ok], expected[ok], rtol=0, atol=1e-9)
    steps = np.array([codec.scaling[n].scale for n in rec.signal_names])
    assert (np.abs(values - rec.values)[ok] <= np.broadcast_to(steps / 2 + 1e-9, values.shape)[ok]).all()
    assert labels == [rec.terrains[i] for i in rec.labels]


def test_mode_frames_on_change_and_every_second(decoded_full: Decoded) -> None:
    _, labels, msgs = decoded_full
    mode_ticks = [round(m.timestamp * 33.0) for m in msgs if m.arbitration_id == 0x080]
    changes = [k for k in range(1, len(labels)) if labels[k] != labels[k - 1]]
    assert set(changes) <= set(mode_ticks)
    assert set(range(0, len(labels), 33)) <= set(mode_ticks)
    assert len(mode_ticks) == len(set(range(0, len(labels), 33)) | set(changes))


def test_summary_and_console_report(small_root: Path, converted_full: Path) -> None:
    summary = json.loads((converted_full / "summary.json").read_text())
    (p,) = summary["participants"]
    rec = h.load_participant(small_root, "03", "full")
    assert p["steps"] == rec.steps and p["label_counts"] == dict(rec.label_counts)
    assert p["masked"] == list(rec.masked) and len(p["masked"]) == 9
    assert p["files"] == list(FILES)
    assert "9 masked (corrupted gyro)" in cv.describe(cv.ConvertedParticipant(**p))


@pytest.mark.parametrize("fmt", ["asc", "csv"])
def test_other_formats_carry_the_same_frames(
    small_root: Path, tmp_path: Path, decoded_full: Decoded, fmt: str
) -> None:
    cv.convert_hugadb(small_root, tmp_path, "full", f".{fmt}")
    ref = decoded_full[2]
    got = list(can.LogReader(str(tmp_path / f"hugadb_03_full.{fmt}")))
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in ref
    ]
    np.testing.assert_allclose([m.timestamp for m in got], [m.timestamp for m in ref], atol=1e-5)


def test_cli_acc_emg(small_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cv.main(["hugadb", str(small_root), "--out", str(tmp_path), "--montage", "acc_emg"]) == 0
    line = capsys.readouterr().out.strip()
    rec = h.load_participant(small_root, "03", "acc_emg")
    assert line.startswith(f"participant 03: {rec.steps} steps")
    assert "glitch rows dropped: 0" in line and "none masked" in line
    values, _, _ = _decode_ticks(tmp_path / "hugadb_03_acc_emg.blf", "acc_emg")
    assert np.isfinite(values).all() and values.shape == rec.values.shape


def test_cli_errors_are_reported_not_raised(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cv.main(["hugadb", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "no such folder" in capsys.readouterr().err
    assert cv.main(["hugadb", str(tmp_path), "--out", str(tmp_path / "o"), "--format", "mf4"]) == 2
    assert "log format" in capsys.readouterr().err


def test_firmware_sim_cli_has_convert(
    small_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cli = pytest.importorskip("firmware_sim.cli")
    argv = [
        "convert",
        "hugadb",
        str(small_root),
        "--out",
        str(tmp_path),
        "--montage",
        "acc_emg",
        "--format",
        "csv",
    ]
    assert cli.main(argv) == 0
    assert capsys.readouterr().out.startswith("participant 03:")
    assert (tmp_path / "hugadb_03_acc_emg.csv").stat().st_size > 0


def test_daemon_ingest_reads_the_log_in_lockstep(small_root: Path, decoded_full: Decoded) -> None:
    ingest = pytest.importorskip("exo_daemon.canbus.ingest")
    config = cv.hugadb_config("full")
    codec = cv.hugadb_codec(config)
    rec = h.load_participant(small_root, "03", "full")
    core = ingest.IngestCore(config, codec.db)
    msgs = decoded_full[2]
    period, i, problems = 1.0 / config.loop.rate_hz, 0, 0
    for k in range(rec.steps):
        while i < len(msgs) and msgs[i].timestamp < (k + 0.5) * period:
            core.feed(msgs[i])
            i += 1
        snap = core.snapshot((k + 0.5) * period)
        hl = snap.health
        problems += hl.out_of_range + hl.counter_gaps + hl.duplicates + hl.checksum_errors + hl.decode_errors
        expected = [codec.quantize(n, float(v)) for n, v in zip(rec.signal_names, rec.values[k], strict=True)]
        np.testing.assert_array_equal(snap.values, expected)
        assert snap.mode_selection == rec.labels[k]
    assert problems == 0
