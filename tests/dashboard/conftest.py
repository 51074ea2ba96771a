"""Plumbing for the web dashboard's tests: Zenoh sessions on loopback (multicast scouting off), the
dashboard as a child process, and Debian's Chromium for the browser test (never a downloaded browser)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from exo_daemon.config import ZenohConfig
from exo_daemon.zenoh_link.session import loopback_endpoint, open_session

IN_CI = os.environ.get("CI", "").lower() == "true"
CHROMIUM = "/usr/bin/chromium"
# As root in this sandbox Chromium needs these; the background-networking ones keep it off the network.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts"  # in .gitignore; CI keeps what the browser test saw


@dataclass
class Link:
    endpoint: str
    daemon: zenoh.Session
    peer: zenoh.Session


@pytest.fixture(scope="module")
def link() -> Iterator[Link]:
    """A listening "daemon" session and a connected peer on a free 127.0.0.1 port."""
    endpoint = loopback_endpoint()
    daemon = open_session(ZenohConfig(listen=(endpoint,)))
    peer = open_session(ZenohConfig(connect=(endpoint,)))
    yield Link(endpoint, daemon, peer)
    peer.close()
    daemon.close()


def wait_until(cond: Callable[[], object], what: str, timeout_s: float = 10.0) -> None:
    """Poll until true; a generous deadline that fails the test (not a timing assertion)."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


@dataclass
class Child:
    """A child process whose output lines are collected, each with its monotonic arrival time."""

    proc: subprocess.Popen[str]
    lines: list[tuple[float, str]] = field(default_factory=list)

    def text(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def wait_for(self, pattern: str, timeout_s: float = 30.0) -> re.Match[str]:
        found: list[re.Match[str]] = []

        def seen() -> bool:
            found.extend(m for _, line in self.lines if (m := re.search(pattern, line)))
            return bool(found) or self.proc.poll() is not None

        wait_until(seen, f"{pattern!r} from {self.proc.args}", timeout_s)
        if not found:
            pytest.fail(f"{self.proc.args} exited {self.proc.returncode} before {pattern!r}:\n{self.text()}")
        return found[0]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


def start_child(*args: str) -> Child:
    """``python <args>`` with stdout and stderr merged and read by a thread."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    child = Child(proc)

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            child.lines.append((time.monotonic(), line.rstrip("\n")))

    threading.Thread(target=read, daemon=True).start()
    return child


def start_web_dashboard(endpoint: str, *extra: str) -> tuple[Child, str]:
    """``exo-dashboard --web`` on a free port; returns the child and the page's URL."""
    child = start_child(
        "-m", "exo_daemon.dashboard", "--web", "--listen", "127.0.0.1:0", "--connect", endpoint, *extra
    )
    url = child.wait_for(r"serving (http://\S+/)").group(1)
    return child, url


@pytest.fixture(scope="session")
def chromium() -> str:
    """Debian's Chromium and the Playwright package; a missing one skips locally and fails in CI."""
    missing = []
    if shutil.which(CHROMIUM) is None:
        missing.append(f"{CHROMIUM} (Debian package chromium; scripts/setup.sh installs it)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright Python package (pyproject's dev extra)")
    if missing:
        msg = "the browser test needs " + " and ".join(missing)
        if IN_CI:
            pytest.fail(msg)
        pytest.skip(msg)
    return CHROMIUM
