"""FixedRateLoop and TimingStats on the VirtualClock: deadlines, late ticks, skipping, stats."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from exo_daemon.daemon.clock import RealClock, VirtualClock
from exo_daemon.daemon.loop import FixedRateLoop, TimingStats


def test_schedule_is_absolute_and_does_not_drift() -> None:
    clock = VirtualClock(start=100.0)
    loop = FixedRateLoop(clock, 33.0)
    seen: list[tuple[int, float]] = []

    def tick(i: int, t: float) -> None:
        seen.append((i, t))
        clock.advance(0.7 * loop.period * ((i % 3) / 2))  # uneven work, always inside the period

    assert loop.run(tick, n_ticks=3300) == 3300
    idx, times = zip(*seen, strict=True)
    assert list(idx) == list(range(3300))
    # tick k starts at t0 + k/33 exactly: 100 s of ticks, no drift
    assert times[-1] == pytest.approx(100.0 + 3299 / 33.0, abs=1e-9)
    assert np.allclose(np.diff(times), 1 / 33.0)
    s = loop.stats.summary()
    assert s["misses"] == 0 and s["late_ticks"] == 0 and s["skipped_periods"] == 0
    assert s["jitter_max_ms"] == pytest.approx(0.0, abs=1e-6)


def test_late_tick_is_counted_and_next_runs_immediately_without_skip() -> None:
    clock = VirtualClock()
    loop = FixedRateLoop(clock, 10.0)  # period 0.1 s
    starts: list[float] = []

    def tick(i: int, t: float) -> None:
        starts.append(clock.now())
        clock.advance(0.15 if i == 2 else 0.01)  # tick 2 overruns by half a period

    loop.run(tick, n_ticks=6)
    assert loop.stats.late_ticks == 1 and loop.stats.skipped_periods == 0
    assert starts[3] == pytest.approx(0.35)  # started late (immediately), not skipped
    assert starts[4] == pytest.approx(0.4)  # back on the original grid
    assert loop.stats.summary()["jitter_max_ms"] == pytest.approx(50.0)


def test_lost_whole_periods_are_skipped_not_burst() -> None:
    clock = VirtualClock()
    loop = FixedRateLoop(clock, 10.0)
    scheduled: list[float] = []

    def tick(i: int, t: float) -> None:
        scheduled.append(t)
        clock.advance(0.35 if i == 1 else 0.01)  # tick 1 (at 0.1) ends at 0.45: periods 0.2, 0.3 lost

    loop.run(tick, n_ticks=5)
    assert scheduled == pytest.approx([0.0, 0.1, 0.4, 0.5, 0.6])
    assert loop.stats.late_ticks == 1
    assert loop.stats.skipped_periods == 2
    assert loop.stats.misses == 3
    assert loop.period_index == 7


def test_remaining_reports_what_is_left_of_the_period() -> None:
    clock = VirtualClock()
    loop = FixedRateLoop(clock, 20.0)  # 50 ms
    left: list[float] = []

    def tick(i: int, t: float) -> None:
        clock.advance(0.012)
        left.append(loop.remaining())

    loop.run(tick, n_ticks=3)
    assert left == pytest.approx([0.038, 0.038, 0.038])


def test_iterator_form_accounts_work_done_in_the_body() -> None:
    clock = VirtualClock()
    loop = FixedRateLoop(clock, 100.0)
    for _i, _t in loop.ticks(4):
        clock.advance(0.004)
    s = loop.stats.summary()
    assert s["ticks"] == 4
    assert s["work_p50_ms"] == pytest.approx(4.0) and s["work_max_ms"] == pytest.approx(4.0)


def test_stop_event_ends_the_run() -> None:
    clock = VirtualClock()
    loop = FixedRateLoop(clock, 33.0)
    stop = threading.Event()

    def tick(i: int, t: float) -> None:
        if i == 9:
            stop.set()

    assert loop.run(tick, stop=stop) == 10
    assert loop.stats.ticks == 10


def test_exception_in_tick_propagates_after_accounting() -> None:
    loop = FixedRateLoop(VirtualClock(), 33.0)

    def tick(i: int, t: float) -> None:
        if i == 2:
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError, match="boom"):
        loop.run(tick, n_ticks=5)
    assert loop.stats.ticks == 3


@pytest.mark.parametrize("rate", [0.0, -1.0, math.inf, math.nan])
def test_bad_rate_is_refused(rate: float) -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        FixedRateLoop(VirtualClock(), rate)


def test_run_needs_an_end() -> None:
    with pytest.raises(ValueError, match="never ends"):
        FixedRateLoop(VirtualClock(), 33.0).run(lambda i, t: None)


def test_stats_ring_is_preallocated_and_percentiles_use_the_window() -> None:
    stats = TimingStats(capacity=100)
    buf = stats._work
    for i in range(1000):
        stats.record(work_s=1e-3 * (i % 100), jitter_s=1e-3 if i % 2 else -1e-3)
    assert stats._work is buf and buf.shape == (100,)  # no growth
    s = stats.summary()
    assert s["ticks"] == 1000 and s["window"] == 100
    assert s["work_max_ms"] == pytest.approx(99.0)
    assert s["work_p50_ms"] == pytest.approx(49.5)
    assert s["jitter_mean_ms"] == pytest.approx(0.0, abs=1e-9)
    assert s["jitter_std_ms"] == pytest.approx(1.0)
    assert s["jitter_max_ms"] == pytest.approx(1.0)
    assert s["jitter_p50_ms"] == pytest.approx(0.0) and s["jitter_p99_ms"] == pytest.approx(1.0)


def test_empty_stats_summary_is_nan_not_an_error() -> None:
    s = TimingStats().summary()
    assert s["ticks"] == 0 and math.isnan(s["work_p99_ms"])


def test_virtual_clock_is_monotonic() -> None:
    clock = VirtualClock(5.0)
    clock.sleep_until(3.0)
    assert clock.now() == 5.0
    with pytest.raises(ValueError, match="monotonic"):
        clock.advance(-1.0)


def test_real_clock_never_returns_before_the_deadline() -> None:
    clock = RealClock()
    for _ in range(5):
        target = clock.now() + 0.002
        clock.sleep_until(target)
        assert clock.now() >= target
    with pytest.raises(ValueError, match="spin_s"):
        RealClock(spin_s=-1.0)


def test_only_a_precise_wait_spins_and_the_prepare_wait_is_not_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """The busy wait (``spin_s``) is CPU time: a wait with ``precise=False`` (the loop's wait for its
    prepare step) sleeps the whole way instead. On a fake monotonic clock that ``time.sleep`` moves."""
    now = [100.0]
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    def monotonic() -> float:
        now[0] += 1e-6  # reading the clock takes a microsecond
        return now[0]

    monkeypatch.setattr(time, "monotonic", monotonic)
    monkeypatch.setattr(time, "sleep", sleep)
    clock = RealClock(spin_s=0.009)
    for precise in (True, False):
        clock.sleep_until(now[0] + 0.03, precise=precise)
    assert slept == [pytest.approx(0.021, abs=1e-4), pytest.approx(0.03, abs=1e-4)]  # a 9 ms spin, then none
    calls: list[bool] = []

    class Recording(VirtualClock):
        def sleep_until(self, t: float, precise: bool = True) -> None:
            calls.append(precise)
            super().sleep_until(t, precise)

    FixedRateLoop(Recording(), 10.0).run(lambda i, t: None, n_ticks=3, prepare=lambda: None, prepare_s=0.002)
    # the first deadline is now (its prepare step runs at once); then per tick the prepare step's wait
    # and the deadline's
    assert calls == [True, False, True, False, True]


def test_prepare_runs_its_lead_before_each_deadline_and_at_once_when_that_is_past() -> None:
    clock = VirtualClock(start=10.0)
    loop = FixedRateLoop(clock, 10.0)  # period 0.1 s
    prepared: list[float] = []
    starts: list[float] = []

    def tick(i: int, t: float) -> None:
        starts.append(clock.now())
        clock.advance(0.099 if i == 2 else 0.01)  # tick 2 leaves less than the 2 ms lead

    loop.run(tick, n_ticks=5, prepare=lambda: prepared.append(clock.now()), prepare_s=0.002)
    assert len(prepared) == len(starts) == 5
    assert prepared[0] == pytest.approx(10.0)  # the first deadline is now: prepare at once
    for k in (1, 2, 4):
        assert prepared[k] == pytest.approx(starts[k] - 0.002)
    assert prepared[3] == pytest.approx(starts[2] + 0.099)  # late for its lead: right after tick 2
    assert starts[3] == pytest.approx(10.3) and loop.stats.misses == 0
