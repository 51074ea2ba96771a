"""The frame sender: puts each tick's frames on a bus at 33 Hz against absolute deadlines.

Clock and sockets live here, not in the generator (docs/method.md §8: deadline += period, skip ahead when a
whole period is lost). A failed send (ENOBUFS, link down) is counted and the run goes on.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

log = logging.getLogger(__name__)


@dataclass(slots=True)
class SendStats:
    """Counts of one run."""

    ticks: int = 0
    sent: int = 0
    send_errors: int = 0
    late_ticks: int = 0


def send_ticks(
    bus: can.BusABC,
    frames_per_tick: Iterable[list[can.Message]],
    rate_hz: float = 33.0,
    realtime: bool = True,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> SendStats:
    """Send every tick's frames; with ``realtime`` one tick per period, else as fast as possible."""
    stats = SendStats()
    period = 1.0 / rate_hz
    deadline = clock()
    for frames in frames_per_tick:
        if realtime:
            now = clock()
            if now < deadline:
                sleep(deadline - now)
            elif now - deadline > period:
                stats.late_ticks += 1
                deadline = now
        for msg in frames:
            try:
                bus.send(msg)
                stats.sent += 1
            except can.CanError as exc:
                stats.send_errors += 1
                log.debug("send failed: %s", exc)
        stats.ticks += 1
        deadline += period
    return stats
