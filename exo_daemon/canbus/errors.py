"""SocketCAN error frames → the controller's bus state (linux/can/error.h).

python-can's ``socketcan`` bus does not implement ``state`` (it always reads ACTIVE; docs/deployment.md),
so on SocketCAN bus-off and error-passive arrive only as error frames (``is_error_frame``): the error
class is a bit mask in the CAN id, the controller's detail in ``data[1]``. The kernel sends one when
the controller changes state: ``CAN_ERR_CRTL`` with the RX/TX warning or passive bits (and
``CAN_ERR_CRTL_ACTIVE`` when it is back to error-active), ``CAN_ERR_BUSOFF`` on bus-off, and
``CAN_ERR_RESTARTED`` once ``restart-ms`` (or ``ip link set canX type can restart``) brought it back.
:class:`ErrorFrameState` folds those into the state the daemon's safety checks read.
"""

from __future__ import annotations

from dataclasses import dataclass

import can

# Error classes, in the CAN id of an error frame (linux/can/error.h).
CAN_ERR_TX_TIMEOUT = 0x00000001
CAN_ERR_LOSTARB = 0x00000002
CAN_ERR_CRTL = 0x00000004
CAN_ERR_PROT = 0x00000008
CAN_ERR_TRX = 0x00000010
CAN_ERR_ACK = 0x00000020
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_BUSERROR = 0x00000080
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CNT = 0x00000200
CAN_ERR_FLAG = 0x20000000  # in struct can_frame's can_id; python-can strips it into is_error_frame
# Controller problems, data[1] of a CAN_ERR_CRTL frame.
CAN_ERR_CRTL_UNSPEC = 0x00
CAN_ERR_CRTL_RX_OVERFLOW = 0x01
CAN_ERR_CRTL_TX_OVERFLOW = 0x02
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

_PASSIVE = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE
_WARNING = CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING


def error_frame(cls: int, crtl: int = 0, data: bytes | None = None) -> can.Message:
    """An error frame as python-can hands one over from SocketCAN (class bits in the id, 8 data bytes)."""
    payload = bytearray(data if data is not None else bytes(8))
    payload[1] = crtl
    return can.Message(arbitration_id=cls, is_error_frame=True, is_extended_id=True, data=bytes(payload))


@dataclass(slots=True)
class ErrorFrameState:
    """The controller state the error frames have reported so far: ``active``, ``passive`` or ``bus_off``.

    ``warning`` is True while the controller reported the RX/TX warning level (error counters ≥ 96) and
    has not gone back to error-active since; it is reported, not a fault. ``bus_off`` stays until a
    ``CAN_ERR_RESTARTED`` (the kernel's restart) or ``CAN_ERR_CRTL_ACTIVE``; a reopened bus starts at
    ``active`` (:meth:`reset`).
    """

    state: str = "active"
    warning: bool = False
    bus_off_count: int = 0
    restarts: int = 0

    def feed(self, msg: can.Message) -> None:
        """Fold one error frame in (other frames are ignored)."""
        if not msg.is_error_frame:
            return
        cls = msg.arbitration_id
        crtl = msg.data[1] if len(msg.data) > 1 else 0
        if cls & CAN_ERR_RESTARTED:
            self.state, self.warning = "active", False
            self.restarts += 1
        if cls & CAN_ERR_CRTL:
            if crtl & CAN_ERR_CRTL_ACTIVE:
                self.state, self.warning = "active", False
            if crtl & _WARNING:
                self.warning = True
            if crtl & _PASSIVE and self.state != "bus_off":
                self.state = "passive"
        if cls & CAN_ERR_BUSOFF:
            self.state = "bus_off"
            self.bus_off_count += 1

    def reset(self) -> None:
        self.state, self.warning = "active", False
