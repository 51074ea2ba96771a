"""Checkpoints others could have altered are refused with the reason and the fix; a trusted one is
restored (docs/security.md). The config-file side lives in test_config_security.py."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.daemon.checkpoint import CheckpointStore

DIGEST = "d" * 64


def _two(tmp_path: Path) -> tuple[CheckpointStore, Path]:
    store = CheckpointStore(tmp_path / "state")
    store.save({"w": np.arange(3, dtype=np.float32)}, {"config_digest": DIGEST})
    latest = store.save({"w": np.arange(4, dtype=np.float32)}, {"config_digest": DIGEST})
    return store, latest


def test_saved_checkpoints_are_private(tmp_path: Path) -> None:
    _, latest = _two(tmp_path)
    assert stat.S_IMODE(latest.stat().st_mode) == 0o600


@pytest.mark.parametrize(("mode", "why"), [(0o620, "group-writable"), (0o602, "world-writable")])
def test_checkpoint_writable_by_others_is_refused(tmp_path: Path, mode: int, why: str) -> None:
    store, latest = _two(tmp_path)
    latest.chmod(mode)
    res = store.load_latest(DIGEST)
    assert res.status == "fell_back_to_previous" and res.arrays["w"].shape == (3,)
    assert why in res.reasons[0] and f"chmod 600 {latest}" in res.reasons[0]
    latest.chmod(0o600)  # the fix in the message works
    assert store.load_latest(DIGEST).status == "restored"


@pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")
def test_checkpoint_owned_by_another_user_is_refused(tmp_path: Path) -> None:
    store, latest = _two(tmp_path)
    os.chown(latest, 4242, 4242)
    res = store.load_latest(DIGEST)
    assert res.status == "fell_back_to_previous" and "owned by uid 4242" in res.reasons[0]
