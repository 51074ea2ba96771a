"""Entry points of the service: ``exo-daemon run`` (live, under systemd) and ``exo-daemon replay``."""

from __future__ import annotations

import dataclasses
import json
import logging
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can

from exo_daemon.canbus.ingest import CanIngest, IngestCore, open_bus
from exo_daemon.canbus.replay import LogError, lockstep, read_log, replay_onto_bus
from exo_daemon.config import Config, ConfigError, default_config, load_config
from exo_daemon.config.loader import read_yaml
from exo_daemon.model import ModelError, check_init
from exo_daemon.runtime import flushed_denormals, single_threaded_math
from exo_daemon.sample_set import SampleSet
from exo_daemon.zenoh_link.publisher import ZenohOutputs
from exo_daemon.zenoh_link.session import ZenohLinkError, open_session

from .checkpoint import CheckpointStore
from .clock import RealClock, VirtualClock
from .rt import configure_realtime, freeze_gc, limit_malloc_arenas
from .sdnotify import Notifier
from .service import Daemon, state_directory

log = logging.getLogger(__name__)


def _load(path: str | None) -> Config | None:
    try:
        return load_config(path) if path else default_config()
    except ConfigError as err:
        print(f"exo-daemon: {path}: {err}", file=sys.stderr)
        return None


def _with_model_settings(config: Config, config_path: str | None) -> Config | None:
    """``config`` with what only training decides taken from the ``policy.init`` model's header
    (:func:`exo_daemon.model.config_from_model`); None, after one line, if the file contradicts it.

    A model that cannot be read leaves ``config`` as it is: the service then says why and starts
    untrained (docs/models.md).
    """
    from exo_daemon.model import ModelError, config_from_model, load_model

    if not config.policy.init:
        return config
    try:
        model = load_model(config.policy.init)
    except ModelError:
        return config
    try:
        operator = read_yaml(config_path) if config_path else {}
        return config_from_model(config, model, operator if isinstance(operator, dict) else {})
    except (ModelError, ConfigError) as err:
        print(f"exo-daemon run: {config_path}: {err}", file=sys.stderr)
        return None


def wait_for_bus(
    ingest: CanIngest, notifier: Notifier, stop: threading.Event, config: Config, retry_s: float = 1.0
) -> bool:
    """Block until the CAN bus is open and its link up; False if ``stop`` is set first.

    While waiting (docs/deployment.md, "Before READY"): every ``retry_s`` it retries the bus, sends
    ``STATUS=`` with the reason, ``EXTEND_TIMEOUT_USEC=`` (three retry intervals from now, so systemd
    keeps the unit "activating" for as long as the daemon keeps retrying, and kills it when the retries
    stop), and ``WATCHDOG=1``. systemd sees ``activating (start)``, the reason in ``systemctl status``.
    """
    where = f"{config.can.interface}:{config.can.channel}"
    problem, logged = ingest.problem(), ""
    while problem:
        if stop.is_set():
            return False
        text = f"waiting for the CAN bus {where}: {problem}; retrying every {retry_s:g} s"
        if text != logged:  # one log line per distinct reason
            log.warning("%s", text)
            logged = text
        notifier.notify(STATUS=text, EXTEND_TIMEOUT_USEC=int(3 * retry_s * 1e6))
        notifier.watchdog()
        stop.wait(retry_s)
        problem = ingest.try_open()
    return not stop.is_set()


