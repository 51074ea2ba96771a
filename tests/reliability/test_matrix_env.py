"""Fault matrix, environment side: Zenoh peer/router gone, full disk, corrupted checkpoints, bad config,
and an overrunning tick. Real Zenoh sessions on loopback (multicast scouting off), the real checkpoint
store, the real CLI.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest
import zenoh

from exo_daemon import cli
from exo_daemon.canbus.dbc import load_database
from exo_daemon.config import Config, ZenohConfig
from exo_daemon.daemon import checkpoint
from exo_daemon.daemon.checkpoint import CheckpointStore
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.service import Daemon
from exo_daemon.decision import Decision
from exo_daemon.sample_set import SampleSet
from exo_daemon.zenoh_link.publisher import ZenohOutputs
from exo_daemon.zenoh_link.session import loopback_endpoint, open_session

from .conftest import Record
from .harness import (
    RATE,
    SimIngest,
    matrix_config,
    react,
    recovery_ticks,
    run_daemon,
    sim_frames,
)

CONFIG = matrix_config()


def wait_until(cond: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    """Poll until ``cond``; a generous deadline turns a hang into a failure (not a timing assertion)."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.01)


def run_in_thread(daemon: Daemon, n: int, timeout_s: float = 60.0) -> list[Decision]:
    """Run ``n`` ticks on a worker thread; a loop that stalls or raises fails the test."""
    out: list[Decision] = []
    errors: list[BaseException] = []

    def work() -> None:
        try:
            out.extend(run_daemon(daemon.config, n_ticks=n, daemon=daemon).decisions)
        except BaseException as err:  # reported below
            errors.append(err)

    worker = threading.Thread(target=work, daemon=True)
    worker.start()
    worker.join(timeout_s)
    assert not worker.is_alive(), "the loop stalled"
    assert not errors, errors
    return out


