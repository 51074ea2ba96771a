"""python-can's socketcan interface on a real vcan0 (docs/method.md §10; §9, python-can).

Runs where vcan0 is usable, otherwise inside the test VM (tests/vcan/test_vcan_in_vm.py). No timing
assertions: receive timeouts only bound a hang; the wall-clock check separates epoch from monotonic.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

pytestmark = pytest.mark.vcan

CHANNEL = "vcan0"
RECV_TIMEOUT_S = 5.0


def open_bus(**kwargs: Any) -> can.BusABC:
    return can.Bus(interface="socketcan", channel=CHANNEL, **kwargs)


@pytest.fixture
def pair() -> Iterator[tuple[can.BusABC, can.BusABC]]:
    """A sender and a receiver socket on vcan0 (the receiver opened first, so it sees every frame)."""
    rx = open_bus()
    tx = open_bus()
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def receive(bus: can.BusABC) -> can.Message:
    msg = bus.recv(timeout=RECV_TIMEOUT_S)
    assert msg is not None, f"no frame on {CHANNEL} within {RECV_TIMEOUT_S} s"
    return msg


FRAMES = [
    can.Message(arbitration_id=0x000, is_extended_id=False, data=b""),
    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes([0xFF] * 8)),
    can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes([0x00, 0x80, 0x01, 0xFE, 0x55])),
    can.Message(arbitration_id=0x1FFFFFFF, is_extended_id=True, data=bytes(range(8))),
    can.Message(arbitration_id=0x18FF50E5, is_extended_id=True, data=b"\xa5"),
]


@pytest.mark.parametrize("sent", FRAMES, ids=lambda m: f"{m.arbitration_id:x}-{m.dlc}")
def test_classic_frame_round_trip_is_bit_exact(
    pair: tuple[can.BusABC, can.BusABC], sent: can.Message
) -> None:
    tx, rx = pair
    tx.send(sent)
    got = receive(rx)
    assert got.arbitration_id == sent.arbitration_id
    assert got.is_extended_id == sent.is_extended_id
    assert got.dlc == sent.dlc
    assert bytes(got.data) == bytes(sent.data)
    assert not got.is_error_frame and not got.is_remote_frame and not got.is_fd
    assert got.channel == CHANNEL


def test_fd_frame_round_trip_is_bit_exact() -> None:
    rx, tx = open_bus(fd=True), open_bus(fd=True)
    try:
        sent = can.Message(
            arbitration_id=0x321, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(range(64))
        )
        tx.send(sent)
        got = receive(rx)
        assert got.is_fd and got.bitrate_switch
        assert (got.arbitration_id, got.dlc, bytes(got.data)) == (0x321, 64, bytes(range(64)))
    finally:
        tx.shutdown()
        rx.shutdown()


def test_kernel_timestamps_are_wall_clock_and_ordered(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """SocketCAN stamps frames with the kernel's receive time on the epoch clock, not monotonic."""
    tx, rx = pair
    before = time.time()
    for i in range(5):
        tx.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i])))
    stamps = [receive(rx).timestamp for _ in range(5)]
    after = time.time()
    # A monotonic stamp would be seconds since boot, decades away from the epoch; 60 s is only slack.
    assert all(before - 60.0 <= t <= after + 60.0 for t in stamps), (before, stamps, after)
    assert stamps == sorted(stamps)


def test_burst_arrives_complete_in_order_and_error_free(pair: tuple[can.BusABC, can.BusABC]) -> None:
    """python-can enables error frames on socketcan: none may appear, no frame may be lost or reordered."""
    tx, rx = pair
    n = 200
    for i in range(n):
        tx.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=i.to_bytes(2, "big")))
    got = [receive(rx) for _ in range(n)]
    assert not any(m.is_error_frame for m in got)
    assert [int.from_bytes(m.data, "big") for m in got] == list(range(n))
    assert rx.recv(timeout=0.2) is None  # nothing extra (no error frames, no duplicates)


def test_kernel_filters_pass_only_matching_ids() -> None:
    rx = open_bus(can_filters=[{"can_id": 0x300, "can_mask": 0x7F0, "extended": False}])
    tx = open_bus()
    try:
        for can_id in (0x2FF, 0x300, 0x30F, 0x310, 0x305):
            tx.send(can.Message(arbitration_id=can_id, is_extended_id=False, data=b"\x01"))
        assert [receive(rx).arbitration_id for _ in range(3)] == [0x300, 0x30F, 0x305]
        assert rx.recv(timeout=0.2) is None
    finally:
        tx.shutdown()
        rx.shutdown()


def test_ip_tool_sees_vcan0_up() -> None:
    """iproute2 from the host root fs works here (the link down/up tests rely on it)."""
    ip = shutil.which("ip")
    assert ip is not None, "iproute2 `ip` not on PATH"
    out = subprocess.run(
        [ip, "-details", "link", "show", CHANNEL], capture_output=True, text=True, check=True
    )
    assert "vcan" in out.stdout
    assert ",UP" in out.stdout or "<UP" in out.stdout or "state UP" in out.stdout, out.stdout
