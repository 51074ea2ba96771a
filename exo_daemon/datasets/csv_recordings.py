"""The ``csv`` dataset: researchers' own recordings as ``montage.yaml`` + ``<participant>_<session>.csv``.

The format is docs/datasets.md's: ``montage.yaml`` is a config overlay laid over the packaged default
config (its ``montage`` replaces the default one whole); each csv file has the header
``t,<montage signal names in order>,terrain``, ``t`` in seconds and increasing at any rate, values in the
montage's units, ``terrain`` one of the config's terrains or empty (unlabelled). A participant is all its
session files in session order; each file is resampled to the loop rate on its own
(:mod:`exo_daemon.datasets.resample`, as for HuGaDB). Anything that breaks the format raises
:class:`CsvFormatError` naming the file, line and column.
"""

from __future__ import annotations

import csv
import logging
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import zip_longest
from pathlib import Path
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config, ConfigError, load_config
from exo_daemon.config.loader import read_yaml

from .errors import SourceError
from .resample import resample_file, resample_ratio

MONTAGE_FILE = "montage.yaml"
UNIFORM_TOLERANCE = 0.01  # a step of t further than 1 % from the mean step: interpolated onto a grid first
FORMAT_DOC = "docs/datasets.md"
log = logging.getLogger(__name__)
_NAME_RE = re.compile(r"^(?P<pid>.+)_(?P<session>[^_]+)\.csv$", re.IGNORECASE)


class CsvFormatError(SourceError):
    """A csv dataset folder or file that breaks the format; the message names the file, line and column."""


def _fail(
    path: Path, message: str, line: int | None = None, column: int | None = None, name: str = ""
) -> NoReturn:
    where = f"line {line}" if line is not None else ""
    if column is not None:
        where += f", column {column}" + (f" ({name})" if name else "")
    raise CsvFormatError(f"{path}: {where + ': ' if where else ''}{message}")


def load_montage(root: str | Path) -> Config:
    """The dataset's config: ``montage.yaml`` over the packaged default (config errors name the key)."""
    path = Path(root) / MONTAGE_FILE
    if not path.is_file():
        raise CsvFormatError(
            f"{path}: missing; a csv dataset folder starts with its {MONTAGE_FILE} ({FORMAT_DOC})"
        )
    try:
        data = read_yaml(path)
        if not isinstance(data, dict) or not isinstance(data.get("montage"), dict):
            raise ConfigError("montage", "required: a mapping with the recordings' name and signals")
        return load_config(path)
    except ConfigError as err:
        raise CsvFormatError(f"{path}: {err}" if str(path) not in str(err) else str(err)) from None


def _session_key(session: str) -> tuple[int, int, str]:
    return (0, int(session), session) if session.isdigit() else (1, 0, session)


def participant_files(root: str | Path) -> dict[str, list[Path]]:
    """Participant → its ``<participant>_<session>.csv`` files, sessions in numeric (else name) order."""
    root = Path(root)
    if not root.is_dir():
        raise CsvFormatError(f"{root}: not a directory")
    found: dict[str, list[tuple[tuple[int, int, str], Path]]] = {}
    for p in root.iterdir():
        if p.suffix.lower() != ".csv" or not p.is_file():
            continue
        m = _NAME_RE.match(p.name)
        if not m:
            raise CsvFormatError(f"{p}: a recording is named <participant>_<session>.csv ({FORMAT_DOC})")
        found.setdefault(m["pid"], []).append((_session_key(m["session"]), p))
    if not found:
        raise CsvFormatError(f"{root}: no <participant>_<session>.csv recordings ({FORMAT_DOC})")
    return {pid: [p for _, p in sorted(files)] for pid, files in sorted(found.items())}


def list_participants(root: str | Path) -> list[str]:
    """The participants of a csv dataset folder, sorted."""
    return list(participant_files(root))


@dataclass(frozen=True, slots=True, eq=False)
class CsvFile:
    """One file as read: ``values[n, signals]`` (NaN in ``missing`` columns), ``labels[n]`` (−1 = none)."""

    path: Path
    t: NDArray[np.float64]
    values: NDArray[np.float64]
    labels: NDArray[np.int64]
    missing: tuple[str, ...]


def _number(cell: str, path: Path, line: int, column: int, name: str) -> float:
    try:
        v = float(cell)
    except ValueError:
        _fail(path, f"{cell!r} is not a number", line, column, name)
    if not math.isfinite(v):
        _fail(path, f"{cell!r} is not a finite number", line, column, name)
    return v


def _check_header(path: Path, row: Sequence[str] | None, header: Sequence[str]) -> None:
    if row is None:
        _fail(path, f"no header; expected {','.join(header)}", 1)
    for i, (got, want) in enumerate(zip_longest((c.strip() for c in row), header)):
        if got != want:
            what = f"missing column {want!r}" if got is None else f"{got!r}, expected {want!r}"
            if want is None:
                what = f"extra column {got!r}"
            _fail(path, f"header {what}; the header is t,<montage signal names in order>,terrain", 1, i + 1)


