"""``firmware-sim convert hugadb IN_DIR --out OUT_DIR [--montage full|acc_emg]`` (docs/datasets.md).

``--format csv-dataset`` writes a csv dataset folder instead (:mod:`firmware_sim.convert_csv`,
docs/datasets.md), with ``--columns`` some of the montage's signals only.

Turns each HuGaDB participant's ``various`` recordings (read, cleaned and resampled to 33 Hz by
:mod:`exo_daemon.datasets.hugadb`) into one python-can log, framed exactly as the sensor nodes would
send it under the packaged HuGaDB DBC (:mod:`exo_daemon.canbus.frames` encodes: rolling counter,
CRC-8): every tick ``k`` at ``t0 + k / rate`` carries all sensor messages; the label goes out as a
MODE_SELECT frame when it changes and once a second; node status frames every ~100 ms. Masked
(corrupted-gyro) channels travel as the DBC's ``"invalid"`` raw value.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import can

from exo_daemon.canbus.dbc import SENSOR_CYCLE_MS, STATUS_CYCLE_MS, load_database, packaged_dbc_path
from exo_daemon.canbus.frames import FrameCodec
from exo_daemon.config import Config, packaged_config
from exo_daemon.datasets import hugadb
from exo_daemon.datasets.hugadb import HugadbError, Recording

LOG_FORMATS = ("blf", "asc", "csv")
FRAME_SPACING_S = 200e-6  # frames of one tick follow each other on the bus, well inside the 30 ms tick
LABEL_REPEAT_S = 1.0  # the mode selection is repeated this often even when unchanged
UPTIME_MAX_S = 1_677_721.0  # the status message's 24-bit uptime at 0.1 s


def hugadb_config(montage: str) -> Config:
    """The packaged daemon config of a HuGaDB montage (``hugadb_full`` / ``hugadb_acc_emg``)."""
    return packaged_config(f"hugadb_{montage}")


def hugadb_codec(config: Config) -> FrameCodec:
    """Frame codec of the config's DBC (a bare file name is looked up next to the packaged DBCs)."""
    dbc = Path(config.can.dbc)
    if config.can.dbc and not dbc.is_file():
        dbc = packaged_dbc_path().parent / config.can.dbc
    return FrameCodec(load_database(dbc if config.can.dbc else ""))


def _sensor_messages(codec: FrameCodec, names: Sequence[str]) -> list[tuple[str, list[tuple[str, int]]]]:
    """Sensor message name → its montage signals (with their column index), in DBC order."""
    missing = [n for n in names if n not in codec.message_of_signal]
    if missing:
        raise HugadbError(f"the DBC has no signal for {missing}")
    groups: dict[str, list[tuple[str, int]]] = {}
    for i, n in enumerate(names):
        groups.setdefault(codec.message_of_signal[n].name, []).append((n, i))
    order = [m.name for m in codec.db.messages]
    return sorted(groups.items(), key=lambda kv: order.index(kv[0]))


def recording_frames(
    rec: Recording, codec: FrameCodec, t0: float = 0.0, mode_message: str = "MODE_SELECT"
) -> Iterator[can.Message]:
    """The frames of a recording at ``rec.rate_hz``, in send order (pure, deterministic)."""
    period = 1.0 / rec.rate_hz
    messages = _sensor_messages(codec, rec.signal_names)
    status = [m.name for m in codec.db.messages if m.name.startswith("STATUS_")]
    label_every = max(1, round(LABEL_REPEAT_S * rec.rate_hz))
    status_every = max(1, round(STATUS_CYCLE_MS / SENSOR_CYCLE_MS))
    counters: dict[str, int] = {}

    def frame(name: str, values: dict[str, Any], t: float) -> can.Message:
        c = counters.get(name, 0)
        counters[name] = c + 1
        return codec.message(name, values, c, t)

    previous = -1
    for k in range(rec.steps):
        t = t0 + k * period
        slot = 0
        label = int(rec.labels[k])
        if label != previous or k % label_every == 0:
            yield frame(mode_message, {"terrain": rec.terrains[label]}, t)
            slot += 1
            previous = label
        row = rec.values[k]
        for name, signals in messages:
            yield frame(name, {n: float(row[i]) for n, i in signals}, t + slot * FRAME_SPACING_S)
            slot += 1
        if k % status_every == 0:
            for name in status:
                uptime = min(t - t0, UPTIME_MAX_S)
                values = {"node_state": "operational", "boot_count": 0, "uptime": uptime, "error_flags": 0}
                yield frame(name, values, t + slot * FRAME_SPACING_S)
                slot += 1


def write_log(frames: Iterator[can.Message], path: Path) -> int:
    """Write frames with python-can's Logger (format from the extension); returns the frame count."""
    n = 0
    with can.Logger(str(path)) as log:
        for msg in frames:
            log.on_message_received(msg)
            n += 1
    return n


@dataclass(frozen=True, slots=True)
class ConvertedParticipant:
    """What one participant's log holds (printed and written to ``summary.json``)."""

    participant: str
    log: str
    frames: int
    steps: int
    label_counts: dict[str, int]
    glitch_rows_dropped: int
    unmapped_rows_dropped: int
    masked: list[str]
    files: list[str]


