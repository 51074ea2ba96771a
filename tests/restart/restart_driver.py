"""The process the kill-and-restart test SIGKILLs: a real daemon with CAN input and labels.

``run STATE RUN``: one daemon run — firmware_sim nodes on a python-can ``virtual`` bus in this process
(labels every tick, as demo.py wires them), ``CanIngest``, the real ``Daemon`` loop at 33 Hz with its
checkpoint writer thread, a SMALL config and a 1 s checkpoint interval. It writes ``restore-RUN.json``
(atomically) once the checkpoint is restored and, after every tick, the learner's update counter to
``status-RUN.txt`` (one fixed-width ``pwrite``), so the parent knows the learned state at the kill.

``run STATE RUN LABELS INIT``: the same, with the firmware's mode selections ``LABELS`` (always,
sometimes, never), starting from the model ``INIT`` when no checkpoint is usable (``-``: untrained), and
the learned state as restored written to ``restored-RUN.safetensors`` before the loop starts (the
restart matrix compares it with the checkpoint the run found).

``zygote STATE``: import everything once (torch takes seconds), then fork one ``run`` per
``start RUN [LABELS INIT]`` line on stdin and answer ``pid PID``; ``reap PID`` answers ``exit PID RC`` (negative: killed by that
signal). Each forked run is a fresh process that only knows what it restores from disk.

Test-only hook (never in production code): checkpoint writes are slowed to about ``SLOW_WRITE_S`` by
writing in chunks, so the parent can land kills while the temp file is being written.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import torch
from safetensors.numpy import save_file

from exo_daemon.canbus.ingest import CanIngest
from exo_daemon.config import Config, config_from_dict
from exo_daemon.daemon import checkpoint
from exo_daemon.daemon.checkpoint import CheckpointStore
from exo_daemon.daemon.clock import RealClock
from exo_daemon.daemon.service import Daemon, model_digest
from firmware_sim.sender import send_ticks
from firmware_sim.session import sim_session

SLOW_WRITE_S = 0.15
WRITE_CHUNKS = 10
MAX_RUN_S = 60.0  # a run the parent forgot ends itself (the test then fails: not killed)
SMALL: dict[str, Any] = {
    "skc": {"prototypes": 200, "active": [20, 10, 5]},
    "policy": {"encoder": [16, 8], "head": [8], "members": 1},  # one net: an update per labelled tick
    "learner": {
        "buffer_capacity": 64,
        "batch_recent": 4,
        "batch_replay": 4,
        "calibration_samples": 32,
        "requantize_every": 20,
    },
    "checkpoint": {"interval_s": 1.0, "keep": 2},
}


def restart_config(state: Path, channel: str, init: str = "") -> Config:
    """The small config of every run, checkpointing into ``state``, on a private virtual CAN channel,
    starting from the model ``init`` when no checkpoint is usable (empty: untrained)."""
    c = config_from_dict(SMALL)
    return dataclasses.replace(
        c,
        checkpoint=dataclasses.replace(c.checkpoint, directory=str(state)),
        can=dataclasses.replace(c.can, interface="virtual", channel=channel),
        policy=dataclasses.replace(c.policy, init=init),
    )


def digest_of_runs() -> str:
    """The config digest every run's checkpoints carry."""
    return model_digest(config_from_dict(SMALL))


def _slow_write_all(fd: int, data: bytes) -> None:
    step = max(1, len(data) // WRITE_CHUNKS + 1)
    for i in range(0, len(data), step):
        os.write(fd, data[i : i + step])
        time.sleep(SLOW_WRITE_S / WRITE_CHUNKS)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def run(state: Path, run_id: int, labels: str = "always", init: str = "", dump: bool = False) -> None:
    """One daemon run until SIGKILL (or MAX_RUN_S); ``dump``: write the restored state's arrays."""
    checkpoint._write_all = _slow_write_all  # test-only: widen the mid-checkpoint window
    torch.set_num_threads(1)
    channel = f"restart-{os.getpid()}-{run_id}"
    config = restart_config(state, channel, init)
    stop = threading.Event()
    sim_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)

    def frames() -> Any:
        for _, msgs in sim_session("default", 0, labels=labels, config=config, seed=run_id, t0=time.time()):
            if stop.is_set():
                return
            yield msgs

    sim = threading.Thread(target=lambda: send_ticks(sim_bus, frames(), config.loop.rate_hz), daemon=True)
    store = CheckpointStore(state, keep=config.checkpoint.keep)
    clock = RealClock(config.loop.spin_s)
    daemon = Daemon(config, CanIngest(config), None, clock, store=store)
    daemon.start()
    if dump:
        save_file(daemon.pipeline.state_arrays(), str(state.parent / f"restored-{run_id}.safetensors"))
    restored = {
        "run": run_id,
        "pid": os.getpid(),
        "status": daemon.restore_status,
        "reasons": daemon.restore_reasons,
        "updates": daemon.pipeline.learner_updates(),
        "ticks": daemon.pipeline.tick,
    }
    _write_atomic(state.parent / f"restore-{run_id}.json", json.dumps(restored))
    fd = os.open(state.parent / f"status-{run_id}.txt", os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    t_end = clock.now() + MAX_RUN_S

    def report(k: int, t: float, d: object) -> None:
        saved = daemon.writer.saved if daemon.writer is not None else 0
        os.pwrite(
            fd, f"{daemon.pipeline.learner_updates():10d} {daemon.pipeline.tick:10d} {saved:6d}\n".encode(), 0
        )
        if t >= t_end:
            stop.set()

    sim.start()
    daemon.run(stop=stop, on_tick=report)
    daemon.close()
    sim_bus.shutdown()


def zygote(state: Path) -> None:
    """Fork runs on request (see the module docstring)."""
    print("ready", flush=True)
    for line in sys.stdin:
        cmd, _, arg = line.strip().partition(" ")
        if cmd == "start":
            pid = os.fork()
            if pid == 0:
                code = 0
                try:
                    run_id, *more = arg.split()
                    if more:
                        run(state, int(run_id), more[0], "" if more[1] == "-" else more[1], dump=True)
                    else:
                        run(state, int(run_id))
                except BaseException as err:
                    print(f"run {arg} failed: {err!r}", file=sys.stderr, flush=True)
                    code = 1
                os._exit(code)
            print(f"pid {pid}", flush=True)
        elif cmd == "reap":
            _, status = os.waitpid(int(arg), 0)
            rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
            print(f"exit {arg} {rc}", flush=True)
        elif cmd == "quit":
            return


if __name__ == "__main__":
    mode, state_dir = sys.argv[1], Path(sys.argv[2])
    if mode == "zygote":
        zygote(state_dir)
    elif len(sys.argv) > 4:
        run(state_dir, int(sys.argv[3]), sys.argv[4], "" if sys.argv[5] == "-" else sys.argv[5], dump=True)
    else:
        run(state_dir, int(sys.argv[3]))
