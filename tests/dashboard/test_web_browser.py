"""The web dashboard in a real browser (Debian's headless Chromium driven by Playwright, no browser
download) against a running demo: simulated sensor nodes → the daemon's 33 Hz loop → Zenoh → the
dashboard process → WebSocket → the page.

Checks that the mode on the page follows the simulated terrain, that a label button press reaches the
daemon as a selection, that killing the daemon turns the liveliness indicator off within 1 s, that the
page gets at most about 10 updates a second, and that the dashboard process stays under 30 % of one
core while the daemon publishes at 33 Hz. Saves screenshots and the measurements as test artefacts
(the test's tmp dir, copied to test-artifacts/).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from exo_daemon.config import ZenohConfig
from exo_daemon.daemon.demo import DEMO_SEGMENT_S
from exo_daemon.zenoh_link import protocol as P
from exo_daemon.zenoh_link.session import loopback_endpoint, open_session

from .conftest import ARTIFACTS, CHROMIUM_ARGS, Child, start_child, start_web_dashboard, wait_until

WATCH_S = 3.25 * DEMO_SEGMENT_S  # the demo walks each terrain DEMO_SEGMENT_S: at least 3 shown
CPU_WINDOW_S = max(20.0, WATCH_S + 5.0)
DEMO_S = round(1.5 * (CPU_WINDOW_S + 25.0))  # every check in the demo's labelled first two thirds
CPU_LIMIT = 0.30  # of one core
TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/<pid>/stat, fields 14 and 15)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S


class DaemonWatch:
    """The test's own Zenoh subscriber: the modes the daemon published (index, first seen) and the
    Zenoh selections its status says it received."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(ZenohConfig(connect=(endpoint,)))
        self.labels_zenoh = -1
        self.modes: list[tuple[int, float]] = []
        keys = P.Keys("exo")
        self._subs = [
            self.session.declare_subscriber(keys.status, self._on_status),
            self.session.declare_subscriber(keys.mode, self._on_mode),
        ]

    def _on_status(self, sample: zenoh.Sample) -> None:
        learning = P.decode_json(sample.payload.to_bytes()).get("learning") or {}
        self.labels_zenoh = int(learning.get("labels_zenoh", -1))

    def _on_mode(self, sample: zenoh.Sample) -> None:
        terrain = P.decode_mode(sample.payload.to_bytes()).terrain
        if not self.modes or self.modes[-1][0] != terrain:
            self.modes.append((terrain, time.monotonic()))

    def held(self, since: float, until: float, min_s: float = 0.5) -> list[int]:
        """The modes published in [since, until] that held at least ``min_s``."""
        out = []
        for (terrain, t), nxt in zip(self.modes, [*self.modes[1:], (None, until)], strict=True):
            if t >= since and nxt[1] <= until and nxt[1] - t >= min_s and terrain != P.NO_TERRAIN:
                out.append(terrain)
        return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@pytest.fixture
def demo() -> Iterator[tuple[Child, str]]:
    endpoint = loopback_endpoint()
    child = start_child(
        "-c",
        "from exo_daemon.cli import main; raise SystemExit(main())",
        "demo",
        "--seconds",
        str(DEMO_S),
        "--warmup-seconds",
        "0",
        "--listen",
        endpoint,
    )
    yield child, endpoint
    child.stop()


def _truths(demo: Child, since: float) -> list[str]:
    """The simulated terrain the demo printed (every 2 s) after ``since``, consecutive repeats dropped."""
    out: list[str] = []
    for t, line in demo.lines:
        if t >= since and " truth " in line:
            name = line.split(" truth ", 1)[1].split()[0]
            if not out or out[-1] != name:
                out.append(name)
    return out


