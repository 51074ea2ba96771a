"""Error frames injected on a real vcan0 through a raw socket reach CanIngest's bus state.

The kernel lets a CAN_RAW socket send a frame with CAN_ERR_FLAG set on vcan0, and python-can's socketcan
bus receives it as an error frame (it sets CAN_RAW_ERR_FILTER to every class). So bus-off,
error-passive and the restart are tested on SocketCAN itself (linux/can/error.h), and a vcan0 that goes
down is seen as the bus being down. Runs where vcan0 is usable, otherwise in the test VM. No timing
assertions: the loops only bound a hang.
"""

from __future__ import annotations

import socket
import struct
import subprocess
import time

import pytest

from exo_daemon.canbus.errors import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_FLAG,
    CAN_ERR_RESTARTED,
)
from exo_daemon.canbus.ingest import CanIngest
from exo_daemon.config import config_from_dict

pytestmark = pytest.mark.vcan
CFG = config_from_dict({"can": {"interface": "socketcan", "channel": "vcan0"}})


def inject(cls: int, crtl: int = 0) -> None:
    """Send one error frame on vcan0 from a raw socket, as a CAN driver's error reporting would."""
    with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
        s.bind(("vcan0",))
        s.send(struct.pack("=IB3x8s", CAN_ERR_FLAG | cls, 8, bytes([0, crtl, 0, 0, 0, 0, 0, 0])))


def state_becomes(ingest: CanIngest, want: str) -> str:
    state = ""
    for _ in range(250):
        state = ingest.snapshot().health.bus_state
        if state == want:
            break
        time.sleep(0.02)
    return state


def test_injected_error_frames_drive_bus_off_passive_and_restart() -> None:
    with CanIngest(CFG) as ingest:
        assert state_becomes(ingest, "active") == "active"
        inject(CAN_ERR_BUSOFF)
        assert state_becomes(ingest, "bus_off") == "bus_off"
        inject(CAN_ERR_RESTARTED)
        assert state_becomes(ingest, "active") == "active"
        inject(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE)
        assert state_becomes(ingest, "passive") == "passive"
        inject(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE)
        assert state_becomes(ingest, "active") == "active"
        assert ingest.core.errors.bus_off_count == 1 and ingest.core.errors.restarts == 1


def test_vcan0_down_is_the_bus_down_and_up_recovers_and_takes_error_frames_again() -> None:
    with CanIngest(CFG, reopen_after_s=0.2) as ingest:
        assert state_becomes(ingest, "active") == "active"
        subprocess.run(["ip", "link", "set", "vcan0", "down"], check=True)
        try:
            assert state_becomes(ingest, "down") == "down"
            assert ingest.problem() == "vcan0 is down"
        finally:
            subprocess.run(["ip", "link", "set", "vcan0", "up"], check=True)
        assert state_becomes(ingest, "active") == "active"
        assert ingest.problem() == ""
        inject(CAN_ERR_BUSOFF)  # the reopened socket takes error frames again
        assert state_becomes(ingest, "bus_off") == "bus_off"
