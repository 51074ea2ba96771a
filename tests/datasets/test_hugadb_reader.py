"""exo_daemon.datasets.hugadb on the real HuGaDB files and on small synthetic files of the same layout."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from exo_daemon.datasets import hugadb as h

RIGHT_GYROS = tuple(f"gyro_{s}_{a}" for s in ("rf", "rs", "rt") for a in "xyz")
ALL_GYROS = tuple(n for n in h.montage_signals("full") if n.startswith("gyro_"))


def _raw_act(path: Path) -> np.ndarray:
    return np.loadtxt(path, skiprows=4, dtype=np.int64)[:, -1]


# --- real files ------------------------------------------------------------------------------------


def test_lists_the_five_participants(hugadb_dir: Path) -> None:
    assert h.list_participants(hugadb_dir) == ["01", "02", "03", "04", "06"]


def test_files_are_in_recording_order(hugadb_dir: Path) -> None:
    names = [p.name for p in h.participant_files(hugadb_dir, "01")]
    assert names == [f"HuGaDB_v1_various_01_{i:02d}.txt" for i in range(17)]


@pytest.mark.parametrize("montage", ["full", "acc_emg"])
def test_real_participant_shape_rate_and_labels(hugadb_dir: Path, montage: Any) -> None:
    rec = h.load_participant(hugadb_dir, "02", montage)
    assert rec.values.shape == (rec.steps, len(h.montage_signals(montage)))
    assert rec.signal_names == h.montage_signals(montage)
    # ~33 Hz: each file gives ceil(n * 55 / 98) steps (33/58.8 = 55/98), at most one extra per file
    expected = rec.raw_rows * 33.0 / 58.8
    assert expected <= rec.steps <= expected + len(rec.files)
    assert rec.labels.min() >= 0 and rec.labels.max() < len(h.TERRAINS)
    assert sum(rec.label_counts.values()) == rec.steps
    assert rec.glitch_rows_dropped == 0 and rec.masked == ()
    assert np.isfinite(rec.values).all()
    assert rec.file_starts[0] == 0 and list(rec.file_starts) == sorted(rec.file_starts)


def test_labels_are_the_nearest_raw_label(hugadb_dir: Path) -> None:
    rec = h.load_participant(hugadb_dir, "02", "acc_emg")
    files = h.participant_files(hugadb_dir, "02")
    ends = [*rec.file_starts[1:], rec.steps]
    for path, start, end in zip(files, rec.file_starts, ends, strict=True):
        act = _raw_act(path)
        k = np.arange(end - start)
        nearest = act[np.minimum(np.rint(k * 58.8 / 33.0).astype(int), len(act) - 1)]
        expected = [h.TERRAINS.index(h.ACTIVITY_TO_TERRAIN[int(a)]) for a in nearest]
        assert rec.labels[start:end].tolist() == expected


def test_label_counts_roughly_follow_the_raw_labels(hugadb_dir: Path) -> None:
    rec = h.load_participant(hugadb_dir, "06", "acc_emg")
    raw = np.concatenate([_raw_act(p) for p in h.participant_files(hugadb_dir, "06")])
    for code, terrain in (
        (1, "walking"),
        (2, "running"),
        (3, "stairs_up"),
        (4, "stairs_down"),
    ):
        assert rec.label_counts[terrain] == pytest.approx((raw == code).sum() * 33 / 58.8, rel=0.01)
    lift_and_stand = np.isin(raw, (8, 10, 11)).sum() * 33 / 58.8
    assert rec.label_counts["standing"] == pytest.approx(lift_and_stand, rel=0.01)


def test_corrupted_gyros_are_masked_in_full(hugadb_dir: Path) -> None:
    for pid, expected in (("03", RIGHT_GYROS), ("04", ALL_GYROS)):
        rec = h.load_participant(hugadb_dir, pid, "full")
        assert rec.masked == expected
        cols = [rec.signal_names.index(n) for n in expected]
        rest = [i for i in range(len(rec.signal_names)) if i not in cols]
        assert np.isnan(rec.values[:, cols]).all()
        assert np.isfinite(rec.values[:, rest]).all()


@pytest.mark.parametrize("pid", ["03", "04"])
def test_acc_emg_has_nothing_masked(hugadb_dir: Path, pid: str) -> None:
    rec = h.load_participant(hugadb_dir, pid, "acc_emg")
    assert rec.masked == () and np.isfinite(rec.values).all()


def test_values_stay_in_the_sensor_ranges(hugadb_dir: Path) -> None:
    rec = h.load_participant(hugadb_dir, "01", "full")
    lo = np.array([h.signal_spec(n)[2] for n in rec.signal_names])
    hi = np.array([h.signal_spec(n)[3] for n in rec.signal_names])
    assert (rec.values >= lo).all() and (rec.values <= hi).all()
    acc_z = rec.values[:, rec.signal_names.index("acc_rt_z")]
    assert 0.3 < np.median(np.abs(acc_z)) < 1.5  # gravity, in g


def test_defect_list_flag_order(hugadb_dir: Path, tmp_path: Path) -> None:
    real = h.read_defect_list(hugadb_dir / h.DEFECT_LIST_NAME)
    assert real["HuGaDB_v1_various_03_00.txt"] == frozenset({"rf", "rs", "rt"})  # CoCoCo: RF LF RS LS RT LT
    assert real["HuGaDB_v1_various_04_00.txt"] == frozenset(h.SENSORS)
    assert not any(k.startswith(("HuGaDB_v1_various_01", "HuGaDB_v1_various_02")) for k in real)
    p = tmp_path / "list.txt"
    p.write_text("a.txt oooooC\nb.txt oCooo\n\n", encoding="utf-8")
    parsed = h.read_defect_list(p)
    assert parsed["a.txt"] == frozenset({"lt"})
    assert parsed["b.txt"] == frozenset(h.SENSORS)  # unreadable flags: every sensor masked


# --- synthetic files -------------------------------------------------------------------------------

Writer = Callable[[Path, Any], None]


def test_glitch_rows_are_dropped_and_counted(
    tmp_path: Path, write_hugadb_file: Writer, quiet_rows: Any
) -> None:
    rows = [("\t".join(map(str, r))) for r in quiet_rows(200)]
    bad = quiet_rows(1)[0]
    over = bad.copy()
    over[3] = 40000  # gyro beyond int16
    emg = bad.copy()
    emg[36] = 300  # EMG beyond uint8
    act = bad.copy()
    act[38] = 99  # unknown activity code
    bike = bad.copy()
    bike[38] = 9  # bicycling: no exoskeleton mode
    glitches = ["\t".join(map(str, r)) for r in (over, emg, act)] + ["1\t2\tthree", "\t".join(["5"] * 38)]
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_07_00.txt", rows[:100] + glitches + rows[100:])
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_07_01.txt", [*rows[:50], "\t".join(map(str, bike))])
    raw = h.read_file(tmp_path / "HuGaDB_v1_various_07_00.txt")
    assert (raw.rows_read, raw.glitch_rows, raw.data.shape[0]) == (205, 5, 200)
    rec = h.load_participant(tmp_path, "07", "full")
    assert rec.glitch_rows_dropped == 5 and rec.unmapped_rows_dropped == 1
    assert rec.raw_rows == 256
    assert np.isfinite(rec.values).all() and (np.abs(rec.values) <= 2000).all()


def test_physical_units(tmp_path: Path, write_hugadb_file: Writer, quiet_rows: Any) -> None:
    rows = quiet_rows(120)
    rows[:, h.RAW_COLUMNS.index("acc_lf_x")] = -8192
    rows[:, h.RAW_COLUMNS.index("gyro_ls_y")] = 16384
    rows[:, h.RAW_COLUMNS.index("EMG_l")] = 200
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_08_00.txt", rows)
    rec = h.load_participant(tmp_path, "08", "full")
    col = {n: rec.values[:, i] for i, n in enumerate(rec.signal_names)}
    tol = 1e-3  # the polyphase filter's DC gain differs from 1 by ~5e-5 between phases
    np.testing.assert_allclose(col["acc_lf_x"], -0.5, rtol=tol)
    np.testing.assert_allclose(col["acc_lf_z"], 1.0, rtol=tol)
    np.testing.assert_allclose(col["gyro_ls_y"], 1000.0, rtol=tol)
    np.testing.assert_allclose(col["emg_l"], 200.0, rtol=tol)


def test_resampling_is_anti_aliased(tmp_path: Path, write_hugadb_file: Writer, quiet_rows: Any) -> None:
    n = 1200
    t = np.arange(n) / h.RAW_RATE_HZ
    rows = quiet_rows(n)
    rows[:, h.RAW_COLUMNS.index("gyro_rf_x")] = np.rint(8000 * np.sin(2 * np.pi * 2.0 * t))  # kept
    rows[:, h.RAW_COLUMNS.index("gyro_rf_y")] = np.rint(8000 * np.sin(2 * np.pi * 25.0 * t))  # > 16.5 Hz
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_09_00.txt", rows)
    rec = h.load_participant(tmp_path, "09", "full")
    mid = slice(50, rec.steps - 50)
    kept = rec.values[mid, rec.signal_names.index("gyro_rf_x")]
    alias = rec.values[mid, rec.signal_names.index("gyro_rf_y")]
    amp = 8000 / h.GYRO_LSB_PER_DPS
    assert np.abs(kept).max() == pytest.approx(amp, rel=0.02)
    assert np.abs(alias).max() < 0.05 * amp  # plain decimation would fold it to 8 Hz at full amplitude


def test_no_filtering_across_file_boundaries(
    tmp_path: Path, write_hugadb_file: Writer, quiet_rows: Any
) -> None:
    a, b = quiet_rows(300), quiet_rows(300)
    col = h.RAW_COLUMNS.index("acc_rs_x")
    a[:, col], b[:, col] = 16000, -16000
    a[:, -1], b[:, -1] = 3, 4
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_10_00.txt", a)
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_10_01.txt", b)
    rec = h.load_participant(tmp_path, "10", "acc_emg")
    cut = rec.file_starts[1]
    x = rec.values[:, rec.signal_names.index("acc_rs_x")]
    np.testing.assert_allclose(x[:cut], 16000 / 16384, rtol=1e-3)  # a filter across the cut would blend
    np.testing.assert_allclose(x[cut:], -16000 / 16384, rtol=1e-3)
    assert set(rec.labels[:cut]) == {h.TERRAINS.index("stairs_up")}
    assert set(rec.labels[cut:]) == {h.TERRAINS.index("stairs_down")}


def test_clear_errors(tmp_path: Path, write_hugadb_file: Writer, quiet_rows: Any) -> None:
    with pytest.raises(h.HugadbError, match="montage"):
        h.montage_signals("gyro_only")  # type: ignore[arg-type]
    with pytest.raises(h.HugadbError, match="does not exist"):
        h.list_participants(tmp_path / "nope")
    with pytest.raises(h.HugadbError, match="participant '05'"):
        h.load_participant(tmp_path, "05")
    bad = tmp_path / "HuGaDB_v1_various_11_00.txt"
    bad.write_text("#Activity\twalking\nacc_rf_x\tact\n1\t1\n", encoding="utf-8")
    with pytest.raises(h.HugadbError, match="unexpected columns"):
        h.load_participant(tmp_path, "11")
    write_hugadb_file(tmp_path / "HuGaDB_v1_various_12_00.txt", quiet_rows(100))
    with pytest.raises(h.HugadbError, match="rate_hz"):
        h.load_participant(tmp_path, "12", rate_hz=0.0)
