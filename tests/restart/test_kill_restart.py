"""Kill and restart (docs/reliability.md): >= 50 SIGKILLs of a running daemon, each followed by a restart.

Each run is ``restart_driver.py`` (a real daemon: CAN input from firmware_sim with labels every tick,
learning, checkpoints every 1 s). Most runs are forked by a zygote process that has torch imported
(a start costs ~0.3 s instead of several); every tenth is a cold ``python`` start. Kills land at random
(seeded) times — during start-up and restore, while learning, and, for a third of the runs, while a
checkpoint's temp file is being written (the driver slows the write). After every kill:

- the directory is consistent: every ``ckpt-*.safetensors`` passes the hash check on its own, and the
  newest loads (``restored``), so the next start can never see a torn file;
- the next run restores exactly what ``load_latest`` names (status and learner update count), never
  falls to a fresh start once a checkpoint exists, and learned state never goes backwards;
- learned state lost = learner updates at the kill − updates restored, at most what the loop can learn
  in one checkpoint interval plus one (slowed) write, plus half a second of slack.

The restart matrix runs a daemon that never received a label, one labelled in its first run only, and
one started from a model; after each SIGKILL the next run's learned state, as restored, equals the
newest checkpoint's arrays exactly (GVFs, SKC, normalization, counters, every net's learner state).
"""

from __future__ import annotations

import json
import math
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

import numpy as np
import pytest
from safetensors.numpy import load_file

from exo_daemon.daemon.checkpoint import CheckpointStore, LoadResult

DRIVER = Path(__file__).with_name("restart_driver.py")
N_KILLS = int(os.environ.get("EXO_RESTART_KILLS", "10" if os.environ.get("EXO_QUICK") == "1" else "50"))
RATE_HZ, INTERVAL_S, SLOW_WRITE_S = 33.0, 1.0, 0.15  # restart_driver's config and write hook
LOST_BOUND = math.ceil(RATE_HZ * (INTERVAL_S + SLOW_WRITE_S + 0.5))
TIMEOUT_S = 60.0


