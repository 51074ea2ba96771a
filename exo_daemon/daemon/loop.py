"""Fixed-rate control loop on absolute deadlines, with timing statistics.

docs/method.md §8 (opensourceleg ``SoftRealtimeLoop``, Epically Powerful ``TimedLoopC``): tick *k* is
scheduled at ``t0 + k·period`` (deadline += period, computed without accumulating rounding error), never
``sleep(period − work)``, which drifts. A tick that overruns its period is counted as late; when whole
periods are lost the loop skips them (counted as misses) instead of bursting to catch up. Mean, std and
worst timing error are reported on exit (:meth:`TimingStats.summary`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from typing import Any, Protocol

import numpy as np

from .clock import Clock

TickFn = Callable[[int, float], None]
"""``tick_fn(tick_index, scheduled_time)``: one tick's work."""


class StopFlag(Protocol):
    """Anything with ``is_set()``, e.g. :class:`threading.Event`."""

    def is_set(self) -> bool: ...


class TimingStats:
    """Per-tick work time and start jitter in a preallocated ring; counters over the whole run.

    Percentiles (p50/p99) are over the last ``capacity`` ticks; mean/std/max and counters are over all
    ticks (Welford's running mean/variance), so memory stays constant however long the loop runs.
    """

    def __init__(self, capacity: int = 4096) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1; got {capacity}")
        self.capacity = capacity
        self._work = np.zeros(capacity, dtype=np.float64)
        self._jitter = np.zeros(capacity, dtype=np.float64)
        self.ticks = 0
        self.late_ticks = 0
        self.skipped_periods = 0
        self._work_max = 0.0
        self._jit_mean = 0.0
        self._jit_m2 = 0.0
        self._jit_max = -math.inf

    def record(self, work_s: float, jitter_s: float) -> None:
        """One executed tick: its work time and its start error (actual − scheduled start)."""
        i = self.ticks % self.capacity
        self._work[i] = work_s
        self._jitter[i] = jitter_s
        self.ticks += 1
        self._work_max = max(self._work_max, work_s)
        self._jit_max = max(self._jit_max, jitter_s)
        delta = jitter_s - self._jit_mean
        self._jit_mean += delta / self.ticks
        self._jit_m2 += delta * (jitter_s - self._jit_mean)

    @property
    def misses(self) -> int:
        """Late ticks plus skipped periods: every period whose tick did not finish in time."""
        return self.late_ticks + self.skipped_periods

    def summary(self) -> dict[str, Any]:
        """Timing report; times in milliseconds."""
        n = min(self.ticks, self.capacity)
        work = self._work[:n]
        out: dict[str, Any] = {
            "ticks": self.ticks,
            "misses": self.misses,
            "late_ticks": self.late_ticks,
            "skipped_periods": self.skipped_periods,
            "window": n,
        }
        if n == 0:
            nan = float("nan")
            keys = (
                "work_p50",
                "work_p99",
                "work_max",
                "jitter_mean",
                "jitter_std",
                "jitter_p50",
                "jitter_p99",
            )
            out.update({f"{k}_ms": nan for k in (*keys, "jitter_max")})
            return out
        p50, p99 = np.percentile(work, [50.0, 99.0])
        j50, j99 = np.percentile(self._jitter[:n], [50.0, 99.0])
        std = math.sqrt(self._jit_m2 / self.ticks)
        out.update(
            work_p50_ms=1e3 * float(p50),
            work_p99_ms=1e3 * float(p99),
            work_max_ms=1e3 * self._work_max,
            jitter_mean_ms=1e3 * self._jit_mean,
            jitter_std_ms=1e3 * std,
            jitter_p50_ms=1e3 * float(j50),
            jitter_p99_ms=1e3 * float(j99),
            jitter_max_ms=1e3 * self._jit_max,
        )
        return out