@pytest.mark.long
def test_dashboard_in_chromium_against_a_running_demo(
    chromium: str, demo: tuple[Child, str], tmp_path: Path
) -> None:
    from playwright.sync_api import sync_playwright

    demo_child, endpoint = demo
    printed = demo_child.wait_for(r"Zenoh: the daemon listens on (\S+) ").group(1)
    assert printed == endpoint
    demo_child.wait_for(r"exo-dashboard --web --connect " + endpoint)
    web, url = start_web_dashboard(endpoint)
    watch = DaemonWatch(endpoint)
    record: dict[str, Any] = {"demo": f"exo-daemon demo --seconds {DEMO_S} --warmup-seconds 0"}
    ARTIFACTS.mkdir(exist_ok=True)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"),  # a fresh profile every run
                executable_path=chromium,
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": 1280, "height": 1100},
            )
            page = browser.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function(
                "() => document.getElementById('alive').dataset.state === 'alive'", timeout=60_000
            )

            # CPU of the dashboard process over CPU_WINDOW_S while the daemon publishes at 33 Hz and
            # the page is connected; the checks below run inside that window.
            cpu0, wall0 = _cpu_s(web.proc.pid), time.monotonic()
            updates0 = page.evaluate("() => window.exoDashboard.updates")

            # 1. The page's mode follows the simulated terrain (DEMO_SEGMENT_S per terrain; while
            # labelled, the mode is the user's selection, which is the terrain walked).
            seen: list[str] = []
            t_watch = time.monotonic()
            while time.monotonic() - t_watch < WATCH_S:
                terrain = page.get_attribute("#mode", "data-terrain") or ""
                if terrain and (not seen or seen[-1] != terrain):
                    seen.append(terrain)
                time.sleep(0.1)
            truths = _truths(demo_child, t_watch)
            names = page.evaluate("() => window.exoDashboard.terrains")
            published = [names[i] for i in watch.held(t_watch, time.monotonic())]
            record |= {"page_modes": seen, "demo_truths": truths, "published_modes": published}
            assert len(set(seen)) >= 3, record
            assert set(truths[1:-1]) <= set(seen), record  # every terrain walked was shown
            assert set(published) <= set(seen), record  # and every mode the daemon held 0.5 s

            # 2. A label button press arrives at the daemon as a selection.
            wait_until(lambda: watch.labels_zenoh >= 0, "a status from the daemon")
            before = watch.labels_zenoh
            page.click("#labels button[data-terrain='turn']")
            page.wait_for_function(
                "() => document.getElementById('label-answer').dataset.ok === 'true'", timeout=5_000
            )
            answer = page.text_content("#label-answer") or ""
            assert "accepted by the daemon" in answer, answer
            wait_until(lambda: watch.labels_zenoh > before, "the daemon counting a Zenoh selection")
            record["label"] = {"answer": answer, "labels_zenoh_before": before, "after": watch.labels_zenoh}

            # 3. At most about 10 updates a second reach the browser.
            time.sleep(max(0.0, CPU_WINDOW_S - (time.monotonic() - wall0)))
            wall = time.monotonic() - wall0
            cpu = (_cpu_s(web.proc.pid) - cpu0) / wall
            rate = (page.evaluate("() => window.exoDashboard.updates") - updates0) / wall
            record |= {"dashboard_cpu_of_one_core": round(cpu, 4), "window_s": round(wall, 1)}
            record["updates_per_s"] = round(rate, 2)
            page.wait_for_timeout(300)
            page.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)
            shutil.copy(tmp_path / "dashboard.png", ARTIFACTS / "dashboard.png")
            assert 5.0 <= rate <= 10.5, rate
            assert cpu <= CPU_LIMIT, f"the dashboard used {cpu:.1%} of a core at 33 Hz"

            # 4. Killing the daemon turns the liveliness indicator off within 1 s.
            demo_child.proc.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            page.wait_for_function(
                "() => document.getElementById('alive').dataset.state === 'lost'", timeout=3_000, polling=20
            )
            record["liveliness_off_after_kill_s"] = round(time.monotonic() - t_kill, 3)
            page.screenshot(path=str(tmp_path / "dashboard-daemon-lost.png"), full_page=True)
            shutil.copy(tmp_path / "dashboard-daemon-lost.png", ARTIFACTS / "dashboard-daemon-lost.png")
            assert record["liveliness_off_after_kill_s"] <= 1.0, record
            assert not errors, errors
            browser.close()
    finally:
        (ARTIFACTS / "dashboard-browser-test.json").write_text(json.dumps(record, indent=2) + "\n")
        watch.close()
        web.stop()
    print(json.dumps(record))
