"""Two real Zenoh sessions on loopback for the whole package (multicast scouting off, docs/method.md §9):
``daemon`` listens on a free 127.0.0.1 port, ``peer`` connects to it. Tests use distinct key prefixes."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest
import zenoh

from exo_daemon.config import ZenohConfig
from exo_daemon.zenoh_link.session import loopback_endpoint, open_session


@dataclass
class Link:
    endpoint: str
    daemon: zenoh.Session
    peer: zenoh.Session


@pytest.fixture(scope="session")
def link() -> Iterator[Link]:
    endpoint = loopback_endpoint()
    daemon = open_session(ZenohConfig(listen=(endpoint,)))
    peer = open_session(ZenohConfig(connect=(endpoint,)))
    yield Link(endpoint, daemon, peer)
    peer.close()
    daemon.close()


WaitUntil = Callable[..., None]


def _wait_until(cond: Callable[[], bool], what: str = "condition", timeout_s: float = 10.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture
def wait_until() -> WaitUntil:
    """Poll a condition until true, failing the test after a generous deadline (not a timing assertion)."""
    return _wait_until
