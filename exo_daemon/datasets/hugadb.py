"""HuGaDB v1 ``various`` recordings → daemon montages at the loop rate (docs/datasets.md).

HuGaDB (Chereshnev & Kertész-Farkas, AIST 2017): six lower-limb IMUs (acc ±2 g, gyro ±2000 °/s, int16)
and two thigh EMG channels (uint8) at about 58.8 Hz, one activity label per row. This reader turns one
participant's ``various`` files (continuous, with real transitions) into a :class:`Recording` in the
montage's physical units at the daemon's rate (33 Hz, paper §Methods), ready for replay or evaluation:

- rows with a value outside its sensor's encoding (int16 / uint8), a malformed line or an unknown
  activity code are glitches: dropped and counted;
- each file is resampled on its own with an anti-aliasing polyphase FIR (:mod:`.resample`, the one
  every reader uses, docs/datasets.md), never across file boundaries; labels take the nearest raw sample;
- gyroscope channels the dataset's own ``corrupted_gyro_files.txt`` names are NaN ("no valid value",
  as in :class:`exo_daemon.sample_set.SampleSet`) and listed in ``Recording.masked``.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .resample import resample_file, resample_ratio

Montage = Literal["full", "acc_emg"]
MONTAGES: tuple[str, ...] = ("full", "acc_emg")

RAW_RATE_HZ = 58.8  # the dataset's own samples-over-time table
ACC_LSB_PER_G = 16384.0
GYRO_LSB_PER_DPS = 16.384
ACC_RANGE_G = 2.0
GYRO_RANGE_DPS = 2000.0
EMG_RANGE = (0.0, 255.0)
INT16_RANGE = (-32768, 32767)

SENSORS = ("rf", "rs", "rt", "lf", "ls", "lt")  # right/left foot, shin, thigh — file column order
DEFECT_FLAG_ORDER = ("rf", "lf", "rs", "ls", "rt", "lt")  # order of the flags in corrupted_gyro_files.txt
DEFECT_LIST_NAME = "corrupted_gyro_files.txt"

# Terrains (the daemon's modes) for HuGaDB, and the dataset's activity codes mapped onto them.
TERRAINS: tuple[str, ...] = (
    "walking",
    "stairs_up",
    "stairs_down",
    "standing",
    "running",
    "sitting",
    "sitting_down",
    "standing_up",
)
ACTIVITY_TO_TERRAIN: Mapping[int, str] = MappingProxyType(
    {
        1: "walking",  # flat ground, turns included
        2: "running",
        3: "stairs_up",
        4: "stairs_down",
        5: "sitting",
        6: "sitting_down",
        7: "standing_up",
        8: "standing",
        10: "standing",  # standing in a lift going up: the legs stand
        11: "standing",  # ... going down
        12: "sitting",  # sitting in a car
        # 9 (bicycling) has no exoskeleton mode: its rows are dropped as unmapped.
    }
)
KNOWN_ACTIVITY_CODES = frozenset(range(1, 13))

_FILE_RE = re.compile(r"^(?:HuGaDB|HGD)_v\d+_various_(\d{2})_(\d+)\.txt$")
_AXES = ("x", "y", "z")
RAW_COLUMNS: tuple[str, ...] = (
    *(f"{q}_{s}_{a}" for s in SENSORS for q in ("acc", "gyro") for a in _AXES),
    "EMG_r",
    "EMG_l",
    "act",
)


class HugadbError(ValueError):
    """A HuGaDB folder, file or argument that cannot be read; the message names it."""


def montage_signals(montage: Montage) -> tuple[str, ...]:
    """Signal names in state-vector order: ``full`` = 36 IMU + 2 EMG; ``acc_emg`` = 18 acc + 2 EMG."""
    if montage not in MONTAGES:
        raise HugadbError(f"unknown montage {montage!r}; allowed: {', '.join(MONTAGES)}")
    kinds = ("acc", "gyro") if montage == "full" else ("acc",)
    imu = [c for c in RAW_COLUMNS[:36] if c.split("_")[0] in kinds]
    return (*imu, "emg_r", "emg_l")


def signal_spec(name: str) -> tuple[str, str, float, float]:
    """``(kind, unit, min, max)`` of a montage signal — the sensor's full physical range."""
    if name.startswith("acc_"):
        return ("accelerometer", "g", -ACC_RANGE_G, ACC_RANGE_G)
    if name.startswith("gyro_"):
        return ("gyroscope", "deg/s", -GYRO_RANGE_DPS, GYRO_RANGE_DPS)
    if name in ("emg_r", "emg_l"):
        return ("emg", "raw", *EMG_RANGE)
    raise HugadbError(f"unknown HuGaDB signal {name!r}")