class _Subscriber:
    def __init__(self, session: zenoh.Session, prefix: str) -> None:
        self.count = 0
        self._sub = session.declare_subscriber(f"{prefix}/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        self.count += 1


def _outputs(session: zenoh.Session, config: Config, prefix: str) -> ZenohOutputs:
    return ZenohOutputs(session, prefix, config.terrains, config.montage.names)


@pytest.fixture
def endpoint() -> Iterator[str]:
    yield loopback_endpoint()


@pytest.mark.parametrize("who", ["peer", "router"])
def test_zenoh_peer_or_router_gone_never_stalls_the_loop(who: str, endpoint: str, matrix_row: Record) -> None:
    prefix = f"rel/{who}"
    if who == "peer":  # the daemon listens; the dashboard peer connects, then goes away
        daemon_session = open_session(ZenohConfig(listen=(endpoint,)))
        other = open_session(ZenohConfig(connect=(endpoint,)))
        watcher = other
    else:  # a router in the middle: daemon and dashboard are its clients; the router goes away
        other = open_session(ZenohConfig(mode="router", listen=(endpoint,)))
        daemon_session = open_session(ZenohConfig(mode="client", connect=(endpoint,)))
        watcher = open_session(ZenohConfig(mode="client", connect=(endpoint,)))
    sub = _Subscriber(watcher, prefix)
    outputs = _outputs(daemon_session, CONFIG, prefix)
    try:
        wait_until(outputs.mode_matched, "the subscriber to match the mode publisher")
        daemon = run_daemon(CONFIG, n_ticks=40, outputs=outputs).daemon
        wait_until(lambda: sub.count > 0, "samples at the subscriber")
        before = outputs.stats()["published"]
        other.close()
        if watcher is not other:
            watcher.close()
        after_gone = run_in_thread(daemon, 100)
        stats = outputs.stats()
    finally:
        outputs.close()
        daemon_session.close()
    c = daemon.counters
    matrix_row(
        order=20 if who == "peer" else 21,
        fault=f"Zenoh {who} gone",
        injection=f"{who} session closed mid-run",
        expected="no stall, no raise, no safe mode (publishing is non-blocking, DROP)",
        observed=sorted({f for d in after_gone for f in d.faults}),
        loop=f"{c.ticks}/140 ticks, {c.tick_errors} errors; {stats['published'] - before} puts after",
    )
    assert len(after_gone) == 100 and c.ticks == 140 and c.tick_errors == 0
    assert not any(d.safe for d in after_gone)
    assert stats["published"] > before  # it kept publishing into the void


def _wait_writer(daemon: Daemon, done: int) -> None:
    w = daemon.writer
    assert w is not None
    wait_until(lambda: w.saved + w.failed >= done, "the checkpoint writer")


def test_full_disk_at_checkpoint_time_keeps_the_previous_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, matrix_row: Record
) -> None:
    store = CheckpointStore(tmp_path / "state", keep=2)
    run = run_daemon(CONFIG, n_ticks=40, store=store)  # interval 1 s: one checkpoint at tick 33
    daemon = run.daemon
    _wait_writer(daemon, 1)
    saved_before = store.checkpoints()

    def enospc(fd: int, data: bytes) -> None:
        os.write(fd, data[: len(data) // 3])
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(checkpoint, "_write_all", enospc)
    full = run_daemon(CONFIG, n_ticks=40, daemon=daemon).decisions  # checkpoint due at tick 66
    _wait_writer(daemon, 2)
    status = daemon.status()["checkpoint"]
    kept = store.checkpoints()
    loadable = store.load_latest(daemon.checkpoint_meta()["config_digest"]).status
    monkeypatch.undo()
    run_daemon(CONFIG, n_ticks=40, daemon=daemon)  # space is back: the next one is written
    _wait_writer(daemon, 3)
    assert daemon.writer is not None
    c = daemon.counters
    matrix_row(
        order=30,
        fault="full disk at checkpoint time",
        injection="ENOSPC half-way through the checkpoint write",
        expected="counted, previous checkpoint kept, no safe mode; saved again once space is back",
        observed=sorted({f for d in full for f in d.faults}),
        loop=f"{c.ticks}/120 ticks, {c.tick_errors} errors; failed {status['failed']}, "
        f"saved {daemon.writer.saved}",
    )
    assert status["failed"] == 1 and "ENOSPC" in status["last_error"]
    assert kept == saved_before and loadable == "restored"
    assert not any(d.safe for d in full) and c.ticks == 120 and c.tick_errors == 0
    assert daemon.writer.saved == 2 and len(store.checkpoints()) == 2


def _corrupt(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _trained_store(config: Config, directory: Path) -> CheckpointStore:
    store = CheckpointStore(directory, keep=2)
    run = run_daemon(config, n_ticks=40, labels="always", store=store)
    run.daemon.close()  # the final checkpoint: two files now
    assert len(store.checkpoints()) == 2
    return store


def test_one_corrupted_checkpoint_falls_back_to_the_previous(tmp_path: Path, matrix_row: Record) -> None:
    store = _trained_store(CONFIG, tmp_path)
    _corrupt(store.checkpoints()[0])
    run = run_daemon(CONFIG, n_ticks=40, store=store)
    d = run.daemon
    matrix_row(
        order=31,
        fault="corrupted checkpoint (newest)",
        injection="one byte flipped in the newest file, then a new Daemon starts",
        expected="fall back to the previous checkpoint, no fault",
        observed=sorted({f for x in run.decisions for f in x.faults}),
        loop=f"{d.counters.ticks}/40 ticks; restore: {d.restore_status}",
    )
    assert d.restore_status == "fell_back_to_previous" and not d.restore_failed
    assert "hash mismatch" in d.restore_reasons[0] or "unreadable" in d.restore_reasons[0]
    assert not any(x.faults for x in run.decisions)


def _withhold_labels(frames: Iterator[list[can.Message]], ticks: int) -> Iterator[list[can.Message]]:
    """The user's selections are not sent for the first ``ticks`` ticks."""
    mode_id = load_database("").get_message_by_name("MODE_SELECT").frame_id
    for k, fs in enumerate(frames):
        yield [m for m in fs if m.arbitration_id != mode_id] if k < ticks else fs


def test_all_checkpoints_corrupted_is_restore_failed_until_retrained(
    tmp_path: Path, matrix_row: Record
) -> None:
    config = matrix_config(safety={"min_learner_updates": 20})
    store = _trained_store(config, tmp_path)
    for p in store.checkpoints():
        _corrupt(p)
    quiet = 10  # no selections at first: only the safe mode may be published
    ingest = SimIngest(config, _withhold_labels(sim_frames(config, labels="always"), quiet))
    daemon = Daemon(config, ingest, None, VirtualClock(), store=store)
    daemon.start()
    decisions: list[Decision] = []
    updates: list[int] = []

    def on_tick(k: int, t: float, d: Decision) -> None:
        decisions.append(d)
        updates.append(daemon.pipeline.learner_updates())

    n = 200
    daemon.run(n_ticks=n, on_tick=on_tick)
    retrained = next(k for k, u in enumerate(updates) if u >= 20) + 1  # the first tick that sees 20
    code = "CHECKPOINT_RESTORE_FAILED"
    r = react(decisions, code, 0, retrained)
    clear = retrained + (r.ticks_to_recover or 0)
    rec = recovery_ticks(config)
    band = (rec - 2, rec + 3)
    matrix_row(
        order=32,
        fault="corrupted checkpoints (all)",
        injection="one byte flipped in every file, then a new Daemon starts",
        expected=f"fresh start; policy blocked by `{code}` until retrained (20 updates): safe mode, "
        "or the user's own selection",
        observed=list(r.codes),
        to_safe=r.ticks_to_safe,
        safe_bound=0,
        to_recover=r.ticks_to_recover,
        recover_bound=band,
        loop=f"{daemon.counters.ticks}/{n} ticks, {daemon.counters.tick_errors} errors; "
        f"restore: {daemon.restore_status}",
    )
    assert daemon.restore_status == "fresh_start" and daemon.restore_failed
    assert r.ticks_to_safe == 0 and all(d.safe and code in d.faults for d in decisions[:quiet])
    assert all(code in d.faults and d.source != "policy" for d in decisions[:retrained])
    assert any(d.source == "manual" for d in decisions[quiet:retrained])  # the user still drives it
    assert r.ticks_to_recover is not None and band[0] <= r.ticks_to_recover <= band[1]
    assert not any(d.faults for d in decisions[clear:])
    assert daemon.counters.ticks == n and daemon.counters.tick_errors == 0


BAD_CONFIGS = [
    ("safety:\n  recovery_s: -1\n", "safety.recovery_s"),
    ("loop:\n  rate_hz: fast\n", "loop.rate_hz"),
    ("safety:\n  disabled: [NOT_A_CODE]\n", "safety.disabled[0]"),
]


def test_bad_config_exits_2_naming_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], matrix_row: Record
) -> None:
    seen: list[str] = []
    ok = True
    for i, (text, key) in enumerate(BAD_CONFIGS):
        path = tmp_path / f"bad{i}.yaml"
        path.write_text(text, encoding="utf-8")
        for argv in (["check-config", str(path)], ["run", "--config", str(path)]):
            code = cli.main(argv)
            err = capsys.readouterr().err
            ok = ok and code == 2 and key in err
            seen.append(f"{argv[0]} → {code}")
    matrix_row(
        order=40,
        fault="bad config",
        injection=f"{len(BAD_CONFIGS)} invalid files (range, type, unknown fault code)",
        expected="`check-config` and `run` exit 2, the key path named",
        observed=sorted(set(seen)),
        loop="not started",
    )
    assert ok, seen


class _OverrunIngest(SimIngest):
    """Makes ticks ``start .. end − 1`` take 1.5 periods of (virtual) time."""

    def __init__(self, config: Config, clock: VirtualClock, start: int, end: int) -> None:
        super().__init__(config, sim_frames(config))
        self.clock, self.start, self.end, self.k = clock, start, end, 0

    def snapshot(self, t: float | None = None) -> SampleSet:
        s = super().snapshot(t)
        if self.start <= self.k < self.end:
            self.clock.advance(1.5 / RATE)
        self.k += 1
        return s


def test_overrunning_ticks_give_deadline_misses_then_recover(matrix_row: Record) -> None:
    clock = VirtualClock()
    start, ticks = 40, 10
    ingest = _OverrunIngest(CONFIG, clock, start, start + ticks)
    daemon = Daemon(CONFIG, ingest, None, clock)
    daemon.start()
    n = 140
    decisions: list[Decision] = []
    daemon.run(n_ticks=n, on_tick=lambda k, t, d: decisions.append(d))
    r = react(decisions, "DEADLINE_MISSES", start, start + ticks)
    bound = CONFIG.safety.max_deadline_misses
    rec = recovery_ticks(CONFIG)
    band = (rec - 2, rec + 3)
    matrix_row(
        order=50,
        fault="tick overrun (deadline misses)",
        injection=f"{ticks} ticks of 1.5 periods each",
        expected=f"safe mode, `DEADLINE_MISSES` after {bound} misses in a row",
        observed=list(r.codes),
        to_safe=r.ticks_to_safe,
        safe_bound=bound,
        to_recover=r.ticks_to_recover,
        recover_bound=band,
        loop=f"{daemon.counters.ticks}/{n} ticks, {daemon.counters.tick_errors} errors",
    )
    assert r.ticks_to_safe is not None and r.ticks_to_safe <= bound and r.safe_throughout
    assert r.ticks_to_recover is not None and band[0] <= r.ticks_to_recover <= band[1]
    assert daemon.counters.ticks == n and daemon.counters.tick_errors == 0