def _digest() -> str:
    out = subprocess.run(
        [sys.executable, "-c", "import restart_driver as r; print(r.digest_of_runs())"],
        cwd=DRIVER.parent,
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


class Zygote:
    """The driver in zygote mode: ``start`` forks a run, ``reap`` returns its exit code."""

    def __init__(self, state: Path) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(DRIVER), "zygote", str(state)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self._line() == "ready"

    def _line(self) -> str:
        assert self.proc.stdout is not None
        return self.proc.stdout.readline().strip()

    def _send(self, text: str) -> str:
        stdin: IO[str] | None = self.proc.stdin
        assert stdin is not None
        stdin.write(text + "\n")
        stdin.flush()
        return self._line()

    def start(self, run: int, how: str = "") -> int:
        """Fork run ``run``; ``how``: ``LABELS INIT`` for a run that dumps what it restored."""
        return int(self._send(f"start {run} {how}".strip()).split()[1])

    def reap(self, pid: int) -> int:
        return int(self._send(f"reap {pid}").split()[2])

    def close(self) -> None:
        if self.proc.poll() is None:
            self._send("quit")
        self.proc.wait(timeout=10)


def _wait_for(cond: Any, what: str) -> None:
    t_end = time.monotonic() + TIMEOUT_S
    while not cond():
        assert time.monotonic() < t_end, f"timed out waiting for {what}"
        time.sleep(0.002)


def _status_updates(path: Path) -> int | None:
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    fields = text.split()
    return int(fields[0]) if len(fields) == 3 else None


def _each_file_intact(state: Path, digest: str, scratch: Path) -> None:
    for f in CheckpointStore(state).checkpoints():
        shutil.rmtree(scratch, ignore_errors=True)
        scratch.mkdir()
        shutil.copy2(f, scratch / f.name)
        res = CheckpointStore(scratch).load_latest(digest)
        assert res.status == "restored", f"{f.name}: {res.reasons}"


def _restored_updates(res: LoadResult) -> int:
    return int(res.meta.get("learner_updates", 0)) if res.path is not None else 0


@pytest.mark.slow
def test_fifty_sigkills_each_restart_loads_a_consistent_checkpoint(tmp_path: Path) -> None:
    state = tmp_path / "state"
    digest = _digest()
    rng = random.Random(6)
    zygote = Zygote(state)
    lost: list[int] = []
    kinds: dict[str, int] = {}
    restored_before = torn = live = 0
    try:
        for run in range(N_KILLS):
            expected = CheckpointStore(state).load_latest(digest)
            assert expected.status == ("restored" if expected.path is not None else "fresh_start")
            cold = run % 10 == 9
            proc = (
                subprocess.Popen([sys.executable, str(DRIVER), "run", str(state), str(run)]) if cold else None
            )
            pid = live = proc.pid if proc is not None else zygote.start(run)
            restore_file = tmp_path / f"restore-{run}.json"
            status_file = tmp_path / f"status-{run}.txt"
            kind = "startup" if rng.random() < 0.15 else "checkpoint" if rng.random() < 0.4 else "running"
            if kind == "startup":  # somewhere in start-up: imports, Pipeline build, restore, first ticks
                time.sleep(rng.uniform(0.0, 0.6))
            else:
                _wait_for(restore_file.exists, f"run {run} to restore")
                if kind == "checkpoint":  # while the temp file is being written (or just after)
                    time.sleep(rng.uniform(0.0, 1.0))
                    _wait_for(lambda: any(state.glob(".ckpt-tmp-*")), f"run {run} to write a checkpoint")
                    time.sleep(rng.uniform(0.0, SLOW_WRITE_S))
                else:
                    time.sleep(rng.uniform(0.05, 2.5))
            at_kill = _status_updates(status_file)
            os.kill(pid, signal.SIGKILL)
            rc = proc.wait(timeout=TIMEOUT_S) if proc is not None else zygote.reap(pid)
            live = 0
            assert rc == -signal.SIGKILL, f"run {run} ended with {rc} before the kill"
            kinds[kind] = kinds.get(kind, 0) + 1
            torn += any(state.glob(f".ckpt-tmp-*-{pid}"))  # killed with its temp file half written

            if restore_file.exists():  # the run restored exactly what the store offered
                got = json.loads(restore_file.read_text())
                assert got["status"] == expected.status, got["reasons"]
                assert got["updates"] == _restored_updates(expected)
            after = CheckpointStore(state).load_latest(digest)
            _each_file_intact(state, digest, tmp_path / "scratch")
            if expected.path is not None:
                assert after.status == "restored", after.reasons
            restored = _restored_updates(after)
            assert restored >= restored_before, "learned state went backwards"
            restored_before = restored
            learned = at_kill if at_kill is not None else _restored_updates(expected)
            lost.append(learned - restored)
            assert 0 <= lost[-1] <= LOST_BOUND, f"run {run} ({kind}): lost {lost[-1]} updates"
    finally:
        if live:  # a failed check left a run alive: end it (it is ours)
            os.kill(live, signal.SIGKILL)
        zygote.close()
    assert restored_before > 0, "no run ever saved a checkpoint"
    assert torn >= N_KILLS // 10, f"only {torn} kills landed mid-checkpoint"
    print(
        f"\nkill/restart: {N_KILLS} SIGKILLs {kinds}, {torn} with a checkpoint half written; "
        f"learner updates lost per kill: max {max(lost)}, "
        f"mean {sum(lost) / len(lost):.1f} (bound {LOST_BOUND} = {RATE_HZ:g}/s x ({INTERVAL_S:g} s "
        f"interval + {SLOW_WRITE_S:g} s write + 0.5 s)); restored updates at the end {restored_before}"
    )


def _model(path: Path) -> str:
    """A model for the driver's config, trained on a few labelled ticks (what ``exo-daemon train`` writes)."""
    import restart_driver

    from exo_daemon.bench import synthetic_stream
    from exo_daemon.model import SIMULATED, save_model
    from exo_daemon.pipeline import Pipeline

    config = restart_driver.restart_config(path.parent, "model")
    pipe = Pipeline(config)
    sets, labels = synthetic_stream(config, 120, seed=2)
    for s, y in zip(sets, labels, strict=True):
        pipe.step(s, int(y))
    save_model(path, pipe, {"trained_on": SIMULATED, "participants": [0], "ticks": len(sets)})
    return str(path)


def _wait_for_checkpoint(state: Path, digest: str, ticks: int) -> LoadResult:
    res: list[LoadResult] = []

    def written() -> bool:
        res[:] = [CheckpointStore(state).load_latest(digest)]
        return res[0].path is not None and int(res[0].meta["ticks"]) >= ticks

    _wait_for(written, f"a checkpoint of {ticks} ticks")
    return res[0]


def _updates(arrays: dict[str, np.ndarray], net: str) -> int:
    return int(arrays[f"policy/{net}/learner/meta"][0])  # ContinualLearner.state_arrays: updates first


MATRIX = {  # what the first run is fed; every later run gets no label
    "never_labelled": ("never", False),
    "labelled_once": ("always", False),
    "from_model": ("always", True),
}


@pytest.mark.parametrize("case", list(MATRIX))
def test_the_restart_matrix_restores_exactly_what_was_checkpointed(tmp_path: Path, case: str) -> None:
    import restart_driver

    from exo_daemon.daemon.service import model_digest
    from exo_daemon.model import load_model, start_arrays

    first_labels, from_model = MATRIX[case]
    init = _model(tmp_path / "model.safetensors") if from_model else ""
    state = tmp_path / "state"
    config = restart_driver.restart_config(state, "x", init)
    digest, net = model_digest(config), config.policy.net
    zygote = Zygote(state)
    live, ticks = 0, 0
    try:
        for run in range(3):
            expected = CheckpointStore(state).load_latest(digest)
            labels = first_labels if run == 0 else "never"
            live = zygote.start(run, f"{labels} {init or '-'}")
            _wait_for((tmp_path / f"restore-{run}.json").exists, f"run {run} to restore")
            got = json.loads((tmp_path / f"restore-{run}.json").read_text())
            restored = load_file(str(tmp_path / f"restored-{run}.safetensors"))
            if run == 0:  # nothing to restore yet: untrained, or the model
                assert got["status"] == ("initial_model" if from_model else "fresh_start"), got
                if from_model:
                    model = start_arrays(load_model(init).arrays)
                    fixed = f"policy/{net}/learner/fixed_layers"
                    assert int(restored[fixed][0]) == config.learner.fixed_layers
                    assert all(np.array_equal(restored[k], v) for k, v in model.items() if k != fixed)
            else:  # after a SIGKILL: exactly the newest checkpoint, every array and counter
                assert got["status"] == "restored", got["reasons"]
                assert expected.path is not None and sorted(restored) == sorted(expected.arrays)
                for key, want in expected.arrays.items():
                    assert restored[key].dtype == want.dtype and np.array_equal(restored[key], want), key
                tick, steps = (int(v) for v in restored["pipeline/counters"])
                assert got["ticks"] == tick == int(expected.meta["ticks"]) and 0 < steps < tick
                assert got["updates"] == _updates(restored, net) == int(expected.meta["learner_updates"])
                replay = restored[f"policy/{net}/replay/labels"].size  # rows held
                if case == "never_labelled":
                    assert got["updates"] == 0 and replay == 0 and expected.meta["model_version"] == 0
                else:
                    assert got["updates"] > 0 and replay > 0
                fixed = int(restored[f"policy/{net}/learner/fixed_layers"][0])
                assert fixed == (config.learner.fixed_layers if from_model else 0)
                assert restored["gvf/x"].size and restored["gvf/0/w"].any()
            ticks = int(restored["pipeline/counters"][0])
            _wait_for_checkpoint(state, digest, ticks + int(RATE_HZ))  # GVF steps and labels in it
            os.kill(live, signal.SIGKILL)
            assert zygote.reap(live) == -signal.SIGKILL, f"run {run} ended before the kill"
            live = 0
    finally:
        if live:
            os.kill(live, signal.SIGKILL)
        zygote.close()