def _raw_column(name: str) -> str:
    return name.replace("emg_", "EMG_")


@dataclass(frozen=True, slots=True, eq=False)
class Recording:
    """One participant's ``various`` recordings, concatenated in file order, at ``rate_hz``.

    ``values[t, i]`` is signal ``signal_names[i]`` in physical units (g, deg/s, EMG raw 0–255), NaN where
    masked; ``labels[t]`` indexes ``terrains``; ``file_starts[k]`` is the first step of ``files[k]``.
    """

    participant: str
    montage: str
    rate_hz: float
    values: NDArray[np.float64]
    labels: NDArray[np.int64]
    signal_names: tuple[str, ...]
    terrains: tuple[str, ...]
    masked: tuple[str, ...]
    glitch_rows_dropped: int
    unmapped_rows_dropped: int
    raw_rows: int
    files: tuple[str, ...]
    file_starts: tuple[int, ...]
    label_counts: Mapping[str, int]

    @property
    def steps(self) -> int:
        return int(self.labels.shape[0])


@dataclass(frozen=True, slots=True, eq=False)
class RawFile:
    """One parsed file: valid rows only (int64 ``data`` in ``RAW_COLUMNS`` order) and what was dropped."""

    name: str
    data: NDArray[np.int64]
    rows_read: int
    glitch_rows: int
    unmapped_rows: int


def _participant_files(root: Path) -> dict[str, list[tuple[int, Path]]]:
    if not root.is_dir():
        raise HugadbError(f"HuGaDB folder {root} does not exist or is not a directory")
    found: dict[str, list[tuple[int, Path]]] = {}
    for p in root.iterdir():
        m = _FILE_RE.match(p.name)
        if m and p.is_file():
            found.setdefault(m.group(1), []).append((int(m.group(2)), p))
    return {pid: sorted(files) for pid, files in found.items()}


def list_participants(root: str | Path) -> list[str]:
    """Two-digit ids of the participants with ``various`` recordings in ``root``, sorted."""
    return sorted(_participant_files(Path(root)))


def participant_files(root: str | Path, pid: str) -> list[Path]:
    """A participant's ``various`` files in recording order (by the counter in the file name)."""
    files = _participant_files(Path(root)).get(pid)
    if not files:
        raise HugadbError(f"no HuGaDB 'various' recordings for participant {pid!r} in {root}")
    return [p for _, p in files]


def read_defect_list(path: str | Path) -> dict[str, frozenset[str]]:
    """File name → sensors whose gyroscope is corrupted, from the dataset's ``corrupted_gyro_files.txt``.

    Each line is ``<file> <6 flags>`` (``C``/``o`` for RF LF RS LS RT LT). A line whose flags cannot be
    read (the shipped list has one with 5 flags) marks every sensor of that file: masking a good channel
    loses data, trusting a bad one corrupts it.
    """
    out: dict[str, frozenset[str]] = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        parts = line.split()
        if not parts:
            continue
        flags = parts[1] if len(parts) == 2 else ""
        if len(flags) != len(DEFECT_FLAG_ORDER) or set(flags) - {"C", "o"}:
            out[parts[0]] = frozenset(SENSORS)
            continue
        out[parts[0]] = frozenset(s for s, f in zip(DEFECT_FLAG_ORDER, flags, strict=True) if f == "C")
    return out


def _split_header(lines: list[str], name: str) -> tuple[list[int], int]:
    """Column permutation to ``RAW_COLUMNS`` and the index of the first data line."""
    i = 0
    while i < len(lines) and lines[i].startswith("#"):
        i += 1
    if i >= len(lines):
        raise HugadbError(f"{name}: no column header line")
    header = lines[i].split()
    missing = [c for c in RAW_COLUMNS if c not in header]
    if missing or len(header) != len(RAW_COLUMNS):
        raise HugadbError(f"{name}: unexpected columns (missing {missing or 'none'}, {len(header)} given)")
    return [header.index(c) for c in RAW_COLUMNS], i + 1


def _parse_rows(lines: list[str]) -> tuple[NDArray[np.int64], int]:
    """Integer rows; lines with the wrong field count or a non-integer field are counted, not kept."""
    try:  # fast path: a well-formed file
        fast = np.loadtxt(lines, dtype=np.int64, ndmin=2)
        if fast.shape[1] == len(RAW_COLUMNS) or fast.size == 0:
            return fast.reshape(-1, len(RAW_COLUMNS)), 0
    except ValueError:
        pass
    rows: list[list[int]] = []
    bad = 0
    for line in lines:
        fields = line.split()
        if not fields:
            continue
        try:
            row = [int(f) for f in fields]
        except ValueError:
            bad += 1
            continue
        if len(row) != len(RAW_COLUMNS):
            bad += 1
            continue
        rows.append(row)
    data = np.array(rows, dtype=np.int64).reshape(-1, len(RAW_COLUMNS))
    return data, bad


