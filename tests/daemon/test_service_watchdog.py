"""The real daemon under a real notify socket: READY once started, WATCHDOG=1 from its own loop while it
runs, and no more pings once the loop hangs (docs/method.md §8)."""

from __future__ import annotations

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


class HangableIngest(LockstepIngest):
    """Recorded sample sets; once ``hang`` is set, ``snapshot`` blocks until ``release`` is set."""

    def __init__(self, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.hang = threading.Event()
        self.release = threading.Event()

    def snapshot(self, t: float | None = None) -> SampleSet:
        if self.hang.is_set():
            self.release.wait(30.0)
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
