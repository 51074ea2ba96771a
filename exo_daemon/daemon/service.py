"""The daemon: one 33 Hz loop joining ingest → pipeline → decision → Zenoh, then learning.

Per tick (docs/method.md §7, §8): take the CAN sample set (plus any Zenoh label), run the pure pipeline,
decide (safety first, then the confidence gate), publish, and only then learn: the GVFs' TOTD step
every tick, and the policy from a label in what is left of the period. Checkpoints are snapshotted in the loop and written by a writer thread; systemd is
told READY once the bus is open and the model loaded, and WATCHDOG only while the loop is healthy.
The same class runs on the real clock (``run``) and on a virtual one (tests, replay).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config, digest, to_mapping
from exo_daemon.decision.checks import LoopFacts
from exo_daemon.decision.decider import Decider, Decision
from exo_daemon.pipeline import Pipeline, TickResult
from exo_daemon.sample_set import LABEL_MAX_AGE_S, SampleSet
from exo_daemon.zenoh_link import protocol as P
from exo_daemon.zenoh_link.publisher import ZenohOutputs

from .checkpoint import CheckpointError, CheckpointStore
from .clock import Clock
from .loop import FixedRateLoop, StopFlag
from .sdnotify import Notifier, Watchdog, watchdog_interval

if TYPE_CHECKING:
    from exo_daemon.recording.recorder import SessionRecorder

log = logging.getLogger(__name__)

LEARN_MIN_REMAINING_S = 0.004  # learn only when at least this much of the period is left
CHECKPOINT_MIN_REMAINING_S = 0.008


class Ingest(Protocol):
    """Where sample sets come from. An ingest may also offer ``drain()`` (:class:`~exo_daemon.canbus.ingest.CanIngest` does): work
    the loop runs ``loop.prepare_s`` before each deadline so the tick's snapshot has less left to do."""

    def snapshot(self, t: float | None = None) -> SampleSet: ...
    def close(self) -> None: ...


# What the daemon writes into every checkpoint meta (beyond the store's own keys), with JSON types.
DAEMON_META: dict[str, tuple[type, ...]] = {
    "montage": (str,),
    "ticks": (int,),
    "learner_updates": (int,),
    "model_version": (int,),
}


def model_digest(config: Config) -> str:
    """Digest of what learned state depends on (montage, terrains, features, GVFs, nets, learner)."""
    m = to_mapping(config)
    return digest({k: m[k] for k in ("montage", "terrains", "skc", "gvf", "policy", "learner")})


class CheckpointWriter:
    """Writes checkpoint snapshots on its own thread (fsync never runs in the loop). Bounded: one pending."""

    def __init__(self, store: CheckpointStore) -> None:
        self.store = store
        self.saved = 0
        self.failed = 0
        self.skipped = 0
        self.last_error = ""
        self.last_path = ""
        self._q: queue.Queue[tuple[dict[str, NDArray[np.generic]], dict[str, Any]] | None] = queue.Queue(1)
        self._thread = threading.Thread(target=self._run, name="checkpoint-writer", daemon=True)
        self._thread.start()

    def submit(self, arrays: dict[str, NDArray[np.generic]], meta: dict[str, Any]) -> bool:
        try:
            self._q.put_nowait((arrays, meta))
            return True
        except queue.Full:
            self.skipped += 1
            return False

    def save_now(self, arrays: dict[str, NDArray[np.generic]], meta: dict[str, Any]) -> bool:
        """Synchronous save (shutdown): waits for a pending write first."""
        self._q.join()
        return self._save(arrays, meta)

    def _save(self, arrays: dict[str, NDArray[np.generic]], meta: dict[str, Any]) -> bool:
        try:
            self.last_path = str(self.store.save(arrays, meta))
            self.saved += 1
            return True
        except (CheckpointError, OSError) as err:
            self.failed += 1
            self.last_error = str(err)
            log.error("checkpoint not saved (the previous one is kept): %s", err)
            return False

    def _run(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                self._save(*item)
            finally:
                self._q.task_done()

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10.0)


