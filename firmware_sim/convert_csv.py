"""``firmware-sim convert hugadb IN_DIR --out DIR --format csv-dataset``: HuGaDB as a csv dataset folder.

Writes the folder docs/datasets.md describes: ``montage.yaml`` (the packaged ``hugadb_<montage>``
config overlay, verbatim) and one ``<participant>_<session>.csv`` per HuGaDB ``various`` file, at the
dataset's own 58.8 Hz, in physical units. The rows are those :mod:`exo_daemon.datasets.hugadb` keeps
(glitch and unmapped rows dropped), a corrupted gyroscope's column is left empty for that file, so
``exo-daemon eval --dataset csv`` resamples exactly what ``--dataset hugadb`` does.

``--columns`` keeps some of the montage's signals only (in the montage's order), for a montage no
packaged config has: e.g. one shank IMU, ``acc_ls_x,acc_ls_y,acc_ls_z,gyro_ls_x,gyro_ls_y,gyro_ls_z``.
``montage.yaml`` is then the overlay with only those signals, its montage named
``hugadb_<montage>_columns``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from exo_daemon.config import Config, packaged_config
from exo_daemon.config.loader import parse_yaml
from exo_daemon.datasets import hugadb
from exo_daemon.datasets.csv_recordings import MONTAGE_FILE, write_file

FORMAT = "csv-dataset"


@dataclass(frozen=True, slots=True)
class ConvertedCsv:
    """One participant's files as written (printed by the CLI)."""

    participant: str
    files: list[str]
    rows: int
    skipped: list[str]  # HuGaDB files with fewer than 2 rows kept (a csv recording needs 2)


def select_columns(config: Config, overlay: str, columns: Sequence[str]) -> tuple[Config, str]:
    """``config`` and its overlay text with only the montage signals named in ``columns`` (montage order)."""
    unknown = [c for c in columns if c not in config.montage.names]
    if unknown or not columns:
        raise hugadb.HugadbError(
            f"--columns: {', '.join(unknown) or 'none given'} not in montage {config.montage.name} "
            f"(its signals: {', '.join(config.montage.names)})"
        )
    keep = set(columns)
    name = f"{config.montage.name}_columns"
    montage = dataclasses.replace(
        config.montage, name=name, signals=tuple(s for s in config.montage.signals if s.name in keep)
    )
    data = parse_yaml(overlay, config.montage.name)
    data["montage"] = {"name": name, "signals": [m for m in data["montage"]["signals"] if m["name"] in keep]}
    head = f"# {config.montage.name} reduced to {', '.join(montage.names)}\n"
    return dataclasses.replace(config, montage=montage), head + yaml.safe_dump(data, sort_keys=False)


def convert_hugadb_csv(
    in_dir: str | Path,
    out_dir: str | Path,
    montage: hugadb.Montage = "full",
    participants: Sequence[str] | None = None,
    columns: Sequence[str] | None = None,
) -> list[ConvertedCsv]:
    """Write ``out_dir/montage.yaml`` and each participant's session files (module docstring);
    ``columns``: only those signals."""
    name = f"hugadb_{montage}"
    config = packaged_config(name)
    if config.montage.names != hugadb.montage_signals(montage):
        raise hugadb.HugadbError(f"packaged config {name} differs from the reader's {montage} montage")
    overlay = resources.files("exo_daemon.config").joinpath(f"{name}.yaml").read_text(encoding="utf-8")
    if columns is not None:
        config, overlay = select_columns(config, overlay, columns)
    names = config.montage.names
    root = Path(in_dir)
    pids = list(participants) if participants else hugadb.list_participants(root)
    if not pids:
        raise hugadb.HugadbError(f"{root}: no HuGaDB recordings in this folder; nothing converted")
    defect_path = root / hugadb.DEFECT_LIST_NAME
    defects = hugadb.read_defect_list(defect_path) if defect_path.is_file() else {}
    to_label = {a: config.terrains.index(t) for a, t in hugadb.ACTIVITY_TO_TERRAIN.items()}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / MONTAGE_FILE).write_text(f"# {name}, written by firmware-sim convert hugadb\n{overlay}", "utf-8")
    done: list[ConvertedCsv] = []
    for pid in pids:
        files: list[str] = []
        skipped: list[str] = []
        rows = 0
        for path in hugadb.participant_files(root, pid):
            raw = hugadb.read_file(path)
            if raw.data.shape[0] < 2:
                skipped.append(raw.name)
                continue
            values = hugadb._physical(raw.data, names)
            bad = defects.get(raw.name, frozenset())
            values[
                :, [i for i, n in enumerate(names) if n.startswith("gyro_") and n.split("_")[1] in bad]
            ] = np.nan
            labels = np.array([to_label[int(a)] for a in raw.data[:, -1]], dtype=np.int64)
            t = np.arange(labels.shape[0]) / hugadb.RAW_RATE_HZ
            session = path.stem.rsplit("_", 1)[1]
            target = out / f"{pid}_{session}.csv"
            write_file(target, config, t, values, labels)
            files.append(target.name)
            rows += labels.shape[0]
        done.append(ConvertedCsv(pid, files, rows, skipped))
    return done


def describe(c: ConvertedCsv) -> str:
    """The per-participant console line."""
    skipped = f"; skipped (under 2 rows): {' '.join(c.skipped)}" if c.skipped else ""
    return f"participant {c.participant}: {len(c.files)} csv files, {c.rows} rows at {hugadb.RAW_RATE_HZ} Hz{skipped}"
