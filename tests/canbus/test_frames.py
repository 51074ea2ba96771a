"""DBC round trip, checksum/counter detection, bus load (docs/method.md §9)."""

from __future__ import annotations

import math

import pytest

from exo_daemon.canbus.busload import bus_load, frame_bits_worst_case
from exo_daemon.canbus.dbc import dbc_text, load_database
from exo_daemon.canbus.frames import CounterTracker, FrameCodec, FrameStatus, crc8
from exo_daemon.config import default_config


@pytest.fixture(scope="module")
def codec() -> FrameCodec:
    return FrameCodec(load_database())


def test_packaged_dbc_is_generated_from_default_montage() -> None:
    cfg = default_config()
    db = load_database()
    dbc_signals = {s.name for m in db.messages for s in m.signals}
    assert set(cfg.montage.names) <= dbc_signals
    from exo_daemon.canbus.dbc import packaged_dbc_path

    assert packaged_dbc_path().read_text() == dbc_text(cfg.montage, cfg.terrains)


def test_every_message_round_trips(codec: FrameCodec) -> None:
    cfg = default_config()
    specs = {s.name: s for s in cfg.montage.signals}
    for msg in codec.db.messages:
        values: dict[str, float | str] = {}
        for s in msg.signals:
            if s.name in specs:
                sp = specs[s.name]
                values[s.name] = sp.min + 0.37 * (sp.max - sp.min)
        if msg.name == "MODE_SELECT":
            values["terrain"] = "ramp_down"
        if msg.name.startswith("STATUS_"):
            values.update(node_state="operational", boot_count=3, uptime=12.3, error_flags=5)
        for counter in (0, 7, 15):
            data = codec.encode(msg.name, values, counter)
            assert codec.check(msg.frame_id, data) is FrameStatus.OK
            out = codec.decode(msg.frame_id, data)
            assert out["counter"] == counter
            for k, v in values.items():
                if isinstance(v, str):
                    assert out[k] == v
                elif k in codec.scaling:
                    assert out[k] == codec.quantize(k, v)
                    assert abs(float(out[k]) - v) <= codec.scaling[k].scale / 2 + 1e-9
                else:
                    assert out[k] == pytest.approx(v, abs=0.05)


def test_nan_and_out_of_range_are_encodable(codec: FrameCodec) -> None:
    data = codec.encode("EMG_L_1", {"emg_l_ta": math.nan, "emg_l_gm": 1100.0, "emg_l_sol": 1e9}, 1)
    out = codec.decode(0x100, data)
    assert out["emg_l_ta"] == "invalid"
    assert out["emg_l_gm"] == pytest.approx(1100.0)
    assert float(out["emg_l_sol"]) == pytest.approx(codec.scaling["emg_l_sol"].hi)


def test_crc8_check_value() -> None:
    assert crc8(b"123456789") == 0x4B


def test_checksum_detects_every_single_bit_flip_and_wrong_id(codec: FrameCodec) -> None:
    data = codec.encode("GONIOMETER_L_1", {"knee_l": 42.0}, 4)
    fid = codec.by_name["GONIOMETER_L_1"].frame_id
    for bit in range(64):
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert codec.check(fid, bad) is FrameStatus.BAD_CHECKSUM
    assert codec.check(codec.by_name["GONIOMETER_R_1"].frame_id, data) is FrameStatus.BAD_CHECKSUM
    assert codec.check(0x555, data) is FrameStatus.UNKNOWN_ID
    assert codec.check(fid, data[:7]) is FrameStatus.BAD_LENGTH


def test_counter_detects_loss_and_duplication() -> None:
    t = CounterTracker()
    assert [t.observe(1, c) for c in (14, 15, 0, 0, 3, 4)] == [0, 0, 0, -1, 2, 0]
    assert t.observe(2, 9) == 0  # ids are independent


def test_worst_case_frame_bits() -> None:
    assert frame_bits_worst_case(8) == 135
    assert frame_bits_worst_case(0) == 55
    assert frame_bits_worst_case(8, extended=True) == 160
    with pytest.raises(ValueError):
        frame_bits_worst_case(9)


def test_bus_load_at_33_hz_is_under_30_percent() -> None:
    db = load_database()
    load = bus_load(db, rate_hz=33.0, bitrate=1_000_000)
    sensors = [m for m in db.messages if m.cycle_time == 30]
    assert len(sensors) == 13  # 12 sensor messages + the mode selection budgeted every tick
    assert load.bits_per_s == pytest.approx(135 * (13 * 33.0 + 7 * 10.0))
    assert load.fraction < 0.30