def read_file(path: str | Path, config: Config) -> CsvFile:
    """Parse and check one recording against the config's montage and terrains (docs/datasets.md)."""
    path = Path(path)
    names = config.montage.names
    header = ("t", *names, "terrain")
    terrain_index = {t: i for i, t in enumerate(config.terrains)}
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise CsvFormatError(f"{path}: cannot read: {err}") from None
    reader = csv.reader(lines)
    _check_header(path, next(reader, None), header)
    rows: list[list[float]] = []
    labels: list[int] = []
    empty: list[list[int]] = [[] for _ in names]
    previous = -math.inf
    for row in reader:
        line = reader.line_num
        if not row or (len(row) == 1 and not row[0].strip()):
            continue
        if len(row) != len(header):
            _fail(path, f"{len(row)} columns, expected {len(header)} ({','.join(header)})", line)
        t = _number(row[0], path, line, 1, "t")
        if not t > previous:
            _fail(path, f"t {t!r} does not increase (previous {previous!r})", line, 1, "t")
        previous = t
        values = [t]
        for j, name in enumerate(names):
            cell = row[j + 1].strip()
            if cell:
                values.append(_number(cell, path, line, j + 2, name))
            else:
                empty[j].append(line)
                values.append(math.nan)
        terrain = row[-1].strip()
        if terrain and terrain not in terrain_index:
            _fail(
                path,
                f"{terrain!r} is not one of terrains: {', '.join(config.terrains)}",
                line,
                len(header),
                "terrain",
            )
        rows.append(values)
        labels.append(terrain_index[terrain] if terrain else -1)
    if len(rows) < 2:
        _fail(path, f"{len(rows)} data rows; a file needs at least 2 (its rate comes from t)")
    for j, lines_empty in enumerate(empty):
        if lines_empty and len(lines_empty) < len(rows):
            _fail(
                path,
                "empty value; a signal is empty on every row of a file or on none",
                lines_empty[0],
                j + 2,
                names[j],
            )
    data = np.array(rows, dtype=np.float64)
    missing = tuple(n for n, e in zip(names, empty, strict=True) if e)
    return CsvFile(path, data[:, 0], data[:, 1:], np.array(labels, dtype=np.int64), missing)


def _on_grid(f: CsvFile) -> tuple[NDArray[np.float64], NDArray[np.int64], float]:
    """Values and labels at evenly spaced times (interpolated only when ``t`` jitters) and their rate."""
    t, n = f.t, f.t.shape[0]
    step = (t[-1] - t[0]) / (n - 1)
    x = np.nan_to_num(f.values, nan=0.0)  # missing columns; set back to NaN after resampling
    if np.abs(np.diff(t) - step).max() <= UNIFORM_TOLERANCE * step:
        return x, f.labels, 1.0 / step
    grid = t[0] + step * np.arange(n)
    x = np.column_stack([np.interp(grid, t, x[:, j]) for j in range(x.shape[1])])
    right = np.clip(np.searchsorted(t, grid), 1, n - 1)
    nearest = np.where(grid - t[right - 1] <= t[right] - grid, right - 1, right)
    return x, f.labels[nearest], 1.0 / step


def resample(f: CsvFile, config: Config) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """One file at the loop rate, clipped to the montage's ranges, its missing signals NaN."""
    x, labels, rate = _on_grid(f)
    try:
        up, down = resample_ratio(config.loop.rate_hz, rate)
    except ValueError as err:
        raise CsvFormatError(f"{f.path}: {err}") from None
    y, labels = resample_file(x, labels, up, down)
    signals = config.montage.signals
    np.clip(y, [s.min for s in signals], [s.max for s in signals], out=y)  # filter ringing stays in range
    y[:, [i for i, s in enumerate(signals) if s.name in f.missing]] = np.nan
    return y, labels


def load_participant(
    root: str | Path, pid: str, config: Config
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """One participant's sessions, each read and resampled on its own, concatenated in session order."""
    files = participant_files(root).get(pid)
    if not files:
        raise CsvFormatError(f"{root}: no recordings of participant {pid!r} (<participant>_<session>.csv)")
    read = [read_file(p, config) for p in files]
    empty = {name: sum(name in f.missing for f in read) for name in config.montage.names}
    if any(empty.values()):
        log.warning(
            "csv participant %s: %s; the pipeline holds a missing signal at mid-range (docs/datasets.md)",
            pid,
            ", ".join(f"{name} empty in {k} of {len(read)} files" for name, k in empty.items() if k),
        )
    parts = [resample(f, config) for f in read]
    return np.concatenate([v for v, _ in parts]), np.concatenate([y for _, y in parts])


def write_file(
    path: str | Path,
    config: Config,
    t: NDArray[np.float64],
    values: NDArray[np.float64],
    labels: NDArray[np.int64],
) -> None:
    """Write one recording in the format (exact float round trip; a NaN signal column is left empty)."""
    names = config.montage.names
    if values.shape != (t.shape[0], len(names)) or labels.shape != t.shape:
        raise ValueError(
            f"values {values.shape} / labels {labels.shape} do not fit {len(names)} signals × {t.shape[0]} rows"
        )
    with Path(path).open("w", encoding="utf-8", newline="") as fh:
        out = csv.writer(fh, lineterminator="\n")
        out.writerow(["t", *names, "terrain"])
        for k in range(t.shape[0]):
            cells = ["" if math.isnan(v) else repr(v) for v in values[k].tolist()]
            y = int(labels[k])
            out.writerow([repr(float(t[k])), *cells, config.terrains[y] if y >= 0 else ""])