@dataclasses.dataclass
class Counters:
    ticks: int = 0
    labels_used: int = 0
    labels_zenoh: int = 0
    learn_steps: int = 0
    learn_skipped: int = 0
    mode_switches: int = 0
    safe_ticks: int = 0
    tick_errors: int = 0
    last_loss: float = math.nan
    faults_seen: dict[str, int] = dataclasses.field(default_factory=dict)


class Daemon:
    """The service. Build it, call :meth:`start`, then :meth:`run` (or :meth:`tick` yourself), :meth:`close`."""

    def __init__(
        self,
        config: Config,
        ingest: Ingest,
        outputs: ZenohOutputs | None,
        clock: Clock,
        *,
        store: CheckpointStore | None = None,
        notifier: Notifier | None = None,
        wall_ns: Callable[[], int] = time.monotonic_ns,
        label_max_age_s: float = LABEL_MAX_AGE_S,
    ) -> None:
        self.config = config
        self.ingest = ingest
        self.outputs = outputs
        self.clock = clock
        self.notifier = notifier if notifier is not None else Notifier("")
        self.wall_ns = wall_ns
        self.label_max_age_s = label_max_age_s
        self.pipeline = Pipeline(config)
        self.decider = Decider(config)
        self.loop = FixedRateLoop(clock, config.loop.rate_hz)
        self.watchdog = Watchdog(self.notifier, watchdog_interval(), now=clock.now)
        self.store = store
        if store is not None:  # refuse a checkpoint whose meta lacks what this daemon writes
            store.meta_schema = {**DAEMON_META, **store.meta_schema}
        self.writer = CheckpointWriter(store) if store is not None else None
        self.counters = Counters()
        self.restore_status = "fresh_start"
        self.restored = False  # restore() ran (start() runs it unless a caller did)
        self.restore_reasons: list[str] = []
        self.restore_failed = False
        self.last_decision: Decision | None = None
        self.last_result: TickResult | None = None
        self.last_sample: SampleSet | None = None
        self.misses_in_row = 0
        self._in_loop = False
        self._misses_before = 0
        self._last_status_t = -math.inf
        self._last_ckpt_t = -math.inf
        self._zenoh_label: tuple[int, float] | None = None
        self._model_digest = model_digest(config)
        self.recorder: SessionRecorder | None = None  # docs/recording.md: set by record_daemon()

    # --- start-up ------------------------------------------------------------------------------------

    def restore(self) -> str:
        """The fallback chain: the newest usable checkpoint, else an older one, else no checkpoint.

        A checkpoint is usable when the store verifies it (hash, meta, montage, config digest) and the
        pipeline accepts its arrays; each refusal is logged with its reason. When none is usable,
        :meth:`_start_without_checkpoint` decides what the model starts from. Never raises: a bad file
        on disk must not turn into a crash loop under ``Restart=on-failure``.
        """
        self.restored = True
        if self.store is None:
            return self._start_without_checkpoint("no checkpoint store configured")
        reasons: list[str] = []
        existed = False
        try:
            existed = bool(self.store.checkpoints())
            for path, arrays, meta in self.store.valid(self._model_digest, reasons, self.config.montage.name):
                try:
                    self.pipeline.load_state_arrays(arrays)
                except Exception as err:  # the arrays are untrusted input, whatever they raise
                    self.pipeline = Pipeline(self.config)  # a partial load leaves nothing behind
                    reasons.append(f"{path.name}: [unusable] {type(err).__name__}: {err}")
                    log.warning("checkpoint %s refused: %s", path, reasons[-1])
                    continue
                self.restore_status = "fell_back_to_previous" if reasons else "restored"
                self.restore_reasons = reasons
                if reasons:
                    log.warning(
                        "checkpoint: fell back to %s (seq %s): %s", path, meta["seq"], "; ".join(reasons)
                    )
                else:
                    log.info("restored learned state from %s (seq %s)", path, meta["seq"])
                return self.restore_status
        except Exception as err:  # the store itself failed (I/O): treat as no usable checkpoint
            reasons.append(f"{self.store.directory}: [unreadable] {type(err).__name__}: {err}")
        self.restore_reasons = reasons
        self.restore_failed = existed
        return self._start_without_checkpoint("; ".join(reasons) or "no checkpoint")

    def _start_without_checkpoint(self, reason: str) -> str:
        """The one place the daemon starts with no usable checkpoint (``reason`` says why; logged).

        The model starts from ``policy.init`` (a model made by ``exo-daemon train``; docs/models.md) when
        one is configured and usable, else fresh (the pipeline as built from the config), saying why.
        """
        from exo_daemon.model import ModelError, apply_model, load_model

        level = logging.ERROR if self.restore_failed else logging.INFO
        init = self.config.policy.init
        if init:
            try:
                model = load_model(init)
                apply_model(self.pipeline, model, real_sensors=self.config.can.interface != "virtual")
            except ModelError as err:
                self.pipeline = Pipeline(self.config)  # a partial load leaves nothing behind
                log.error("policy.init refused, starting untrained: %s", err)
            else:
                self.restore_status = "initial_model"
                log.log(level, "no usable checkpoint (%s); starting from the model %s (trained on %s %s)",
                        reason, model.path, model.trained_on, model.header.get("participants"))  # fmt: skip
                return self.restore_status
        else:
            log.warning("policy.init is empty: the policy starts untrained and decides nothing until it "
                        "has learned from the user's selections (docs/models.md)")  # fmt: skip
        self.restore_status = "fresh_start"
        log.log(level, "no usable checkpoint, starting fresh: %s", reason)
        return self.restore_status

    def start(self, before_ready: Callable[[], bool] | None = None) -> bool:
        """Load the model (restore), run ``before_ready`` (the service waits for its bus there), then READY.

        READY=1 means the model is loaded and the bus open (docs/deployment.md). Returns False, without
        READY, when ``before_ready`` gives up (a stop was requested while waiting).
        """
        if not self.restored:  # a caller may have restored first (the demo warms up the restored model)
            self.restore()
        if before_ready is not None and not before_ready():
            return False
        self._last_ckpt_t = self.clock.now()
        self.notifier.ready(f"running: {self.config.montage.name}, net {self.config.policy.net}")
        return True

    # --- the tick ------------------------------------------------------------------------------------

    def _with_zenoh_label(self, s: SampleSet, t: float) -> SampleSet:
        if self.outputs is not None:
            for label in self.outputs.poll_labels():
                self._zenoh_label = (label, t)
                self.counters.labels_zenoh += 1
        if self._zenoh_label is None:
            return s
        label, t_label = self._zenoh_label
        age = max(0.0, t - t_label)
        if age < s.mode_selection_age_s:
            return dataclasses.replace(s, mode_selection=label, mode_selection_age_s=age)
        return s

    def tick(self, k: int, t: float) -> Decision:
        """One period: ingest, infer, decide, publish; then learn and checkpoint if time is left."""
        c = self.counters
        t_ns = self.wall_ns()  # tick start: stamped on every output, so subscribers see end-to-end age
        s = self._with_zenoh_label(self.ingest.snapshot(t), t)
        result: TickResult | None
        try:
            result = self.pipeline.infer(s)
        except Exception as err:  # the loop never dies; the decision layer sees "no inference"
            c.tick_errors += 1
            log.exception("pipeline failed this tick: %s", err)
            result = None
        facts = LoopFacts(
            deadline_misses_in_row=self.misses_in_row,
            learner_updates=self.pipeline.learner_updates(),
            checkpoint_restore_failed=self.restore_failed,
        )
        d = self.decider.decide(t, s, result, facts)
        self._publish(d, result, t_ns)
        c.ticks += 1
        c.mode_switches += int(d.switched)
        c.safe_ticks += int(d.safe)
        for f in d.faults:
            c.faults_seen[f] = c.faults_seen.get(f, 0) + 1
        self.last_decision, self.last_result, self.last_sample = d, result, s
        self._learn_gvfs(result)
        skipped = c.learn_skipped
        self._learn(s, result)
        if self.recorder is not None:
            p = self.pipeline
            self.recorder.tick(t, s, result, d, index=c.ticks - 1, model_version=p.model_version(),
                               learner_updates=p.learner_updates(),
                               misses=self.loop.stats.misses, misses_in_row=self.misses_in_row,
                               learn_skipped=c.learn_skipped > skipped)  # fmt: skip
        self._maybe_checkpoint(t)
        self._maybe_status(t)
        self.watchdog.tick(healthy=result is not None and "DEADLINE_MISSES" not in d.faults)
        return d

    def _publish(self, d: Decision, r: TickResult | None, t_ns: int) -> None:
        if self.outputs is None:
            return
        version = r.model_version if r is not None else 0
        tick = self.counters.ticks
        self.outputs.publish_mode(
            d.mode,
            0.0 if math.isnan(d.confidence) else d.confidence,
            tick=tick,
            t_ns=t_ns,
            model_version=version,
            manual_override=d.source == "manual",
            safe_mode=d.safe,
            fault=bool(d.faults),
            at_contact=d.at_contact,
        )
        if r is not None:
            self.outputs.publish_probs(r.probs, tick=tick, t_ns=t_ns, model_version=version)
            self.outputs.publish_predictions(
                r.predictions, r.state, tick=tick, t_ns=t_ns, model_version=version
            )

    def _learn_gvfs(self, r: TickResult | None) -> None:
        if r is None:
            return
        try:
            self.pipeline.learn_gvfs()
        except Exception as err:
            self.counters.tick_errors += 1
            log.exception("GVF learning failed this tick: %s", err)

    def _learn(self, s: SampleSet, r: TickResult | None) -> None:
        label = s.mode_selection
        if r is None or label is None or s.mode_selection_age_s > self.label_max_age_s:
            return
        if not 0 <= label < len(self.config.terrains):
            return
        self.counters.labels_used += 1
        if self._remaining() < LEARN_MIN_REMAINING_S:
            self.counters.learn_skipped += 1
            return
        try:
            loss = self.pipeline.learn(label)
        except Exception as err:
            self.counters.tick_errors += 1
            log.exception("learning failed this tick: %s", err)
            return
        if loss is not None:
            self.counters.learn_steps += 1
            self.counters.last_loss = loss

    def _remaining(self) -> float:
        """What is left of the period; unbounded when ticks are driven directly (lockstep replay)."""
        return self.loop.remaining() if self._in_loop else math.inf

    def checkpoint_meta(self) -> dict[str, Any]:
        p = self.pipeline
        return {
            "config_digest": self._model_digest,
            "montage": self.config.montage.name,
            "ticks": p.tick,
            "learner_updates": p.learner_updates(),
            "model_version": p.model_version(),
        }

    def _maybe_checkpoint(self, t: float) -> None:
        if self.writer is None or t - self._last_ckpt_t < self.config.checkpoint.interval_s:
            return
        if self._remaining() < CHECKPOINT_MIN_REMAINING_S:
            return
        self._last_ckpt_t = t
        self.writer.submit(self.pipeline.state_arrays(), self.checkpoint_meta())

    # --- status --------------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The 1 Hz status document (docs/protocol.md)."""
        p = self.pipeline
        unit = p.policies[p.deployed]
        d = self.last_decision
        c = self.counters
        return {
            "schema": P.STATUS_SCHEMA,  # docs/protocol.md: exo.status.v1
            "tick": c.ticks,
            "t_ns": self.wall_ns(),
            "terrain": None if d is None else d.terrain,
            "safe_mode": bool(d is not None and d.safe),
            "ticks": c.ticks,
            "timing": self.loop.stats.summary(),
            "mode": None
            if d is None
            else {"terrain": d.terrain, "source": d.source, "confidence": d.confidence},
            "faults": list(d.faults) if d is not None else [],
            "fault_details": list(d.details) if d is not None else [],
            "faults_seen": dict(c.faults_seen),
            "learning": {
                "updates": p.learner_updates(),
                "labels_used": c.labels_used,
                "labels_zenoh": c.labels_zenoh,
                "learn_skipped": c.learn_skipped,
                "last_loss": None if math.isnan(c.last_loss) else c.last_loss,
                "replay_size": len(unit.learner.buffer),
            },
            "model_version": p.model_version(),
            "checkpoint": {
                "restore": self.restore_status,
                "restore_failed": self.restore_failed,
                "reasons": self.restore_reasons,
                "saved": self.writer.saved if self.writer else 0,
                "failed": self.writer.failed if self.writer else 0,
                "last_error": self.writer.last_error if self.writer else "",
            },
            "tick_errors": c.tick_errors,
            "recording": self.recorder.status() if self.recorder is not None else None,
        }

    def _maybe_status(self, t: float) -> None:
        if t - self._last_status_t < 1.0:
            return
        self._last_status_t = t
        if self.outputs is not None:
            self.outputs.publish_status(self.status())
        d = self.last_decision
        if d is not None:
            text = f"{d.terrain} ({d.source}); faults: {','.join(d.faults) or 'none'}"
            self.notifier.status(text)

    # --- running -------------------------------------------------------------------------------------

    def run(
        self,
        stop: StopFlag | None = None,
        n_ticks: int | None = None,
        on_tick: Callable[[int, float, Decision], None] | None = None,
    ) -> dict[str, Any]:
        """Run the fixed-rate loop until ``stop`` is set or ``n_ticks`` ran; returns the timing summary.

        ``on_tick(k, t, decision)`` runs after each tick (the demo's display; keep it short).
        """

        def timed_tick(k: int, t: float) -> None:
            misses = self.loop.stats.misses
            self.misses_in_row = self.misses_in_row + 1 if misses > self._misses_before else 0
            self._misses_before = misses
            d = self.tick(k, t)
            if on_tick is not None:
                on_tick(k, t, d)

        self._in_loop = True
        ahead = hasattr(self.ingest, "drain") or self.config.loop.warm_up
        prepare = self._prepare if ahead else None
        try:
            self.loop.run(
                timed_tick, stop=stop, n_ticks=n_ticks, prepare=prepare, prepare_s=self.config.loop.prepare_s
            )
        finally:
            self._in_loop = False
        return self.loop.stats.summary()

    def _prepare(self) -> None:
        """Before the deadline: decode the frames received so far, then (``loop.warm_up``) run the
        tick's read-only inference stages and safety checks on the last inputs, ``loop.warm_up_passes``
        times (:meth:`Pipeline.warm`, :meth:`Decider.warm`), so the tick finds them in the CPU's caches
        (docs/method.md §9). Never raises into the loop."""
        if hasattr(self.ingest, "drain"):
            try:
                self.ingest.drain()
            except Exception as err:
                self.counters.tick_errors += 1
                log.exception("ingest drain failed before a tick: %s", err)
        if self.config.loop.warm_up:
            try:
                for _ in range(self.config.loop.warm_up_passes):
                    self.pipeline.warm()
                    self.decider.warm()
            except Exception as err:
                self.counters.tick_errors += 1
                log.exception("cache warm-up failed before a tick: %s", err)

    def close(self) -> None:
        """STOPPING, final checkpoint, then release the bus (and finish the recording)."""
        self.notifier.stopping()
        if self.recorder is not None:
            self.recorder.close()
        if self.writer is not None:
            self.writer.save_now(self.pipeline.state_arrays(), self.checkpoint_meta())
            self.writer.close()
        self.ingest.close()


def state_directory(config: Config) -> Path:
    """``checkpoint.directory``, else systemd's ``$STATE_DIRECTORY``, else ``./state``."""
    import os

    if config.checkpoint.directory:
        return Path(config.checkpoint.directory)
    env = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    return Path(env) if env else Path("state")
