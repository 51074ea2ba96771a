"""The session recorder: a recorded demo read back, a killed writer, rotation, quota and a full queue."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader

from exo_daemon.bench import synthetic_stream
from exo_daemon.config import ConfigError, config_from_dict, default_config
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.run import LockstepIngest
from exo_daemon.daemon.service import Daemon
from exo_daemon.recording import schemas as S
from exo_daemon.recording.reader import read_session
from exo_daemon.recording.recorder import SessionRecorder, record_daemon

ROOT = Path(__file__).resolve().parents[2]
PER_TICK = (S.SAMPLES, S.GVF, S.PROBS, S.MODE, S.FAULTS, S.SELECTION, S.TIMING)


def _lockstep_daemon(n: int, **recording: object) -> tuple[Daemon, LockstepIngest]:
    base = config_from_dict({"recording": recording}) if recording else default_config()
    sets, _ = synthetic_stream(base, n)
    ingest = LockstepIngest(iter(sets))
    return Daemon(base, ingest, None, VirtualClock()), ingest


def test_a_recorded_demo_reads_back_with_every_channel_every_tick_and_no_drop(
    demo_recording: tuple[dict[str, Any], Path],
) -> None:
    summary, path = demo_recording
    assert summary["recording"]["dropped"] == 0 and summary["recording"]["ticks"] == summary["ticks"]
    session = read_session(path)
    assert not session.truncated
    n = summary["ticks"]
    for topic in PER_TICK:  # every tick on every per-tick channel, in order
        assert [r["tick"] for r in session.topic(topic)] == list(range(n)), topic
    assert session.topic(S.STATUS)[-1]["dropped"] == 0
    assert sum(r["frames"] for r in session.topic(S.TIMING)) == len(session.frames) > 10 * n
    modes = [r["terrain"] for r in session.topic(S.MODE)]
    assert set(modes) <= set(default_config().terrains)
    assert (
        session.metadata["init"] == "packaged:paper_synthetic"
        and session.metadata["start"] == "initial_model"
    )
    with path.open("rb") as f:  # a finished file: mcap's own seeking reader and its summary agree
        reader = make_reader(f)
        stats = reader.get_summary().statistics
        by_topic = {
            c.topic: stats.channel_message_counts[c.id] for c in reader.get_summary().channels.values()
        }
        assert set(by_topic) == set(S.SCHEMAS)
        assert all(by_topic[t] == n for t in (S.FRAMES, *PER_TICK))  # the frames: one message a tick
        schemas = reader.get_summary().schemas.values()
        assert {s.encoding for s in schemas} == {"jsonschema"}
        assert all(json.loads(s.data)["type"] == "object" for s in schemas)


def test_a_killed_recorder_leaves_a_file_readable_up_to_its_last_chunk(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, str(Path(__file__).with_name("lockstep_child.py")), str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert child.stdout is not None
        for line in child.stdout:  # the writer has written this many ticks
            if int(line) >= 400:
                break
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    (path,) = tmp_path.glob("*.mcap")
    with path.open("rb") as f, pytest.raises(McapError):  # no footer: the seeking reader gives up
        list(make_reader(f).iter_messages())
    session = read_session(path)
    assert session.truncated
    timing = [r["tick"] for r in session.topic(S.TIMING)]
    assert len(timing) >= 300 and timing == list(range(len(timing)))  # every completed tick, in order
    for topic in (S.SAMPLES, S.MODE, S.FAULTS):  # written before the tick's timing record
        assert [r["tick"] for r in session.topic(topic)][: len(timing)] == timing


def test_files_rotate_by_size_and_the_oldest_go_above_the_quota(tmp_path: Path) -> None:
    daemon, ingest = _lockstep_daemon(600, rotate_mb=0.02, quota_mb=0.05)
    recorder = record_daemon(daemon, ingest, tmp_path)
    for k in range(600):
        daemon.tick(k, k / 33.0)
    daemon.close()
    left = sorted(tmp_path.glob("*.mcap"))
    assert len(recorder.files) >= 5  # rotated
    assert 2 <= len(left) < len(recorder.files) and left == sorted(recorder.files)[-len(left) :]
    assert sum(p.stat().st_size for p in left[:-1]) <= 0.05e6  # the quota held at each rotation
    ticks = []
    for p in left:  # every kept part is a finished, readable file
        s = read_session(p)
        assert not s.truncated and s.metadata["part"] == str(int(p.stem[-3:]))
        ticks += [r["tick"] for r in s.topic(S.TIMING)]
    assert ticks == list(range(ticks[0], 600)) and recorder.dropped == 0


def test_a_full_queue_drops_ticks_counts_them_and_never_blocks(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    daemon, ingest = _lockstep_daemon(8, queue_size=1)
    recorder = record_daemon(daemon, ingest, tmp_path)
    started, release = threading.Event(), threading.Event()
    write = recorder._write

    def slow_write(item: object) -> None:
        started.set()
        release.wait(10)
        write(item)  # type: ignore[arg-type]

    recorder._write = slow_write  # type: ignore[method-assign]
    with caplog.at_level(logging.WARNING):
        daemon.tick(0, 0.0)
        assert started.wait(10)  # the writer holds tick 0
        for k in range(1, 6):  # tick 1 fills the one slot; 2..5 are dropped
            daemon.tick(k, k / 33.0)
    assert recorder.dropped == 4 and daemon.status()["recording"]["dropped"] == 4
    assert sum("dropped" in r.message for r in caplog.records) == 1  # rate-limited
    release.set()
    daemon.close()
    s = read_session(recorder.files[0])
    assert [r["tick"] for r in s.topic(S.TIMING)] == [0, 1]


def test_recording_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"recording\.quota_mb"):
        config_from_dict({"recording": {"rotate_mb": 100, "quota_mb": 10}})
    with pytest.raises(ConfigError, match=r"recording\.queue_size"):
        config_from_dict({"recording": {"queue_size": 0}})
    with pytest.raises(ConfigError, match=r"recording\.rotate_s"):
        config_from_dict({"recording": {"rotate_s": "soon"}})


def test_a_recorder_makes_its_directory_and_names_its_files(tmp_path: Path) -> None:
    recorder = SessionRecorder(default_config(), tmp_path / "new" / "dir", {"k": "v"})
    recorder.close()
    (path,) = (tmp_path / "new" / "dir").glob("session-*-000.mcap")
    assert read_session(path).metadata["k"] == "v"


def test_a_writer_that_fails_stops_recording_and_the_loop_goes_on(tmp_path: Path) -> None:
    daemon, ingest = _lockstep_daemon(20)
    recorder = record_daemon(daemon, ingest, tmp_path)

    def full_disk(item: object) -> None:
        raise OSError(28, "No space left on device")

    recorder._write = full_disk  # type: ignore[method-assign]
    daemon.tick(0, 0.0)
    recorder._thread.join(timeout=10)  # the writer gave up on its first tick
    assert "No space left" in daemon.status()["recording"]["error"]
    for k in range(1, 20):
        daemon.tick(k, k / 33.0)
    assert daemon.counters.ticks == 20 and recorder.dropped == 19
    daemon.close()  # returns: nothing waits for the stopped writer
