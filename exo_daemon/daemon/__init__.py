"""The daemon's edge: clocks and the fixed-rate loop, sd_notify/watchdog, checkpoints, real-time set-up.

Everything with clocks, sockets, files and scheduler calls lives here, outside the pure core
(docs/method.md §7).
"""

from .checkpoint import CheckpointError, CheckpointStore, LoadResult
from .clock import Clock, RealClock, VirtualClock
from .loop import FixedRateLoop, TimingStats
from .rt import RealtimeResult, configure_realtime, freeze_gc
from .sdnotify import Notifier, Watchdog, watchdog_interval

__all__ = [
    "CheckpointError",
    "CheckpointStore",
    "Clock",
    "FixedRateLoop",
    "LoadResult",
    "Notifier",
    "RealClock",
    "RealtimeResult",
    "TimingStats",
    "VirtualClock",
    "Watchdog",
    "configure_realtime",
    "freeze_gc",
    "watchdog_interval",
]
