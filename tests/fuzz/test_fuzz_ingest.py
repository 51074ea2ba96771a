"""Fuzz the CAN frame decoder and ingest: ``FrameCodec.check/decode``, ``IngestCore``.

Frames are arbitrary (any id, length, flags, timestamp order) or valid frames of the packaged DBC with
mutated payloads — some with the checksum recomputed, so the decoder itself is reached with every bit
pattern. ``IngestCore.feed`` must never raise; a frame that fails the integrity check never changes a
value; values held are NaN or inside the montage's range; the user's selection is a terrain or None.
"""

from __future__ import annotations

import functools

import can
import numpy as np
from cantools.database.can import Database
from fuzz_common import FUZZ
from hypothesis import given
from hypothesis import strategies as st

from exo_daemon.canbus.frames import FrameCodec, FrameStatus, frame_checksum
from exo_daemon.canbus.ingest import IngestCore, database_for
from exo_daemon.config import Config, default_config


@functools.cache
def _setup() -> tuple[Config, Database, tuple[int, ...]]:
    config = default_config()
    db = database_for(config)
    return config, db, tuple(m.frame_id for m in db.messages)


class _Bytes:
    """Consumes a fuzz blob (libFuzzer's FuzzedDataProvider style): one cheap draw, shrinkable."""

    def __init__(self, blob: bytes) -> None:
        self.blob, self.pos = blob, 0

    def take(self, n: int) -> bytes:
        out = self.blob[self.pos : self.pos + n]
        self.pos += n
        return out

    def int(self, n_bytes: int = 1) -> int:
        return int.from_bytes(self.take(n_bytes).ljust(n_bytes, b"\0"), "little")

    @property
    def left(self) -> bool:
        return self.pos < len(self.blob)


def frames_from(blob: bytes) -> list[can.Message]:
    """Frames from a blob: any id/length/flags, or a DBC id with 7 fuzzed bytes and a valid checksum."""
    _, _, ids = _setup()
    src, out = _Bytes(blob), list[can.Message]()
    while src.left and len(out) < 12:
        head = src.int()
        kind = head & 3
        fid = ids[src.int() % len(ids)] if kind else src.int(4) & 0x1FFFFFFF
        if kind >= 2:  # the decoder sees every payload bit pattern
            body = src.take(7).ljust(7, b"\0")
            data = body + bytes([frame_checksum(fid, body)])
        else:
            data = src.take(src.int() % (13 if kind else 65))
        flags = (head >> 2) & 15 if kind != 3 else 0
        t = (src.int(4) - 2**31) / 1000.0
        msg = can.Message(
            timestamp=t,
            arbitration_id=fid,
            is_extended_id=fid > 0x7FF or bool(flags & 1),
            is_error_frame=bool(flags & 2),
            is_remote_frame=bool(flags & 4),
            is_fd=bool(flags & 8) or len(data) > 8,
            data=data,
            check=False,
        )
        out.append(msg)
    return out


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.array_equal(a, b, equal_nan=True))


@FUZZ
@given(st.binary(min_size=1, max_size=160), st.floats(-1e6, 1e6))
def test_feed_never_raises_and_bad_frames_change_nothing(blob: bytes, t: float) -> None:
    config, db, _ = _setup()
    msgs = frames_from(blob)
    core = IngestCore(config, db)
    codec: FrameCodec = core.codec
    for msg in msgs:
        before = core.values.copy()
        status = codec.check(msg.arbitration_id, bytes(msg.data))
        core.feed(msg)
        if status is not FrameStatus.OK or msg.is_error_frame or msg.is_remote_frame:
            assert _same(core.values, before)
        else:
            decoded = codec.decode(msg.arbitration_id, bytes(msg.data))  # a checked frame decodes
            assert all(isinstance(v, float | str) for v in decoded.values())
    held = core.values[~np.isnan(core.values)]
    lo, hi = core.lo[~np.isnan(core.values)], core.hi[~np.isnan(core.values)]
    assert np.all((lo <= held) & (held <= hi))
    assert core.mode_selection is None or 0 <= core.mode_selection < len(config.terrains)
    snap = core.snapshot(t)
    h = snap.health
    assert h.frames_rx == len(msgs)
    problems = h.checksum_errors + h.decode_errors + h.error_frames + h.duplicates
    assert problems <= len(msgs)
    assert _same(snap.values, core.values) and snap.values.shape == (len(config.montage.signals),)
    assert core.snapshot(t).health.frames_rx == 0  # counters are per snapshot