def convert_hugadb(
    in_dir: str | Path,
    out_dir: str | Path,
    montage: hugadb.Montage = "full",
    fmt: str = "blf",
    participants: Sequence[str] | None = None,
) -> list[ConvertedParticipant]:
    """One log per participant in ``out_dir`` (``hugadb_<id>_<montage>.<fmt>``) plus ``summary.json``."""
    fmt = fmt.lstrip(".").lower()
    if fmt not in LOG_FORMATS:
        raise HugadbError(f"unknown log format {fmt!r}; allowed: {', '.join(LOG_FORMATS)} (or csv-dataset)")
    config = hugadb_config(montage)
    if config.terrains != hugadb.TERRAINS:
        raise HugadbError(f"config terrains {config.terrains} differ from the reader's {hugadb.TERRAINS}")
    codec = hugadb_codec(config)
    if not Path(in_dir).is_dir():
        raise HugadbError(f"{in_dir}: no such folder")
    pids = list(participants) if participants else hugadb.list_participants(in_dir)
    if not pids:
        raise HugadbError(
            f"{in_dir}: no HuGaDB recordings in this folder (expected HuGaDB_v1_various_<id>_<n>.txt); "
            "nothing converted"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done: list[ConvertedParticipant] = []
    for pid in pids:
        rec = hugadb.load_participant(in_dir, pid, montage, rate_hz=config.loop.rate_hz)
        path = out / f"hugadb_{pid}_{montage}.{fmt}"
        n = write_log(recording_frames(rec, codec), path)
        done.append(
            ConvertedParticipant(
                participant=pid,
                log=path.name,
                frames=n,
                steps=rec.steps,
                label_counts=dict(rec.label_counts),
                glitch_rows_dropped=rec.glitch_rows_dropped,
                unmapped_rows_dropped=rec.unmapped_rows_dropped,
                masked=list(rec.masked),
                files=list(rec.files),
            )
        )
    summary = {"montage": montage, "rate_hz": config.loop.rate_hz, "participants": [asdict(d) for d in done]}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return done


def describe(c: ConvertedParticipant) -> str:
    """The per-participant console line."""
    labels = ", ".join(f"{t} {n}" for t, n in c.label_counts.items())
    masked = f"{len(c.masked)} masked (corrupted gyro): {' '.join(c.masked)}" if c.masked else "none masked"
    return (
        f"participant {c.participant}: {c.steps} steps, {c.frames} frames -> {c.log}; labels: {labels}; "
        f"glitch rows dropped: {c.glitch_rows_dropped}; unmapped rows dropped: {c.unmapped_rows_dropped}; "
        f"{masked}"
    )


def run_convert(args: argparse.Namespace) -> int:
    """CLI entry of ``convert hugadb``: convert, print one line per participant; errors → exit code 2."""
    from .convert_csv import FORMAT, convert_hugadb_csv
    from .convert_csv import describe as describe_csv

    try:
        columns = None if args.columns is None else [c.strip() for c in args.columns.split(",") if c.strip()]
        if args.format == FORMAT:  # a csv dataset folder (docs/datasets.md), not a CAN log
            for d in convert_hugadb_csv(args.in_dir, args.out, args.montage, args.participants, columns):
                print(describe_csv(d), flush=True)
            return 0
        if columns is not None:
            raise HugadbError(f"--columns needs --format {FORMAT} (a CAN log carries the DBC's signals)")
        for c in convert_hugadb(args.in_dir, args.out, args.montage, args.format, args.participants):
            print(describe(c), flush=True)
    except (HugadbError, OSError) as err:
        print(f"firmware-sim convert: error: {err}", file=sys.stderr)
        return 2
    return 0


def add_convert_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``convert hugadb ...`` to a ``firmware-sim`` argparse subparsers object."""
    convert = subparsers.add_parser("convert", help="convert a public dataset into CAN logs")
    datasets = convert.add_subparsers(dest="dataset", required=True)
    p = datasets.add_parser("hugadb", help="HuGaDB v1 'various' recordings -> one CAN log per participant")
    p.add_argument("in_dir", help="folder with HuGaDB_v1_various_<id>_<n>.txt (+ corrupted_gyro_files.txt)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--montage", choices=hugadb.MONTAGES, default="full")
    p.add_argument(
        "--format",
        default="blf",
        help="CAN log format: blf (default), asc or csv (python-can's); or csv-dataset: montage.yaml and "
        "<participant>_<session>.csv files for exo-daemon eval --dataset csv (docs/datasets.md)",
    )
    p.add_argument("--participants", nargs="+", default=None, help="two-digit ids (default: all found)")
    p.add_argument(
        "--columns",
        metavar="NAMES",
        help="csv-dataset only: comma-separated montage signals to keep (e.g. one shank IMU: "
        "acc_ls_x,acc_ls_y,acc_ls_z,gyro_ls_x,gyro_ls_y,gyro_ls_z); default: all",
    )
    p.set_defaults(func=run_convert)
    return convert


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry (``python -m firmware_sim.convert hugadb ...``)."""
    parser = argparse.ArgumentParser(prog="firmware-sim")
    add_convert_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["convert", *(sys.argv[1:] if argv is None else argv)])
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
