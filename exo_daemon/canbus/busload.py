"""Bus load from the DBC: worst-case frame bits × send rate, against the bitrate.

Worst-case classic-CAN frame length (Davis, Burns, Bril, Lukkien 2007, eq. 1): ``g + 8·s + 13 +
⌊(g + 8·s − 1) / 4⌋`` bits for ``s`` data bytes, ``g`` = 34 (11-bit id) or 54 (29-bit id): the stuffable
part, its worst-case stuff bits, and the 13 unstuffed bits (CRC delimiter, ACK, EOF, 3-bit interframe space).
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database

from .dbc import SENSOR_CYCLE_MS


def frame_bits_worst_case(data_bytes: int, extended: bool = False) -> int:
    """Bits on the wire of one classic CAN data frame with worst-case bit stuffing."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {data_bytes}")
    g = 54 if extended else 34
    return g + 8 * data_bytes + 13 + (g + 8 * data_bytes - 1) // 4


@dataclass(frozen=True, slots=True)
class BusLoad:
    """Worst-case load: bits per second by message name, total, and fraction of the bitrate."""

    per_message_bps: dict[str, float]
    bits_per_s: float
    bitrate: int

    @property
    def fraction(self) -> float:
        return self.bits_per_s / self.bitrate


def send_rate_hz(cycle_time_ms: int | None, rate_hz: float) -> float:
    """Rate of a message: tick-rate messages (and those without a cycle time) go at ``rate_hz``."""
    if not cycle_time_ms or cycle_time_ms == SENSOR_CYCLE_MS:
        return rate_hz
    return 1000.0 / cycle_time_ms


def bus_load(db: Database, rate_hz: float = 33.0, bitrate: int = 1_000_000) -> BusLoad:
    """Worst-case bus load of every message of ``db`` (each node once) at the tick rate ``rate_hz``."""
    per = {
        m.name: frame_bits_worst_case(m.length, m.is_extended_frame) * send_rate_hz(m.cycle_time, rate_hz)
        for m in db.messages
    }
    return BusLoad(per, sum(per.values()), bitrate)
