"""No crash loop from a bad checkpoint: every malformed file is refused with a named reason, the daemon
falls back to the previous good checkpoint, then starts without one, and still sends READY=1.

Under ``Restart=on-failure`` a checkpoint that makes start-up raise would restart the daemon into the same
file until systemd gives up (``StartLimitBurst=``); these tests write each kind of bad file with a valid
content hash, so only the loader's own meta checks can refuse it.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from safetensors.numpy import save as st_save

from exo_daemon.config import Config, config_from_dict
from exo_daemon.daemon.checkpoint import FORMAT_VERSION, CheckpointStore, content_hash
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.sdnotify import Notifier
from exo_daemon.daemon.service import Daemon, model_digest
from exo_daemon.sample_set import SampleSet

SMALL = {
    "skc": {"prototypes": 200, "active": [20, 10, 5]},
    "policy": {"encoder": [16, 8], "head": [8], "members": 1},  # one net: the counts below are its own
    "learner": {"buffer_capacity": 48, "batch_recent": 4, "batch_replay": 4, "calibration_samples": 32},
    "checkpoint": {"interval_s": 1000.0},
}


class _Ingest:
    def __init__(self, config: Config) -> None:
        self.n = len(config.montage.signals)
        self.lo = np.array([s.min for s in config.montage.signals])

    def snapshot(self, t: float | None = None) -> SampleSet:
        return SampleSet.from_values(t or 0.0, self.lo.copy())

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def config() -> Config:
    return config_from_dict(SMALL)


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = str(tmp_path / "notify")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(5.0)
    yield sock, path
    sock.close()


def _good(config: Config, state: Path, updates: int) -> dict[str, Any]:
    """A real checkpoint written by a daemon after ``updates`` learning steps; returns its meta."""
    d = Daemon(config, _Ingest(config), None, VirtualClock(), store=CheckpointStore(state))
    rng, k = np.random.default_rng(updates), 0
    while d.pipeline.learner_updates() < updates:
        d.pipeline.step(SampleSet.from_values(k / 33.0, rng.random(len(config.montage.signals))), label=k % 3)
        k += 1
    meta = d.checkpoint_meta()
    assert d.writer is not None
    d.writer.save_now(d.pipeline.state_arrays(), meta)
    d.writer.close()
    return meta


def _write_signed(
    path: Path, meta: object, arrays: dict[str, np.ndarray] | None = None, raw: str = ""
) -> None:
    """A checkpoint file whose content hash is valid for whatever meta it carries."""
    arrays = arrays if arrays is not None else {"a": np.zeros(3)}
    meta_json = raw or json.dumps(meta)
    blob = st_save(arrays, metadata={"exo_meta": meta_json, "exo_sha256": content_hash(meta_json, arrays)})
    path.write_bytes(blob)
    path.chmod(0o600)


def _full(config: Config, **over: object) -> dict[str, Any]:
    meta: dict[str, Any] = {
        "config_digest": model_digest(config),
        "montage": config.montage.name,
        "ticks": 5,
        "learner_updates": 5,
        "model_version": 1,
        "format_version": FORMAT_VERSION,
        "created_unix": 1.7e9,
        "seq": 9,
    }
    meta.update(over)
    return {k: v for k, v in meta.items() if v is not None}


BAD: list[tuple[str, str, Any]] = [
    ("bad_meta", "not JSON", "{not json"),
    ("bad_meta", "a JSON array", [1, 2]),
    ("bad_meta", "a JSON string", "meta"),
    ("bad_meta", "a JSON null", None),
    ("missing_keys", "lacks learner_updates", {"learner_updates": None}),
    ("missing_keys", "lacks config_digest", {"config_digest": None}),
    ("wrong_types", "'ticks' is a string", {"ticks": "5"}),
    ("wrong_types", "'learner_updates' is a boolean", {"learner_updates": True}),
    ("wrong_types", "'seq' is a number", {"seq": 1.5}),
    ("wrong_types", "'model_version' is negative", {"model_version": -1}),
    ("wrong_types", "'config_digest' is a integer", {"config_digest": 7}),
    ("format_version", "format version 99", {"format_version": 99}),
    ("wrong_montage", "montage 'hugadb", {"montage": "hugadb_acc_emg"}),
    ("config_digest", "differs from the running", {"config_digest": "f" * 64}),
]


def _bad_file(config: Config, path: Path, kind: Any, arrays: dict[str, np.ndarray] | None = None) -> None:
    if isinstance(kind, str) and kind.startswith("{"):
        _write_signed(path, None, arrays, raw=kind)
    elif isinstance(kind, dict):
        _write_signed(path, _full(config, **kind), arrays)
    else:
        _write_signed(path, kind, arrays)


@pytest.mark.parametrize(("code", "detail", "kind"), BAD, ids=[f"{c}:{d}" for c, d, _ in BAD])
def test_a_malformed_newest_checkpoint_is_refused_by_name_and_the_previous_good_one_restored(
    config: Config, tmp_path: Path, code: str, detail: str, kind: Any
) -> None:
    state = tmp_path / "state"
    _good(config, state, updates=7)
    newest = state / "ckpt-00000002.safetensors"
    arrays = CheckpointStore(state).load_latest(model_digest(config)).arrays
    _bad_file(config, newest, kind, arrays)  # the good arrays: only the meta is wrong
    d = Daemon(config, _Ingest(config), None, VirtualClock(), store=CheckpointStore(state))
    assert d.restore() == "fell_back_to_previous" and not d.restore_failed
    assert d.pipeline.learner_updates() == 7
    assert len(d.restore_reasons) == 1
    reason = d.restore_reasons[0]
    assert reason.startswith(f"ckpt-00000002.safetensors: [{code}] ") and detail in reason, reason


def test_arrays_the_pipeline_refuses_fall_back_to_the_previous_checkpoint(
    config: Config, tmp_path: Path
) -> None:
    state = tmp_path / "state"
    _good(config, state, updates=3)
    _write_signed(state / "ckpt-00000002.safetensors", _full(config), {"skc/prototypes": np.zeros((2, 2))})
    d = Daemon(config, _Ingest(config), None, VirtualClock(), store=CheckpointStore(state))
    assert d.restore() == "fell_back_to_previous"
    assert d.restore_reasons[0].startswith("ckpt-00000002.safetensors: [unusable] ValueError: ")
    assert d.pipeline.learner_updates() == 3


def test_a_daemon_given_only_bad_checkpoints_starts_fresh_sends_ready_and_says_why(
    config: Config, tmp_path: Path, notify: tuple[socket.socket, str], caplog: pytest.LogCaptureFixture
) -> None:
    state = tmp_path / "state"
    state.mkdir()
    for i, (_, _, kind) in enumerate(BAD, start=1):
        _bad_file(config, state / f"ckpt-{i:08d}.safetensors", kind)
    (state / f"ckpt-{len(BAD) + 1:08d}.safetensors").write_bytes(b"\x10" + b"\0" * 7 + b"{}")
    sock, path = notify
    d = Daemon(
        config, _Ingest(config), None, VirtualClock(), store=CheckpointStore(state), notifier=Notifier(path)
    )
    with caplog.at_level("WARNING"):
        d.start()  # must not raise
    assert sock.recv(4096).decode().startswith("READY=1\n")
    assert d.restore_status == "fresh_start" and d.restore_failed
    assert len(d.restore_reasons) == len(BAD) + 1
    assert d.pipeline.learner_updates() == 0
    assert "no usable checkpoint, starting fresh" in caplog.text and "[wrong_montage]" in caplog.text
    decision = d.tick(0, 0.0)
    assert "CHECKPOINT_RESTORE_FAILED" in decision.faults
    assert d.status()["checkpoint"]["restore"] == "fresh_start"


def test_a_daemon_that_never_learned_restores_its_own_checkpoint(config: Config, tmp_path: Path) -> None:
    """No label ever came, so the replay buffer is empty: the GVFs, the normalizer's hold and the
    counters still come back exactly, and the int8 nets are built as at start (no replay row yet)."""
    state = tmp_path / "state"
    first = Daemon(config, _Ingest(config), None, VirtualClock(), store=CheckpointStore(state))
    rng, n = np.random.default_rng(5), len(config.montage.signals)
    samples = [SampleSet.from_values(k / 33.0, rng.random(n)) for k in range(60)]
    for s in samples[:50]:
        first.pipeline.step(s)  # unlabelled: the GVFs learn, the policy does not
    saved = first.pipeline.state_arrays()
    assert first.writer is not None and first.writer.save_now(saved, first.checkpoint_meta())
    first.writer.close()
    d = Daemon(config, _Ingest(config), None, VirtualClock(), store=CheckpointStore(state))
    assert d.restore() == "restored", d.restore_reasons
    got = d.pipeline.state_arrays()
    assert sorted(got) == sorted(saved)
    for key, want in saved.items():
        assert got[key].dtype == want.dtype and np.array_equal(got[key], want), key
    p = d.pipeline
    assert (p.tick, p.gvfs.steps, p.learner_updates(), p.model_version()) == (50, 49, 0, 0)
    assert p.gvfs.groups[0].w.any() and not np.all(p.normalizer.last == 0.5)
    for s in samples[50:]:  # and it goes on exactly as the daemon that wrote the checkpoint
        a, b = first.pipeline.step(s), p.step(s)
        assert np.array_equal(a.probs, b.probs) and np.array_equal(a.predictions, b.predictions)
