"""Optional real-time set-up of the control loop: CPU affinity, SCHED_FIFO, a frozen GC heap.

docs/method.md §8: ``SCHED_FIFO`` fails with EPERM on kernels with RT group scheduling (or without
CAP_SYS_NICE / RLIMIT_RTPRIO), so every step is optional and degrades with one log line, never an
exception. ``gc.freeze()`` after start-up moves the long-lived objects out of the collector's reach so
its pauses stay short (docs/method.md §8, allocation and the garbage collector). The numerical set-up
shared with training and evaluation (one BLAS thread, subnormals flushed) lives in :mod:`exo_daemon.runtime`.

Affinity and scheduling policy are per thread on Linux: both apply to the calling thread, and threads it
starts later inherit them. ``isolate=True`` (call it from the loop thread once the CAN notifier, the Zenoh
runtime and the checkpoint writer are running) also moves every other thread of the process to the
process's remaining CPUs, so none of them waits behind the loop on its core: the Zenoh sender in
particular then puts the mode on the wire while the loop goes on to learn (end-to-end latency: docs/protocol.md "Measured").
"""

from __future__ import annotations

import errno
import gc
import logging
import os
import threading
from dataclasses import dataclass, field

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RealtimeResult:
    """What :func:`configure_realtime` achieved; ``messages`` holds one line per step that degraded."""

    affinity: tuple[int, ...] | None
    fifo_priority: int | None
    messages: tuple[str, ...] = field(default=())
    others: tuple[int, ...] | None = None  # where the process's other threads went (isolate=True)


def _set_affinity(cpus: tuple[int, ...]) -> tuple[tuple[int, ...] | None, str | None]:
    try:
        os.sched_setaffinity(0, set(cpus))
    except OSError as err:
        return None, f"cpu affinity {cpus} not applied ({errno.errorcode.get(err.errno or 0, '?')}): {err}"
    except (ValueError, OverflowError) as err:
        return None, f"cpu affinity {cpus} not applied: {err}"
    return tuple(sorted(os.sched_getaffinity(0))), None


def move_other_threads(cpus: set[int]) -> str | None:
    """Pin every thread of this process except the calling one to ``cpus``; a message if one was refused."""
    me = threading.get_native_id()
    for tid in (int(t) for t in os.listdir("/proc/self/task")):
        if tid == me:
            continue
        try:
            os.sched_setaffinity(tid, cpus)
        except ProcessLookupError:  # the thread ended meanwhile
            continue
        except OSError as err:
            return f"thread {tid} not moved to cpus {sorted(cpus)}: {err}"
    return None


def _set_fifo(priority: int) -> tuple[int | None, str | None]:
    try:
        lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
        if not lo <= priority <= hi:
            return None, f"SCHED_FIFO priority {priority} outside [{lo}, {hi}]: not applied"
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        name = errno.errorcode.get(err.errno or 0, "?")
        hint = " (needs CAP_SYS_NICE or LimitRTPRIO=; RT group scheduling also refuses it)"
        return None, f"SCHED_FIFO priority {priority} not applied ({name}): {err}{hint}"
    return priority, None


def configure_realtime(
    cpu_affinity: tuple[int, ...] | None, fifo_priority: int | None, isolate: bool = False
) -> RealtimeResult:
    """Pin the calling thread to ``cpu_affinity`` and/or switch it to SCHED_FIFO at ``fifo_priority``.

    Either may be ``None`` (skipped; an empty affinity tuple too). With ``isolate`` the process's other
    threads move to the CPUs it may use outside ``cpu_affinity`` (none left: they stay). A step that
    fails is logged once as a warning and reported in the result; this function never raises for a
    refused request.
    """
    messages: list[str] = []
    affinity: tuple[int, ...] | None = None
    priority: int | None = None
    others: tuple[int, ...] | None = None
    allowed = os.sched_getaffinity(0)
    if cpu_affinity:  # None or () : not requested
        affinity, msg = _set_affinity(tuple(cpu_affinity))
        if msg:
            messages.append(msg)
        rest = allowed - set(cpu_affinity)
        if affinity is not None and isolate and rest:
            msg = move_other_threads(rest)
            if msg:
                messages.append(msg)
            else:
                others = tuple(sorted(rest))
    if fifo_priority is not None:
        priority, msg = _set_fifo(int(fifo_priority))
        if msg:
            messages.append(msg)
    for msg in messages:
        log.warning("real-time set-up degraded: %s", msg)
    return RealtimeResult(affinity=affinity, fifo_priority=priority, messages=tuple(messages), others=others)


M_ARENA_MAX = -8  # glibc mallopt parameter (malloc.h)


def limit_malloc_arenas(n: int = 2) -> bool:
    """Cap glibc's malloc arenas at ``n`` (``mallopt(M_ARENA_MAX)``); False where libc is not glibc.

    glibc gives a thread that finds the arenas busy a new one (up to 8 per core), each holding its own
    freed memory; once the loop runs alone on its core, the writer and Zenoh threads allocate at the
    same time as it and new arenas keep appearing. Measured in the 10-minute soak: RSS +8.8 MB
    uncapped. Call it at start-up, before the threads start.
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = bool(libc.mallopt(M_ARENA_MAX, int(n)))
    except (OSError, AttributeError):
        ok = False
    if not ok:
        log.info("malloc arenas not capped (not glibc?)")
    return ok


def freeze_gc() -> int:
    """Collect once, then ``gc.freeze()`` everything alive (call after start-up). Returns the frozen count."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()
