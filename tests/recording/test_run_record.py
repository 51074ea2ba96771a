"""``exo-daemon run`` with ``recording.enabled``: the service records until SIGTERM and finishes its file."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml
from mcap.reader import make_reader

from exo_daemon.recording import schemas as S
from exo_daemon.recording.reader import read_session


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_the_service_records_its_session_and_finishes_the_file_on_sigterm(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    cfg = {
        "policy": {"init": ""},
        "checkpoint": {"directory": str(tmp_path / "state")},
        "recording": {"enabled": True, "directory": str(rec)},
        "can": {"interface": "virtual", "channel": f"exo-run-record-{time.monotonic_ns()}"},
        "zenoh": {"listen": [f"tcp/127.0.0.1:{_free_port()}"], "multicast_scouting": False},
    }
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    config.chmod(0o644)
    proc = subprocess.Popen(
        [sys.executable, "-m", "exo_daemon.cli", "run", "--config", str(config)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not list(rec.glob("*.mcap")) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        time.sleep(3.0)  # about a hundred ticks of a bus with no node on it
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, out
    (path,) = rec.glob("*.mcap")
    with path.open("rb") as f:  # finished: footer and summary
        assert make_reader(f).get_summary() is not None
    session = read_session(path)
    modes = session.topic(S.MODE)
    assert len(modes) > 30 and not session.truncated
    assert {m["source"] for m in modes} == {"safe"}  # no node sends: the safe mode, recorded as such
    assert session.metadata["start"] == "fresh_start"
