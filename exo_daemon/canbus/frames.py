"""Frame conventions shared by firmware and daemon: rolling counter, CRC-8 checksum, encode/decode.

Every message carries a 4-bit rolling counter (byte 6, bits 0–3) and a CRC-8 (SAE J1850: poly 0x1D,
init 0xFF, final xor 0xFF) over the frame id (2 bytes little-endian, 4 for extended ids) and bytes 0–6,
in byte 7 — as AUTOSAR E2E profile 1 does — so loss and duplication (counter) and corruption or a
misrouted id (checksum) are detectable. Values are physical; NaN travels as ``"invalid"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

import can
from cantools.database.can import Database, Message
from cantools.database.namedsignalvalue import NamedSignalValue

from .dbc import INVALID_RAW, Scaling

COUNTER_MODULO = 16
CRC_POLY = 0x1D


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc8(data: bytes) -> int:
    """CRC-8 SAE J1850 (check value of b"123456789" is 0x4B)."""
    crc = 0xFF
    for b in data:
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def frame_checksum(frame_id: int, data: bytes) -> int:
    """Checksum of a frame: CRC-8 over the id bytes and payload bytes 0–6."""
    id_bytes = frame_id.to_bytes(4 if frame_id > 0x7FF else 2, "little")
    return crc8(id_bytes + bytes(data[:7]))


class FrameStatus(Enum):
    """Outcome of the integrity check of one received frame."""

    OK = "ok"
    UNKNOWN_ID = "unknown_id"
    BAD_LENGTH = "bad_length"
    BAD_CHECKSUM = "bad_checksum"


def counter_of(data: bytes | bytearray) -> int:
    """The rolling counter of a frame (byte 6, low nibble)."""
    return data[6] & 0x0F


@dataclass(slots=True)
class CounterTracker:
    """Per-id rolling-counter bookkeeping: frames missed (gap) and repeated (duplicate)."""

    last: dict[int, int]

    def __init__(self) -> None:
        self.last = {}

    def observe(self, frame_id: int, counter: int) -> int:
        """Frames missed before this one (0 if in sequence), or −1 if it repeats the previous counter."""
        prev = self.last.get(frame_id)
        self.last[frame_id] = counter
        if prev is None:
            return 0
        if counter == prev:
            return -1
        return (counter - prev - 1) % COUNTER_MODULO

    def reset(self, frame_id: int) -> None:
        """Forget one id's counter (after a node reset its sequence starts anew)."""
        self.last.pop(frame_id, None)


class FrameCodec:
    """Encode and check/decode frames of a database that follows the conventions of :mod:`.dbc`."""

    def __init__(self, db: Database) -> None:
        self.db = db
        self.by_id: dict[int, Message] = {m.frame_id: m for m in db.messages}
        self.by_name: dict[str, Message] = {m.name: m for m in db.messages}
        self.message_of_signal: dict[str, Message] = {}
        self.scaling: dict[str, Scaling] = {}
        for m in db.messages:
            names = {s.name for s in m.signals}
            if not {"counter", "checksum"} <= names or m.length != 8:
                raise ValueError(f"message {m.name}: needs 8 bytes and 'counter'/'checksum' signals")
            for s in m.signals:
                if s.choices and INVALID_RAW in s.choices:
                    self.message_of_signal[s.name] = m
                    self.scaling[s.name] = Scaling(float(s.scale), float(s.offset))

    def quantize(self, signal: str, value: float) -> float:
        """The value the daemon decodes when the node sends ``value`` (NaN stays NaN; saturates)."""
        if math.isnan(value):
            return math.nan
        sc = self.scaling[signal]
        raw = min(max(round((value - sc.offset) / sc.scale), 0), INVALID_RAW - 1)
        return float(raw * sc.scale + sc.offset)

    def encode(self, message: str, values: Mapping[str, float | str], counter: int) -> bytes:
        """Payload of ``message`` with ``values`` (physical; NaN → ``"invalid"``), counter and checksum."""
        msg = self.by_name[message]
        data: dict[str, float | str] = {}
        for s in msg.signals:
            if s.name in ("counter", "checksum"):
                continue
            v = values.get(s.name, math.nan)
            if isinstance(v, str):
                data[s.name] = v
            elif math.isnan(v):
                data[s.name] = "invalid" if s.name in self.scaling else 0
            elif s.name in self.scaling:
                sc = self.scaling[s.name]
                data[s.name] = min(max(float(v), sc.lo), sc.hi)
            else:
                data[s.name] = v
        data["counter"] = counter % COUNTER_MODULO
        data["checksum"] = 0
        payload = bytearray(msg.encode(data, strict=False))
        payload[7] = frame_checksum(msg.frame_id, bytes(payload))
        return bytes(payload)

    def message(self, message: str, values: Mapping[str, float | str], counter: int, t: float) -> can.Message:
        """A python-can frame of ``message`` stamped ``t``."""
        frame_id = self.by_name[message].frame_id
        return can.Message(
            timestamp=t,
            arbitration_id=frame_id,
            is_extended_id=frame_id > 0x7FF,
            data=self.encode(message, values, counter),
        )

    def check(self, frame_id: int, data: bytes | bytearray) -> FrameStatus:
        """Integrity of a received frame, before decoding."""
        if frame_id not in self.by_id:
            return FrameStatus.UNKNOWN_ID
        if len(data) != 8:
            return FrameStatus.BAD_LENGTH
        if data[7] != frame_checksum(frame_id, bytes(data)):
            return FrameStatus.BAD_CHECKSUM
        return FrameStatus.OK

    def decode(self, frame_id: int, data: bytes | bytearray) -> dict[str, float | str]:
        """Decoded signals by name (cantools); value-table entries come back as their names."""
        decoded = self.by_id[frame_id].decode(bytes(data), decode_choices=True)
        if not isinstance(decoded, dict):
            raise ValueError(f"frame 0x{frame_id:x}: not a plain message")
        out: dict[str, float | str] = {}
        for k, v in decoded.items():
            out[k] = str(v.name) if isinstance(v, NamedSignalValue) else float(v)
        return out
