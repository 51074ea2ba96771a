"""SocketCAN error frames decoded into the bus state (linux/can/error.h; docs/deployment.md).

python-can's socketcan bus always reports ``state`` ACTIVE, so bus-off and error-passive reach the daemon
only as error frames. Here real error-frame ``can.Message``s (as python-can builds them from a raw
socket: class bits in the id, controller detail in data[1]) go through the same decode path as live
frames (``IngestCore.feed``) and through ``CanIngest`` on a python-can bus; tests/vcan/test_vcan_error_frames.py
injects the same frames on a real vcan0. The safety checks then fire CAN_BUS_OFF / CAN_BUS_ERROR.
"""

from __future__ import annotations

import time

import can
import numpy as np
import pytest

from exo_daemon.canbus.errors import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_RX_WARNING,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_PROT,
    CAN_ERR_RESTARTED,
    ErrorFrameState,
    error_frame,
)
from exo_daemon.canbus.ingest import CanIngest, IngestCore
from exo_daemon.config import config_from_dict
from exo_daemon.decision.checks import LoopFacts
from exo_daemon.decision.safety import SafetyMonitor

CONFIG = config_from_dict({})


def states(*frames: can.Message) -> list[str]:
    core = IngestCore(CONFIG)
    out = []
    for i, f in enumerate(frames):
        core.feed(f)
        out.append(core.snapshot(0.03 * i).health.bus_state)
    return out


def test_busoff_then_restarted() -> None:
    assert states(error_frame(CAN_ERR_BUSOFF), error_frame(CAN_ERR_PROT), error_frame(CAN_ERR_RESTARTED)) == [
        "bus_off",
        "bus_off",  # a protocol error does not end bus-off: only the restart does
        "active",
    ]


@pytest.mark.parametrize("bit", [CAN_ERR_CRTL_RX_PASSIVE, CAN_ERR_CRTL_TX_PASSIVE])
def test_controller_passive_then_back_to_active(bit: int) -> None:
    assert states(error_frame(CAN_ERR_CRTL, bit), error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE)) == [
        "passive",
        "active",
    ]


@pytest.mark.parametrize("bit", [CAN_ERR_CRTL_RX_WARNING, CAN_ERR_CRTL_TX_WARNING])
def test_warning_is_reported_but_the_bus_stays_active(bit: int) -> None:
    core = IngestCore(CONFIG)
    core.feed(error_frame(CAN_ERR_CRTL, bit))
    assert core.errors.warning and core.snapshot(0.0).health.bus_state == "active"
    core.feed(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE))
    assert not core.errors.warning


def test_passive_does_not_hide_bus_off_and_restart_clears_both() -> None:
    s = ErrorFrameState()
    s.feed(error_frame(CAN_ERR_BUSOFF))
    s.feed(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE))
    assert s.state == "bus_off" and s.bus_off_count == 1
    s.feed(error_frame(CAN_ERR_RESTARTED))
    assert s.state == "active" and s.restarts == 1
    s.feed(can.Message(arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))  # a data frame with that id
    assert s.state == "active"


def test_the_interface_state_and_the_error_frames_give_the_worse() -> None:
    core = IngestCore(CONFIG)
    core.feed(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE))
    core.bus_state = "down"
    assert core.snapshot(0.0).health.bus_state == "down"
    core.bus_state = "active"
    assert core.snapshot(0.0).health.bus_state == "passive"


def test_error_frames_fire_and_clear_the_safety_faults() -> None:
    core = IngestCore(CONFIG)
    monitor = SafetyMonitor(CONFIG)
    lo = np.array([s.min for s in CONFIG.montage.signals])
    facts = LoopFacts(learner_updates=10_000)

    def faults(t: float) -> tuple[str, ...]:
        s = core.snapshot(t)
        s = type(s)(**{**{k: getattr(s, k) for k in s.__slots__}, "values": lo, "age_s": np.zeros(lo.size)})
        return monitor.update(t, s, None, facts)

    core.feed(error_frame(CAN_ERR_BUSOFF))
    assert "CAN_BUS_OFF" in faults(0.0)
    core.feed(error_frame(CAN_ERR_RESTARTED))
    assert "CAN_BUS_OFF" in faults(0.5)  # latched for its recovery time
    assert "CAN_BUS_OFF" not in faults(2.0)
    core.feed(error_frame(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE))
    assert "CAN_BUS_ERROR" in faults(4.0)
    assert any("error-passive" in d for d in monitor.describe())


def test_error_frames_on_a_python_can_bus_reach_the_bus_state_through_can_ingest() -> None:
    """The live edge: error frames received by CanIngest's notifier (python-can's virtual bus)."""
    channel = "exo-error-frames-test"
    cfg = config_from_dict({"can": {"interface": "virtual", "channel": channel}})
    with can.Bus(interface="virtual", channel=channel) as tx, CanIngest(cfg) as ingest:
        tx.send(error_frame(CAN_ERR_BUSOFF))
        state = ""
        for _ in range(100):
            state = ingest.snapshot().health.bus_state
            if state == "bus_off":
                break
            time.sleep(0.02)
        assert state == "bus_off"
        tx.send(error_frame(CAN_ERR_RESTARTED))
        for _ in range(100):
            state = ingest.snapshot().health.bus_state
            if state == "active":
                break
            time.sleep(0.02)
        assert state == "active"