@flushed_denormals()
def run_service(config_path: str, init: str | None = None, record: str | None = None) -> int:
    """Run until SIGTERM/SIGINT. Exit codes: 0 clean stop, 2 bad config or ``--init``, 3 Zenoh could not start.

    ``init`` (``--init``) overrides ``policy.init``: the model to start from without a checkpoint; one
    this config cannot use is refused before anything starts. A config with ``safety.disabled`` is
    refused: every fault check runs on a wearer (replay and evaluation may disable some). ``record``
    (``--record DIR``) records the session there, as ``recording.enabled`` does into
    ``recording.directory`` (docs/recording.md).
    """
    config = _load(config_path)
    if config is None:
        return 2
    if config.safety.disabled:
        codes = ", ".join(config.safety.disabled)
        print(
            f"exo-daemon run: {config_path}: safety.disabled ({codes}) is for replay and evaluation only",
            file=sys.stderr,
        )
        return 2
    if init is not None:
        config = dataclasses.replace(config, policy=dataclasses.replace(config.policy, init=init))
    config = _with_model_settings(config, config_path)
    if config is None:
        return 2
    if init:  # an explicit --init that cannot be used is refused; a configured policy.init is only logged
        try:
            check_init(init, config, real_sensors=config.can.interface != "virtual")
        except ModelError as err:
            print(f"exo-daemon run: --init: {err}", file=sys.stderr)
            return 2
    single_threaded_math()
    limit_malloc_arenas()
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    ingest = CanIngest(config)
    try:
        session = open_session(config.zenoh)
    except ZenohLinkError as err:
        log.error("%s", err)
        ingest.close()
        return 3
    holder: dict[str, Daemon] = {}
    outputs = ZenohOutputs.from_config(
        session,
        config,
        health=lambda: holder["d"].status() if "d" in holder else {},
        model_version=lambda: holder["d"].pipeline.model_version() if "d" in holder else 0,
    )
    store = CheckpointStore(state_directory(config), keep=config.checkpoint.keep)
    daemon = Daemon(config, ingest, outputs, RealClock(config.loop.spin_s), store=store, notifier=Notifier())
    holder["d"] = daemon
    if not daemon.start(before_ready=lambda: wait_for_bus(ingest, daemon.notifier, stop, config)):
        log.info("stopped while waiting for the CAN bus")
        daemon.close()
        outputs.close()
        session.close()
        return 0
    if record is not None or config.recording.enabled:
        from exo_daemon.recording.recorder import record_daemon

        record_daemon(daemon, ingest, record, start=daemon.restore_status)
    log.info(
        "running at %.1f Hz; checkpoints in %s (restore: %s)",
        config.loop.rate_hz,
        store.directory,
        daemon.restore_status,
    )
    # The loop thread (this one) takes cpu_affinity alone: the notifier, Zenoh and writer threads, all
    # running by now, move to the other CPUs; SCHED_FIFO applies to the loop thread only.
    rt = configure_realtime(config.loop.cpu_affinity or None, config.loop.fifo_priority, isolate=True)
    log.info("real-time set-up: %s", rt)
    freeze_gc()
    try:
        summary = daemon.run(stop=stop)
    finally:
        daemon.close()
        outputs.close()
        session.close()
    log.info("stopped: %s", json.dumps(summary))
    return 0


class LockstepIngest:
    """Sample sets of a recorded log, one per tick of log time (the ``Ingest`` protocol)."""

    def __init__(self, sets: Iterator[SampleSet]) -> None:
        self._sets = sets
        self.done = False

    def snapshot(self, t: float | None = None) -> SampleSet:
        try:
            return next(self._sets)
        except StopIteration:
            self.done = True
            raise

    def close(self) -> None:
        pass


