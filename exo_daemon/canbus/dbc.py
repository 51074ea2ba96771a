"""The DBC contract between sensor firmware and daemon (docs/method.md §9), generated from a montage.

Conventions every message follows (classic CAN, 8-byte frames, 11-bit ids, little-endian signals):
- bytes 0–5: payload, at most three 16-bit unsigned signals ``phys = offset + scale · raw``; the raw
  range covers the physical range with 25 % headroom each side, so out-of-range values are encodable;
  raw ``0xFFFF`` is the value-table entry ``"invalid"`` (the node's NaN);
- byte 6, bits 0–3: ``counter``, a rolling 4-bit counter per message id;
- byte 7: ``checksum``, CRC-8 over the id and bytes 0–6 (see :mod:`.frames`).
Sensor messages go every tick (``GenMsgCycleTime`` 30 ms = 33 Hz), node status every 100 ms, the user's
mode selection on change (budgeted at the tick rate). Montage names are DBC signal names.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import cantools
from cantools.database.can import Database

from ..config.schema import PAPER_TERRAINS, MontageConfig, SignalSpec

PACKAGED_DBC = "exo_paper30.dbc"
MODE_SELECT_ID = 0x080
SENSOR_BASE_ID = 0x100
STATUS_BASE_ID = 0x700
SIGNALS_PER_MESSAGE = 3
INVALID_RAW = 0xFFFF
NO_SELECTION_RAW = 0xFF
SENSOR_CYCLE_MS = 30
STATUS_CYCLE_MS = 100
MODE_NODE = "USER_SWITCH"
RECEIVER = "EXO_DAEMON"
NODE_STATES = {0: "boot", 1: "operational", 2: "fault"}


@dataclass(frozen=True, slots=True)
class Scaling:
    """Linear raw→physical map of one 16-bit signal."""

    scale: float
    offset: float

    @property
    def lo(self) -> float:
        return self.offset

    @property
    def hi(self) -> float:
        return self.offset + self.scale * (INVALID_RAW - 1)


def _nice_ceil(x: float) -> float:
    """Smallest 1, 2 or 5 × 10^k not below ``x``."""
    k = math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * 10**k >= x * (1 - 1e-12):
            return float(round(m * 10**k, 12))
    raise AssertionError("unreachable")


def scaling_for(spec: SignalSpec) -> Scaling:
    """16-bit scaling covering [min − span/4, max + span/4] with a round step."""
    span = spec.max - spec.min
    scale = _nice_ceil(1.5 * span / (INVALID_RAW - 1))
    offset = round(math.floor((spec.min - span / 4) / scale) * scale, 9)
    return Scaling(scale, offset)


def node_of(spec: SignalSpec) -> str:
    """The sensor node sending a signal: its kind plus side (``l``/``r`` name token) when there is one."""
    tokens = spec.name.lower().split("_")
    side = next((t for t in tokens if t in ("l", "r")), None)
    return (f"{spec.kind}_{side}" if side else spec.kind).upper()


def _fmt(x: float) -> str:
    x = round(float(x), 9)
    return repr(x) if x != int(x) else str(int(x))


def _sg(
    name: str, start: int, length: int, scale: float, offset: float, lo: float, hi: float, unit: str
) -> str:
    return (
        f' SG_ {name} : {start}|{length}@1+ ({_fmt(scale)},{_fmt(offset)}) [{_fmt(lo)}|{_fmt(hi)}] "{unit}"'
        f" {RECEIVER}"
    )


def _trailer() -> list[str]:
    return [
        _sg("counter", 48, 4, 1, 0, 0, 15, ""),
        _sg("checksum", 56, 8, 1, 0, 0, 255, ""),
    ]


def dbc_text(montage: MontageConfig, terrains: Sequence[str] = PAPER_TERRAINS) -> str:
    """The DBC source for ``montage`` and the terrain list of the mode-selection message."""
    nodes: dict[str, list[SignalSpec]] = {}
    for spec in montage.signals:
        nodes.setdefault(node_of(spec), []).append(spec)
    if len(terrains) >= NO_SELECTION_RAW:
        raise ValueError(f"at most {NO_SELECTION_RAW - 1} terrains fit the mode-selection message")
    lines = ['VERSION ""', "", "NS_ :", "", "BS_:", "", f"BU_: {RECEIVER} {MODE_NODE} {' '.join(nodes)}", ""]
    attrs: list[str] = []
    vals: list[str] = []
    frame_id = SENSOR_BASE_ID
    for node, specs in nodes.items():
        for part in range(0, len(specs), SIGNALS_PER_MESSAGE):
            chunk = specs[part : part + SIGNALS_PER_MESSAGE]
            lines.append(f"BO_ {frame_id} {node}_{part // SIGNALS_PER_MESSAGE + 1}: 8 {node}")
            for j, spec in enumerate(chunk):
                s = scaling_for(spec)
                lines.append(_sg(spec.name, 16 * j, 16, s.scale, s.offset, s.lo, s.hi, spec.unit))
                vals.append(f'VAL_ {frame_id} {spec.name} {INVALID_RAW} "invalid" ;')
            lines += [*_trailer(), ""]
            attrs.append(f'BA_ "GenMsgCycleTime" BO_ {frame_id} {SENSOR_CYCLE_MS};')
            frame_id += 1
    lines.append(f"BO_ {MODE_SELECT_ID} MODE_SELECT: 8 {MODE_NODE}")
    lines += [_sg("terrain", 0, 8, 1, 0, 0, 255, ""), *_trailer(), ""]
    attrs.append(f'BA_ "GenMsgCycleTime" BO_ {MODE_SELECT_ID} {SENSOR_CYCLE_MS};')
    choices = " ".join(f'{i} "{t}"' for i, t in enumerate(terrains))
    vals.append(f'VAL_ {MODE_SELECT_ID} terrain {choices} {NO_SELECTION_RAW} "none" ;')
    for k, node in enumerate([MODE_NODE, *nodes], start=1):
        sid = STATUS_BASE_ID + k
        lines.append(f"BO_ {sid} STATUS_{node}: 8 {node}")
        lines += [
            _sg("node_state", 0, 8, 1, 0, 0, 255, ""),
            _sg("boot_count", 8, 8, 1, 0, 0, 255, ""),
            _sg("uptime", 16, 24, 0.1, 0, 0, 1677721.5, "s"),
            _sg("error_flags", 40, 8, 1, 0, 0, 255, ""),
            *_trailer(),
            "",
        ]
        attrs.append(f'BA_ "GenMsgCycleTime" BO_ {sid} {STATUS_CYCLE_MS};')
        states = " ".join(f'{i} "{n}"' for i, n in NODE_STATES.items())
        vals.append(f"VAL_ {sid} node_state {states} ;")
    lines += ['BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;', 'BA_DEF_DEF_ "GenMsgCycleTime" 0;']
    return "\n".join([*lines, *attrs, *vals, ""])


def build_database(montage: MontageConfig, terrains: Sequence[str] = PAPER_TERRAINS) -> Database:
    """A cantools database for ``montage`` following the conventions above."""
    db = cantools.database.load_string(dbc_text(montage, terrains), database_format="dbc")
    assert isinstance(db, Database)
    return db


def packaged_dbc_path() -> Path:
    """Path of the packaged DBC (the paper's 30-signal montage, the 7 paper terrains)."""
    return Path(str(resources.files(__package__).joinpath(PACKAGED_DBC)))


def resolve_dbc(path: str | Path = "") -> Path:
    """Where a ``can.dbc`` setting points: empty → the packaged DBC; a bare name that is not a file here
    → the packaged DBC of that name (``hugadb_full.dbc``); anything else → that path."""
    if not str(path):
        return packaged_dbc_path()
    p = Path(path)
    if not p.exists() and p.name == str(path):
        packaged = packaged_dbc_path().with_name(p.name)
        if packaged.exists():
            return packaged
    return p


def load_database(path: str | Path = "") -> Database:
    """Load a DBC file (see :func:`resolve_dbc` for how ``path`` is found)."""
    db = cantools.database.load_file(str(resolve_dbc(path)), database_format="dbc")
    if not isinstance(db, Database):
        raise ValueError(f"{path}: not a CAN database")
    return db
