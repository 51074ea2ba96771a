"""The session recorder: every CAN frame and every tick's result into MCAP files (docs/recording.md).

The loop thread only collects: :meth:`SessionRecorder.frame` appends a received frame to the tick's list,
:meth:`SessionRecorder.tick` packs the tick (references and small copies) and offers it to a bounded
queue. When the queue is full the tick and its frames are dropped and counted (``status()["dropped"]``,
a log line at most every ``DROP_LOG_S``); the loop never waits. A writer thread encodes (JSON,
:mod:`.schemas`) and writes. Chunks are small (``CHUNK_BYTES``) and handed to the OS as soon as they are
complete, so a killed process leaves a file readable up to its last completed chunk
(:func:`.reader.read_messages`). A file is closed and a new one opened past ``rotate_mb`` or
``rotate_s``; then the oldest files are removed while the directory holds more than ``quota_mb``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import queue
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import can
import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import NDArray

from exo_daemon.config import Config, digest, to_mapping
from exo_daemon.config.schema import RecordingConfig
from exo_daemon.decision.decider import Decision
from exo_daemon.pipeline import TickResult
from exo_daemon.sample_set import BusHealth, SampleSet

from . import schemas as S

log = logging.getLogger(__name__)

CHUNK_BYTES = 32 * 1024  # about a second of the paper montage's session: little is lost to a kill
DROP_LOG_S = 10.0
BATCH_TICKS = 16  # paced: ticks written at one wake-up (half a second: fewer wake-ups, warmer caches)
PACE_MARGIN_S = 0.002  # paced: the writer stops this long before the next tick's preparation
SUFFIX = ".mcap"
PROFILE = S.PROFILE
HEALTH_FIELDS = tuple(f.name for f in dataclasses.fields(BusHealth))


@dataclasses.dataclass(frozen=True, slots=True)
class TickRecord:
    """What the loop hands over for one tick (its arrays are the tick's own, never reused)."""

    index: int  # the daemon's tick count (a dropped tick leaves a gap)
    t: float
    done_t: float
    sample: SampleSet
    state: NDArray[np.float64] | None
    predictions: NDArray[np.float64] | None
    probs: NDArray[np.float32] | None
    decision: Decision
    model_version: int
    learner_updates: int
    misses: int
    misses_in_row: int
    learn_skipped: bool
    frames: tuple[can.Message, ...]


def session_metadata(
    config: Config, model_digest: str, extra: dict[str, str] | None = None
) -> dict[str, str]:
    """The file's ``exo-daemon`` metadata record: digests, the config itself (JSON) and the model."""
    return {
        "config_digest": digest(config),
        "model_digest": model_digest,
        "config": json.dumps(to_mapping(config), sort_keys=True),
        "init": config.policy.init,
        "montage": config.montage.name,
        **(extra or {}),
    }


def recording_directory(config: Config) -> Path:
    """``recording.directory``, else ``$STATE_DIRECTORY/recordings``, else ``./recordings``."""
    if config.recording.directory:
        return Path(config.recording.directory)
    env = os.environ.get("STATE_DIRECTORY", "").split(":")[0]
    return Path(env) / "recordings" if env else Path("recordings")


class _File:
    """One open MCAP file with the session's schemas, channels and metadata."""

    def __init__(self, path: Path, metadata: dict[str, str]) -> None:
        self.path = path
        self.stream: IO[bytes] = open(path, "xb")  # noqa: SIM115 - closed by close()
        self.writer = Writer(self.stream, chunk_size=CHUNK_BYTES, compression=CompressionType.ZSTD)
        self.writer.start(profile=PROFILE, library="exo-daemon")
        self.channels: dict[str, int] = {}
        for topic in S.SCHEMAS:
            sid = self.writer.register_schema(S.SCHEMAS[topic]["title"], "jsonschema", S.schema_bytes(topic))
            self.channels[topic] = self.writer.register_channel(topic, "json", sid)
        self.writer.add_metadata(PROFILE, metadata)
        self.opened = time.monotonic()
        self.stream.flush()

    def add(self, topic: str, t_ns: int, pace: Callable[[], None], record: dict[str, Any]) -> None:
        pace()
        data = json.dumps(record, separators=(",", ":"), allow_nan=False).encode()
        self.writer.add_message(self.channels[topic], log_time=t_ns, data=data, publish_time=t_ns)

    def size(self) -> int:
        return self.stream.tell()

    def close(self) -> None:
        self.writer.finish()
        self.stream.flush()
        os.fsync(self.stream.fileno())
        self.stream.close()


class SessionRecorder:
    """Records one session into ``directory`` (see the module docstring); :meth:`close` finishes it."""

    def __init__(
        self,
        config: Config,
        directory: str | Path,
        metadata: dict[str, str],
        rec: RecordingConfig | None = None,
        paced: bool = False,
    ) -> None:
        self.rec = rec or config.recording
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.names = config.montage.names
        self.terrains = config.terrains
        self.metadata = metadata
        self.session = f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{os.getpid()}"  # unique per process
        self.offset_ns = time.time_ns() - time.monotonic_ns()  # log times on the wall clock (Foxglove)
        self.ticks = 0  # written
        self.dropped = 0
        self.frames_written = 0
        self.files: list[Path] = []
        self.error = ""
        self._frames: list[can.Message] = []
        self._q: queue.Queue[TickRecord | None] = queue.Queue(self.rec.queue_size)
        self._last_drop_log = -math.inf
        self._dropped_logged = 0
        self._part = 0
        self._file: _File | None = None
        self._last_status = -math.inf
        # paced (the real loop, t on the monotonic clock): write only between a tick's end and the next
        # tick's preparation, so the writer never holds the interpreter while the loop works
        self._paced = paced
        self._window = config.loop.prepare_s + PACE_MARGIN_S
        self._period = 1.0 / config.loop.rate_hz
        self._write_until = math.inf
        self._handover = threading.Event()
        self._batch = threading.Event()  # paced: the writer wakes once a batch of ticks is queued
        self._closing = False
        self._open()
        self._thread = threading.Thread(target=self._run, name="session-recorder", daemon=True)
        self._thread.start()

    # --- the loop thread ---------------------------------------------------------------------------

    def frame(self, msg: can.Message) -> None:
        """A frame the ingest just took in (the loop thread; between two ticks)."""
        self._frames.append(msg)

    def tick(
        self,
        t: float,
        sample: SampleSet,
        result: TickResult | None,
        decision: Decision,
        *,
        index: int,
        model_version: int,
        learner_updates: int,
        misses: int,
        misses_in_row: int,
        learn_skipped: bool,
    ) -> bool:
        """Offer one tick to the writer; False (counted) when its queue is full. Never blocks."""
        frames, self._frames = tuple(self._frames), []
        if self.error:  # the writer stopped (a full disk): every tick from now on is a drop
            self.dropped += 1
            return False
        r = result
        record = TickRecord(
            index=index,
            t=t,
            done_t=time.monotonic(),
            sample=sample,
            state=None if r is None else r.state.copy(),
            predictions=None if r is None else r.predictions.copy(),
            probs=None if r is None else r.probs.copy(),
            decision=decision,
            model_version=model_version if r is None else r.model_version,  # the one that decided
            learner_updates=learner_updates,
            misses=misses,
            misses_in_row=misses_in_row,
            learn_skipped=learn_skipped,
            frames=frames,
        )
        if self._paced:
            self._write_until = t + self._period - self._window
            self._handover.set()
        try:
            self._q.put_nowait(record)
            if self._paced and (index % BATCH_TICKS == 0 or self._q.qsize() * 2 >= self.rec.queue_size):
                self._batch.set()
            return True
        except queue.Full:
            self.dropped += 1
            if t - self._last_drop_log >= DROP_LOG_S:
                log.warning(
                    "recording: writer behind, %d tick(s) dropped (%d in all)",
                    self.dropped - self._dropped_logged,
                    self.dropped,
                )
                self._last_drop_log, self._dropped_logged = t, self.dropped
            return False

    def status(self) -> dict[str, Any]:
        """For the daemon's status document."""
        return {
            "ticks": self.ticks,
            "dropped": self.dropped,
            "queued": self._q.qsize(),
            "file": str(self._file.path) if self._file is not None else "",
            "error": self.error,
        }

    # --- the writer thread -------------------------------------------------------------------------

    def _open(self) -> None:
        path = self.directory / f"session-{self.session}-{self._part:03d}{SUFFIX}"
        meta = {**self.metadata, "session": self.session, "part": str(self._part)}
        self._file = _File(path, meta)
        self.files.append(path)
        self._part += 1
        self._enforce_quota()

    def _batch_of_items(self) -> list[TickRecord | None]:
        """Unpaced: the next item. Paced: every queued item, once the loop says a batch is ready."""
        if not self._paced:
            return [self._q.get()]
        self._batch.wait()
        self._batch.clear()
        items: list[TickRecord | None] = []
        while True:
            try:
                items.append(self._q.get_nowait())
            except queue.Empty:
                return items

    def _run(self) -> None:
        while True:
            for item in self._batch_of_items():
                if item is None:
                    return
                try:
                    self._write(item)
                except Exception as err:  # a full disk must not stop the loop; the recording stops
                    self.error = f"{type(err).__name__}: {err}"
                    log.error("recording stopped: %s", self.error)
                    return

    def _pace(self) -> None:
        """Paced: wait for the next tick's hand-over once this period's free window has closed."""
        while self._paced and not self._closing and time.monotonic() > self._write_until:
            self._handover.clear()
            if time.monotonic() <= self._write_until:  # a hand-over came in between
                return
            self._handover.wait(1.0)

    def _write(self, r: TickRecord) -> None:
        f, pace = self._file, self._pace
        assert f is not None
        off = self.offset_ns
        k = r.index
        t_ns = off + round(r.t * 1e9)
        f.add(S.FRAMES, t_ns, pace, {"tick": k, "frames": [S.frame_record(m) for m in r.frames]})
        s, d = r.sample, r.decision
        f.add(
            S.SAMPLES,
            t_ns,
            pace,
            {
                "tick": k,
                "t": s.t,
                "values": S.named(self.names, s.values),
                "health": {k: getattr(s.health, k) for k in HEALTH_FIELDS},
            },
        )
        if r.state is not None and r.predictions is not None and r.probs is not None:
            f.add(
                S.GVF,
                t_ns,
                pace,
                {
                    "tick": k,
                    "state": S.named(self.names, r.state),
                    "predictions": S.numbers(r.predictions),
                },
            )
            f.add(S.PROBS, t_ns, pace, {"tick": k, "probs": S.named(self.terrains, r.probs)})
        f.add(
            S.MODE,
            t_ns,
            pace,
            {
                "tick": k,
                "mode": d.mode,
                "terrain": d.terrain,
                "source": d.source,
                "confidence": S.num(d.confidence),
                "switched": d.switched,
                "model_version": r.model_version,
                "learner_updates": r.learner_updates,
            },
        )
        f.add(
            S.FAULTS,
            t_ns,
            pace,
            {"tick": k, "count": len(d.faults), "faults": list(d.faults), "details": list(d.details)},
        )
        sel = s.mode_selection
        f.add(
            S.SELECTION,
            t_ns,
            pace,
            {
                "tick": k,
                "selection": sel,
                "terrain": None if sel is None else self.terrains[sel],
                "age_s": S.num(s.mode_selection_age_s),
            },
        )
        f.add(
            S.TIMING,
            t_ns,
            pace,
            {
                "tick": k,
                "t": r.t,
                "latency_s": S.num(r.done_t - r.t),
                "frames": len(r.frames),
                "misses": r.misses,
                "misses_in_row": r.misses_in_row,
                "learn_skipped": r.learn_skipped,
            },
        )
        self.ticks += 1
        self.frames_written += len(r.frames)
        if r.t - self._last_status >= 1.0:
            self._last_status = r.t
            f.add(
                S.STATUS,
                t_ns,
                pace,
                {
                    "ticks": self.ticks,
                    "dropped": self.dropped,
                    "frames": self.frames_written,
                    "file": f.path.name,
                    "bytes": f.size(),
                },
            )
        f.stream.flush()  # a completed chunk reaches the OS now (crash consistency)
        if f.size() >= self.rec.rotate_mb * 1e6 or time.monotonic() - f.opened >= self.rec.rotate_s:
            f.close()
            self._open()

    def _enforce_quota(self) -> None:
        """Remove the oldest session files while the directory holds more than ``quota_mb`` (never the open one)."""
        current = self._file.path if self._file is not None else None
        files = sorted(self.directory.glob(f"session-*{SUFFIX}"), key=lambda p: (p.stat().st_mtime, p.name))
        total = sum(p.stat().st_size for p in files)
        for p in files:
            if total <= self.rec.quota_mb * 1e6:
                break
            if p == current:
                continue
            total -= p.stat().st_size
            p.unlink()
            log.info("recording: removed %s (above the %g MB quota)", p, self.rec.quota_mb)

    def close(self) -> None:
        """Write what is queued, finish the file (summary and footer)."""
        self._closing = True
        self._handover.set()
        if self._thread.is_alive():
            self._batch.set()  # a paced writer drains what is queued, so the put below cannot wait long
            self._q.put(None)  # the writer takes it after what is queued
        self._batch.set()
        self._thread.join(timeout=30.0)
        if self._file is not None and not self.error:
            self._file.close()
        self._file = None


def record_daemon(
    daemon: Any, ingest: Any, directory: str | Path | None = None, **extra: str
) -> SessionRecorder:
    """Attach a recorder to a built :class:`~exo_daemon.daemon.service.Daemon` and its ingest (its ``tap``
    sees every frame); ``daemon.close()`` finishes the file. ``directory`` None: :func:`recording_directory`."""
    config = daemon.config
    meta = session_metadata(config, daemon.checkpoint_meta()["config_digest"], extra)
    recorder = SessionRecorder(
        config, directory if directory is not None else recording_directory(config), meta
    )
    daemon.recorder = recorder
    if hasattr(ingest, "tap"):
        ingest.tap = recorder.frame
    log.info("recording the session into %s", recorder.files[0])
    return recorder