def replay_log(
    log_path: str,
    config_path: str | None,
    lockstep: bool = True,
    json_path: str | None = None,
    init: str | None = None,
    strict: bool = False,
) -> int:
    """Replay ``log_path``: in lockstep through the whole daemon (virtual clock), or onto the configured bus.

    ``init`` (``--init``, lockstep only) overrides ``policy.init``: the model the replayed daemon starts
    from, checked before anything is read. A log that ended early is replayed as far as it goes, with
    a warning saying how far; with ``strict`` it is refused. Exit codes: 0 replayed, 2 refused.
    A recorded session (``.mcap``) in lockstep is checked against its recorded decisions.
    """
    if lockstep and log_path.endswith(".mcap"):  # a recorded session (docs/recording.md)
        return _replay_session(log_path, config_path, json_path, init)
    config = _load(config_path)
    if config is None:
        return 2
    if not Path(log_path).is_file():
        print(f"exo-daemon: {log_path}: no such log file", file=sys.stderr)
        return 2
    if init is not None and not lockstep:
        print("exo-daemon replay: --init needs --lockstep (onto a bus, the running daemon's own model "
              "decides)", file=sys.stderr)  # fmt: skip
        return 2
    early: list[str] = []
    try:
        frames = read_log(log_path, strict=strict, early_end=early.append)
        if not lockstep:
            bus = open_bus(config.can.interface, config.can.channel, config.can.bitrate)
            try:
                stats = replay_onto_bus(frames, bus)
            finally:
                bus.shutdown()
            print(f"replayed onto {config.can.interface}:{config.can.channel}: {stats}")
            _warn_early(early)
            return 0
        config = _with_model_settings(lockstep_config(config, init), config_path)
        if config is None:
            return 2
        if config.policy.init:
            check_init(config.policy.init, config)
        return _replay_lockstep(config, frames, json_path, early)
    except LogError as err:  # one line naming the file and what is wrong; no traceback
        print(f"exo-daemon: {err}", file=sys.stderr)
        return 2
    except ModelError as err:
        print(f"exo-daemon replay: --init: {err}", file=sys.stderr)
        return 2
    except (can.CanError, OSError) as err:
        print(f"exo-daemon: replay of {log_path}: {type(err).__name__}: {err}", file=sys.stderr)
        return 2


def lockstep_config(config: Config, init: str | None) -> Config:
    """The config a lockstep replay runs: ``init`` as ``policy.init``, on no real bus, so a model trained
    on simulated participants is allowed (a replay drives nothing)."""
    policy = config.policy if init is None else dataclasses.replace(config.policy, init=init)
    return dataclasses.replace(
        config, policy=policy, can=dataclasses.replace(config.can, interface="virtual")
    )


def _warn_early(early: list[str]) -> None:
    for text in early:
        print(f"exo-daemon replay: warning: {text}", file=sys.stderr)


@flushed_denormals()
def _replay_lockstep(
    config: Config, frames: Iterator[can.Message], json_path: str | None, early: list[str]
) -> int:
    single_threaded_math()
    core = IngestCore(config)
    ingest = LockstepIngest(lockstep(frames, core, config.loop.rate_hz))
    clock = VirtualClock()
    daemon = Daemon(config, ingest, None, clock)
    daemon.restore()  # policy.init, else untrained (no checkpoint store)
    if config.policy.init and daemon.restore_status != "initial_model":
        raise ModelError(f"model {config.policy.init}: could not be applied (see the log above)")
    hits = scored = 0
    k = 0
    while True:
        try:
            d = daemon.tick(k, clock.now())
        except StopIteration:
            break
        label = daemon.last_sample.mode_selection if daemon.last_sample is not None else None
        if label is not None and d.source == "policy":
            scored += 1
            hits += int(d.mode == label)
        k += 1
        clock.advance(1.0 / config.loop.rate_hz)
    summary: dict[str, Any] = {
        "ticks": daemon.counters.ticks,
        "init": config.policy.init,
        "restore": daemon.restore_status,
        "learner_updates": daemon.pipeline.learner_updates(),
        "policy_ticks_scored": scored,
        "policy_accuracy": round(hits / scored, 4) if scored else None,
        "mode_switches": daemon.counters.mode_switches,
        "faults": dict(daemon.counters.faults_seen),
        "log_ended_early": early[0] if early else None,
    }
    print(json.dumps(summary, indent=2))
    _warn_early(early)
    if json_path:
        Path(json_path).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return 0


@flushed_denormals()
def _replay_session(path: str, config_path: str | None, json_path: str | None, init: str | None) -> int:
    """Lockstep replay of a recorded session (docs/recording.md); its own config unless ``--config``,
    its own model unless ``--init``."""
    from exo_daemon.recording.reader import RecordingError
    from exo_daemon.recording.replay import replay_file

    config = _load(config_path) if config_path else None
    if config_path and config is None:
        return 2
    single_threaded_math()
    try:
        summary = replay_file(path, config, init)
    except RecordingError as err:
        print(f"exo-daemon: {err}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    if json_path:
        Path(json_path).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return 0
