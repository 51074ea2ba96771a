"""The real daemon under a real notify socket: READY once started, WATCHDOG=1 from its own loop while it
runs, and no more pings once the loop hangs (docs/method.md §8).

At the deployed rate (33 Hz) and the shipped unit's ``WatchdogSec=``, the keep-alives keep systemd's rule
(one at least every ``WatchdogSec``/2, sd_watchdog_enabled(3)), and a stalled tick stops them.
"""

from __future__ import annotations

import os
import re
import socket
import threading
import time
from pathlib import Path

import pytest
from test_service import frames, small_config

from exo_daemon.canbus.ingest import IngestCore
from exo_daemon.canbus.replay import lockstep
from exo_daemon.daemon.clock import RealClock
from exo_daemon.daemon.run import LockstepIngest
from exo_daemon.daemon.sdnotify import Notifier
from exo_daemon.daemon.service import Daemon
from exo_daemon.sample_set import SampleSet

UNIT = Path(__file__).parents[2] / "systemd" / "exo-daemon.service"


class HangableIngest(LockstepIngest):
    """Recorded sample sets; once ``hang`` is set, ``snapshot`` blocks until ``release`` is set; once
    ``slow_s`` is positive, every ``snapshot`` takes that long (a tick that overruns its period)."""

    def __init__(self, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.hang = threading.Event()
        self.release = threading.Event()
        self.slow_s = 0.0

    def snapshot(self, t: float | None = None) -> SampleSet:
        if self.hang.is_set():
            self.release.wait(30.0)
        if self.slow_s > 0.0 and not self.release.is_set():
            time.sleep(self.slow_s)
        return super().snapshot(t)


def _drain(sock: socket.socket, seconds: float) -> list[tuple[float, str]]:
    out, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            out.append((time.monotonic(), sock.recv(4096).decode()))
        except TimeoutError:
            break
    return out


def test_ready_then_watchdog_pings_that_stop_when_the_loop_hangs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    monkeypatch.setenv("WATCHDOG_USEC", "400000")  # pings due every 0.1 s
    monkeypatch.delenv("WATCHDOG_PID", raising=False)
    config = small_config()
    ingest = HangableIngest(lockstep(frames(config, 30.0), IngestCore(config), config.loop.rate_hz))
    daemon = Daemon(config, ingest, None, RealClock(), notifier=Notifier(str(path)))
    stop = threading.Event()
    daemon.start()
    runner = threading.Thread(target=daemon.run, kwargs={"stop": stop}, daemon=True)
    runner.start()
    try:
        running = _drain(sock, 1.5)
        ingest.hang.set()
        t_hang = time.monotonic()
        hung = _drain(sock, 1.5)
    finally:
        ingest.release.set()
        stop.set()
        runner.join(10.0)
        sock.close()
    texts = [m for _, m in running]
    assert texts[0].startswith("READY=1")
    pings = [t for t, m in running if "WATCHDOG=1" in m]
    assert len(pings) >= 5  # ~every 0.1 s while healthy
    late = [t for t, m in hung if "WATCHDOG=1" in m and t > t_hang + 0.2]
    assert late == []  # the loop hangs: no thread pings on its behalf
    assert not runner.is_alive()


def _unit_watchdog_s() -> float:
    """``WatchdogSec=`` of the shipped unit, in seconds."""
    found = re.search(r"^WatchdogSec=(\d+(?:\.\d+)?)s$", UNIT.read_text(encoding="utf-8"), re.MULTILINE)
    assert found is not None, f"{UNIT}: no WatchdogSec=<n>s line"
    return float(found[1])


@pytest.mark.parametrize("stall", ["hang", "overrun"])
def test_at_33_hz_keep_alives_keep_systemds_rule_and_stop_when_a_tick_stalls(
    stall: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Healthy: a WATCHDOG=1 at least every WatchdogSec/2, and no more often than the Watchdog's own
    spacing (a quarter of WatchdogSec, :class:`~exo_daemon.daemon.sdnotify.Watchdog`). Stalled, as a
    tick that never returns (``hang``) or ticks of 1.5 periods (``overrun``, which ``DEADLINE_MISSES``
    flags after ``safety.max_deadline_misses`` in a row): at most the one keep-alive already due is
    sent, none later than a quarter of WatchdogSec after the stall began, so systemd's kill comes at
    most 1.25 × WatchdogSec after it."""
    watchdog_s = _unit_watchdog_s()
    path = tmp_path / "notify"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    # As systemd sets them for a Type=notify unit with WatchdogSec= (NotifyAccess=main).
    monkeypatch.setenv("NOTIFY_SOCKET", str(path))
    monkeypatch.setenv("WATCHDOG_USEC", str(round(watchdog_s * 1e6)))
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    config = small_config()
    assert config.loop.rate_hz == 33.0  # the deployed rate, not the VM test's 10 Hz
    ingest = HangableIngest(lockstep(frames(config, 40.0), IngestCore(config), config.loop.rate_hz))
    daemon = Daemon(config, ingest, None, RealClock(config.loop.spin_s), notifier=Notifier())
    assert daemon.watchdog.enabled and daemon.watchdog.interval_s == watchdog_s
    stop = threading.Event()
    daemon.start()
    runner = threading.Thread(target=daemon.run, kwargs={"stop": stop}, daemon=True)
    runner.start()
    try:
        healthy_s = 3.0 * watchdog_s
        running = _drain(sock, healthy_s)
        ticks_before = daemon.counters.ticks
        misses_healthy = dict(daemon.counters.faults_seen).get("DEADLINE_MISSES", 0)
        t_stall = time.monotonic()
        if stall == "hang":
            ingest.hang.set()
        else:
            ingest.slow_s = 1.5 / config.loop.rate_hz
        stalled = _drain(sock, 1.5 * watchdog_s)
        ticks_stalled = daemon.counters.ticks - ticks_before
    finally:
        ingest.release.set()
        stop.set()
        runner.join(10.0)
        sock.close()
    assert running and running[0][1].startswith("READY=1")
    t_ready = running[0][0]
    pings = [t for t, m in running if "WATCHDOG=1" in m]
    gaps = [b - a for a, b in zip([t_ready, *pings], [*pings, t_stall], strict=True)]
    assert max(gaps) <= watchdog_s / 2, (
        f"a keep-alive gap of {max(gaps):.3f} s (WatchdogSec={watchdog_s:g}s); "
        f"ticks with DEADLINE_MISSES while healthy: {misses_healthy}"
    )
    assert len(pings) <= healthy_s / (watchdog_s / 4) + 1  # paced by the Watchdog, not once per tick
    late = [t - t_stall for t, m in stalled if "WATCHDOG=1" in m]
    assert len(late) <= 1 and all(d <= watchdog_s / 4 for d in late), late
    if stall == "overrun":  # the loop kept running; the keep-alives were withheld on its own verdict
        assert ticks_stalled >= 10 and daemon.watchdog.withheld > 0, (ticks_stalled, daemon.watchdog.withheld)
        assert daemon.counters.faults_seen.get("DEADLINE_MISSES", 0) > misses_healthy
    assert not runner.is_alive()
