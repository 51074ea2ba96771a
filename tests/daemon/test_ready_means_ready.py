"""READY=1 only once the CAN bus is open and the model loaded; while the bus cannot open the daemon says
why in STATUS=, extends the start timeout and keeps retrying (docs/deployment.md, "Before READY").

Against a real AF_UNIX notify socket. The last test runs ``exo-daemon run`` itself (``run_service``: CAN
on python-can's virtual bus, Zenoh on loopback, READY, WATCHDOG, SIGTERM, the last checkpoint) in a
child process, as systemd would, and restarts it onto that checkpoint.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
import yaml

from exo_daemon.canbus.ingest import CanIngest
from exo_daemon.config import config_from_dict
from exo_daemon.daemon.checkpoint import CheckpointStore
from exo_daemon.daemon.run import wait_for_bus
from exo_daemon.daemon.sdnotify import Notifier

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    yield sock, path
    sock.close()


def datagrams(sock: socket.socket, until: str, timeout: float) -> list[str]:
    """Every datagram received until one contains ``until`` (or the timeout)."""
    out: list[str] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        sock.settimeout(max(0.01, end - time.monotonic()))
        try:
            out.append(sock.recv(65536).decode())
        except TimeoutError:
            break
        if until in out[-1]:
            break
    return out


class FlakyFactory:
    """A bus that cannot open the first ``fail`` times (as a missing interface does)."""

    def __init__(self, fail: int) -> None:
        self.fail, self.calls = fail, 0

    def __call__(self) -> can.BusABC:
        self.calls += 1
        if self.calls <= self.fail:
            raise OSError(19, "No such device")
        return can.Bus(interface="virtual", channel=f"ready-test-{id(self)}")


def test_while_the_bus_cannot_open_status_says_why_and_it_retries_then_returns(
    notify: tuple[socket.socket, str],
) -> None:
    sock, path = notify
    config = config_from_dict({"can": {"interface": "socketcan", "channel": "can7"}})
    factory = FlakyFactory(fail=3)
    ingest = CanIngest(config, bus_factory=factory, reopen_after_s=0.0)
    try:
        assert ingest.problem().startswith("cannot open: OSError")
        stop = threading.Event()
        assert wait_for_bus(ingest, Notifier(path), stop, config, retry_s=0.05)
        assert factory.calls == 4 and ingest.problem() == ""
        got = datagrams(sock, "never", timeout=0.3)
    finally:
        ingest.close()
    statuses = [d for d in got if d.startswith("STATUS=")]
    assert len(statuses) == 3, got
    assert statuses[0].startswith("STATUS=waiting for the CAN bus socketcan:can7: cannot open: OSError")
    assert "No such device" in statuses[0] and "retrying every 0.05 s" in statuses[0]
    assert all("EXTEND_TIMEOUT_USEC=150000\n" in d for d in statuses)
    assert got.count("WATCHDOG=1\n") == 3  # the watchdog still runs while it waits
    assert not any("READY=1" in d for d in got)


def test_a_stop_while_waiting_returns_false_without_ready(notify: tuple[socket.socket, str]) -> None:
    sock, path = notify
    config = config_from_dict({})
    ingest = CanIngest(config, bus_factory=FlakyFactory(fail=10**6), reopen_after_s=0.0)
    stop = threading.Event()
    threading.Timer(0.2, stop.set).start()
    try:
        assert not wait_for_bus(ingest, Notifier(path), stop, config, retry_s=0.05)
    finally:
        ingest.close()
    assert not any("READY=1" in d for d in datagrams(sock, "never", timeout=0.2))


def _config_file(tmp_path: Path, port: int) -> Path:
    cfg = {
        "skc": {"prototypes": 200, "active": [20, 10, 5]},
        "policy": {"encoder": [16, 8], "head": [8]},
        "learner": {"buffer_capacity": 48, "batch_recent": 4, "batch_replay": 4, "calibration_samples": 32},
        "checkpoint": {"directory": str(tmp_path / "state"), "interval_s": 1.0},
        "can": {"interface": "virtual", "channel": "exo-run-service-test"},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{port}"], "multicast_scouting": False},
    }
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    path.chmod(0o644)
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(config: Path, notify_path: str) -> subprocess.Popen[str]:
    env = {**os.environ, "NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "2000000"}
    env.pop("WATCHDOG_PID", None)
    return subprocess.Popen(
        [sys.executable, "-m", "exo_daemon.cli", "run", "--config", str(config)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.mark.slow
def test_run_service_sends_ready_watchdog_and_stopping_and_restarts_onto_its_checkpoint(
    tmp_path: Path, notify: tuple[socket.socket, str]
) -> None:
    sock, path = notify
    config = _config_file(tmp_path, _free_port())
    proc = _start(config, path)
    try:
        got = datagrams(sock, "READY=1", timeout=120)
        assert got and "READY=1" in got[-1], (got, proc.poll())
        assert "STATUS=running: paper30" in got[-1]
        got = datagrams(sock, "WATCHDOG=1", timeout=10)
        assert got and got[-1] == "WATCHDOG=1\n"
        time.sleep(2.5)  # at least one periodic checkpoint (interval 1 s)
        proc.send_signal(signal.SIGTERM)
        got = datagrams(sock, "STOPPING=1", timeout=30)
        assert got and got[-1] == "STOPPING=1\n"
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    state = tmp_path / "state"
    assert CheckpointStore(state).checkpoints(), out
    proc = _start(config, path)
    try:
        got = datagrams(sock, "READY=1", timeout=120)
        assert got and "READY=1" in got[-1]
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    # It started again on the directory the first run wrote (READY, clean exit) and restored it.
    assert proc.returncode == 0 and "checkpoints in" in out and "(restore: restored)" in out, out