class FixedRateLoop:
    """Runs ticks at ``rate_hz`` against absolute deadlines on ``clock``.

    Use :meth:`run` with a ``tick_fn``, or iterate :meth:`ticks` and do the work in the loop body.
    Inside a tick, :meth:`remaining` tells what is left of the period (for learning after publishing).
    ``run(prepare=...)`` calls ``prepare()`` ``prepare_s`` before each deadline (work that may be done
    ahead, such as decoding the frames received so far), so the tick itself starts with less to do.
    """

    def __init__(self, clock: Clock, rate_hz: float, stats: TimingStats | None = None) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive finite number; got {rate_hz!r}")
        self.clock = clock
        self.rate_hz = float(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.stats = stats if stats is not None else TimingStats()
        self._t0: float | None = None
        self._period_index = 0  # period of the next (or current) tick, counting skipped ones
        self._tick_start = 0.0

    @property
    def period_index(self) -> int:
        """Index of the current tick's period since start (includes skipped periods)."""
        return self._period_index

    def _scheduled(self, k: int) -> float:
        assert self._t0 is not None
        return self._t0 + k * self.period

    def next_deadline(self) -> float:
        """When the current tick's period ends (= the next tick's scheduled start)."""
        return self._scheduled(self._period_index + 1)

    def remaining(self) -> float:
        """Seconds left in the current period (negative when the tick is already over its deadline)."""
        return self.next_deadline() - self.clock.now()

    def _begin(self, prepare: Callable[[], None] | None = None, prepare_s: float = 0.0) -> float:
        """Wait for the current period's start (``prepare()`` ``prepare_s`` before it); its scheduled time."""
        if self._t0 is None:
            self._t0 = self.clock.now()
        scheduled = self._scheduled(self._period_index)
        if prepare is not None:
            if self.clock.now() < scheduled - prepare_s:
                self.clock.sleep_until(scheduled - prepare_s, precise=False)
            prepare()
        self.clock.sleep_until(scheduled)
        self._tick_start = self.clock.now()
        return scheduled

    def _end(self, scheduled: float) -> None:
        """Account for the finished tick and choose the next period (skipping lost ones)."""
        end = self.clock.now()
        self.stats.record(end - self._tick_start, self._tick_start - scheduled)
        next_k = self._period_index + 1
        overrun = end - self._scheduled(next_k)
        if overrun > 0:
            self.stats.late_ticks += 1
            lost = int(overrun // self.period)
            if lost:
                self.stats.skipped_periods += lost
                next_k += lost
        self._period_index = next_k

    def ticks(self, n_ticks: int | None = None) -> Iterator[tuple[int, float]]:
        """Yield ``(tick_index, scheduled_time)`` on schedule; the loop body is the tick's work."""
        i = 0
        while n_ticks is None or i < n_ticks:
            scheduled = self._begin()
            try:
                yield i, scheduled
            finally:
                self._end(scheduled)
            i += 1

    def run(
        self,
        tick_fn: TickFn,
        stop: StopFlag | None = None,
        n_ticks: int | None = None,
        prepare: Callable[[], None] | None = None,
        prepare_s: float = 0.0,
    ) -> int:
        """Call ``tick_fn(tick_index, scheduled_time)`` each period until ``stop`` is set or ``n_ticks`` ran.

        ``prepare()``, if given, runs ``prepare_s`` before each scheduled start (at once when that moment
        has passed). Returns the number of ticks executed. An exception from ``tick_fn`` propagates (after
        the tick is accounted for): guarding the work against bad input is the tick's job.
        """
        if stop is None and n_ticks is None:
            raise ValueError("give a stop flag or n_ticks, or the loop never ends")
        done = 0
        while (n_ticks is None or done < n_ticks) and not (stop is not None and stop.is_set()):
            scheduled = self._begin(prepare, prepare_s)
            try:
                tick_fn(done, scheduled)
            finally:
                self._end(scheduled)
            done += 1
        return done
