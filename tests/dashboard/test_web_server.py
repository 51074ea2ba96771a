"""``exo-dashboard --web`` as a process: the page and its files come from the server itself (no CDN),
the WebSocket pushes at most 10 updates a second, and a page from another site cannot open it."""

from __future__ import annotations

import json
import re
import threading
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from exo_daemon.config import PAPER_TERRAINS
from exo_daemon.dashboard.web import STATIC
from exo_daemon.zenoh_link.publisher import ZenohOutputs

from .conftest import Link, start_web_dashboard

PREFIX = "web/server"


@pytest.fixture(scope="module")
def publisher(link: Link) -> Iterator[ZenohOutputs]:
    """A fake daemon publishing mode, probs and predictions at 33 Hz."""
    out = ZenohOutputs(link.daemon, PREFIX, PAPER_TERRAINS, ("s0", "s1"))
    stop = threading.Event()

    def loop() -> None:
        tick = 0
        while not stop.is_set():
            out.publish_mode(tick // 33 % 7, 0.9, tick=tick, t_ns=time.monotonic_ns())
            out.publish_probs(np.full(7, 1 / 7), tick=tick, t_ns=0)
            out.publish_predictions([[0.5, 0.5]], [0.4, 0.6], tick=tick, t_ns=0)
            tick += 1
            stop.wait(1 / 33)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    yield out
    stop.set()
    thread.join()
    out.close()


@pytest.fixture(scope="module")
def server(link: Link, publisher: ZenohOutputs) -> Iterator[str]:
    child, url = start_web_dashboard(link.endpoint, "--prefix", PREFIX)
    yield url
    child.stop()


def _get(url: str) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("content-type", ""), r.read()


def test_the_page_and_every_file_it_loads_come_from_the_server(server: str) -> None:
    status, ctype, body = _get(server)
    assert status == 200 and ctype.startswith("text/html")
    page = body.decode()
    refs = re.findall(r'(?:src|href)="([^"]+)"', page)
    assert refs and all(r.startswith("/static/") or r.startswith("data:") for r in refs), refs
    for ref in refs:
        if ref.startswith("/static/"):
            assert _get(server.rstrip("/") + ref)[0] == 200, ref
    assert "http://" not in (STATIC / "dashboard.js").read_text() + page  # no CDN, no other host
    vendored = json.loads((STATIC / "vendor/uplot/uplot.json").read_text())
    assert vendored["version"] == "1.6.32" and (STATIC / "vendor/uplot/LICENSE").read_text().startswith(
        "The MIT License"
    )
    snap = json.loads(_get(server + "api/snapshot")[2])
    assert snap["prefix"] == PREFIX and snap["terrains"] == list(PAPER_TERRAINS)


def test_websocket_pushes_at_most_10_updates_a_second(server: str) -> None:
    ws_url = server.replace("http://", "ws://") + "ws"
    with connect(ws_url, open_timeout=10) as ws:
        first = json.loads(ws.recv(timeout=5))
        assert first["type"] == "update"
        ws.send(json.dumps({"type": "signal", "index": 1}))
        t0, n, last = time.monotonic(), 0, first
        while time.monotonic() - t0 < 3.0:
            last = json.loads(ws.recv(timeout=5))
            n += 1
        rate = n / (time.monotonic() - t0)
    assert 7.0 <= rate <= 10.5, rate  # the daemon publishes 33 a second; the browser gets 10
    assert last["pred"]["signal"] == 1 and last["pred"]["actual"][-1] == pytest.approx(0.6)
    assert last["alive"] is True and last["mode"]["confidence"] == pytest.approx(0.9)


def test_a_page_from_another_site_cannot_open_the_websocket(server: str) -> None:
    ws_url = server.replace("http://", "ws://") + "ws"
    with pytest.raises(InvalidStatus), connect(ws_url, origin="http://elsewhere.example", open_timeout=10):  # type: ignore[arg-type]
        pass


def test_gitignore_covers_the_browser_test_artifacts() -> None:
    lines = (Path(__file__).resolve().parents[2] / ".gitignore").read_text().splitlines()
    assert "/test-artifacts/" in lines