def read_file(path: str | Path) -> RawFile:
    """Parse one HuGaDB text file and drop glitch rows (value outside int16/uint8, bad line, bad code)."""
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise HugadbError(f"cannot read {p}: {err}") from None
    order, first = _split_header(lines, p.name)
    data, malformed = _parse_rows(lines[first:])
    data = data[:, order]
    imu, emg, act = data[:, :36], data[:, 36:38], data[:, 38]
    ok = ((imu >= INT16_RANGE[0]) & (imu <= INT16_RANGE[1])).all(axis=1)
    ok &= ((emg >= EMG_RANGE[0]) & (emg <= EMG_RANGE[1])).all(axis=1)
    ok &= np.isin(act, list(KNOWN_ACTIVITY_CODES))
    mapped = np.isin(act, list(ACTIVITY_TO_TERRAIN))
    return RawFile(
        name=p.name,
        data=data[ok & mapped],
        rows_read=int(data.shape[0]) + malformed,
        glitch_rows=int((~ok).sum()) + malformed,
        unmapped_rows=int((ok & ~mapped).sum()),
    )


def _physical(data: NDArray[np.int64], names: tuple[str, ...]) -> NDArray[np.float64]:
    cols = [RAW_COLUMNS.index(_raw_column(n)) for n in names]
    lsb = {"accelerometer": ACC_LSB_PER_G, "gyroscope": GYRO_LSB_PER_DPS, "emg": 1.0}
    scale = np.array([1.0 / lsb[signal_spec(n)[0]] for n in names])
    return data[:, cols].astype(np.float64) * scale


def _ratio(rate_hz: float) -> tuple[int, int]:
    if not (np.isfinite(rate_hz) and 0.0 < rate_hz <= 1000.0):
        raise HugadbError(f"rate_hz must be in (0, 1000]; got {rate_hz!r}")
    return resample_ratio(rate_hz, RAW_RATE_HZ)


def load_participant(
    root: str | Path, pid: str, montage: Montage = "full", rate_hz: float = 33.0
) -> Recording:
    """Read, clean, resample and concatenate one participant's ``various`` recordings (module docstring)."""
    names = montage_signals(montage)
    up, down = _ratio(rate_hz)
    root = Path(root)
    defect_path = root / DEFECT_LIST_NAME
    defects = read_defect_list(defect_path) if defect_path.is_file() else {}
    lo = np.array([signal_spec(n)[2] for n in names])
    hi = np.array([signal_spec(n)[3] for n in names])
    terrain_index = {code: TERRAINS.index(t) for code, t in ACTIVITY_TO_TERRAIN.items()}

    chunks: list[NDArray[np.float64]] = []
    label_chunks: list[NDArray[np.int64]] = []
    starts: list[int] = []
    files: list[str] = []
    masked: set[str] = set()
    glitches = unmapped = raw_rows = steps = 0
    for path in participant_files(root, pid):
        raw = read_file(path)
        glitches += raw.glitch_rows
        unmapped += raw.unmapped_rows
        raw_rows += raw.rows_read
        y, acts = resample_file(_physical(raw.data, names), raw.data[:, 38], up, down)
        np.clip(y, lo, hi, out=y)  # filter ringing at saturation stays inside the sensor's range
        bad = [
            i
            for i, n in enumerate(names)
            if n.startswith("gyro_") and n.split("_")[1] in defects.get(raw.name, ())
        ]
        y[:, bad] = np.nan
        masked.update(names[i] for i in bad)
        files.append(raw.name)
        starts.append(steps)
        steps += y.shape[0]
        chunks.append(y)
        label_chunks.append(np.array([terrain_index[int(a)] for a in acts], dtype=np.int64))

    labels = np.concatenate(label_chunks) if label_chunks else np.empty(0, dtype=np.int64)
    counts = np.bincount(labels, minlength=len(TERRAINS))
    return Recording(
        participant=pid,
        montage=montage,
        rate_hz=float(rate_hz),
        values=np.concatenate(chunks) if chunks else np.empty((0, len(names))),
        labels=labels,
        signal_names=names,
        terrains=TERRAINS,
        masked=tuple(n for n in names if n in masked),
        glitch_rows_dropped=glitches,
        unmapped_rows_dropped=unmapped,
        raw_rows=raw_rows,
        files=tuple(files),
        file_starts=tuple(starts),
        label_counts=MappingProxyType({t: int(c) for t, c in zip(TERRAINS, counts, strict=True) if c}),
    )
