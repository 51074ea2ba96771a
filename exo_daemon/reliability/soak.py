"""``exo-daemon soak --minutes N [--json PATH]``: the long real-time run (docs/reliability.md, "Soak").

The demo's assembly (:class:`~exo_daemon.daemon.demo.SimRig`: firmware_sim on a python-can virtual bus →
the daemon's real 33 Hz loop with learning on every tick → Zenoh on loopback) plus checkpoints written by
the writer thread, random faults from a seeded schedule (one at a time, each followed by a quiet gap
longer than ``safety.recovery_s``) and a busy-loop process pinned to the other core (the loop thread
has the first to itself, as deployed and as the real-time benchmark runs it: the nodes' sender, the CAN
notifier, Zenoh and the checkpoint writer share the busy core with the burner). Reports deadline misses, the max tick time, RSS growth
(VmRSS after warm-up and at the end) and the faults injected, seen (one of the kind's reason codes
raised during the window) and recovered (those codes cleared before the next fault).

``minutes`` is the measured part; a warm-up runs first (75 s for runs of 5 min or more) so that the
model has trained and the first checkpoint is written: the checkpoint writer thread's malloc arena
takes about 9 MB once, on its first saves (flat afterwards), which is start-up, not growth.
"""

from __future__ import annotations

import gc
import math
import multiprocessing
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from exo_daemon.daemon.checkpoint import CheckpointStore
from exo_daemon.daemon.demo import SimRig
from exo_daemon.daemon.service import CheckpointWriter
from exo_daemon.decision import Decision
from exo_daemon.runtime import flushed_denormals

from .burn import burn

RSS_LIMIT_MB = 5.0
LONG_WARMUP_S = 75.0  # runs of 5 min or more: past 500 learner updates and the first checkpoint (60 s)
SEEN_SLACK_S = 0.5  # a fault's codes may appear this long after its window (age thresholds)
SENSOR_NODES = ("EMG_L", "EMG_R", "INSOLE_L", "INSOLE_R", "GONIOMETER_L", "GONIOMETER_R")
MESSAGES = ("EMG_L_1", "EMG_R_2", "INSOLE_L_2", "INSOLE_R_3", "GONIOMETER_L_1", "GONIOMETER_R_1")
SIGNALS = ("emg_l_ta", "emg_r_sol", "insole_l_heel_med", "insole_r_met1", "knee_l", "knee_r")
STALE, COUNTER, FRAME = "CHANNEL_STALE", "CAN_COUNTER_ERRORS", "CAN_FRAME_ERRORS"
# kind: (fault text with {node}/{message}/{signal}, reason codes that count as seen, duration range s)
FAULT_KINDS: dict[str, tuple[str, frozenset[str], tuple[float, float]]] = {
    "drop": ("drop:rate=0.3", frozenset({COUNTER, STALE}), (1.0, 3.0)),
    "dead": ("dead:node={node}", frozenset({STALE}), (1.0, 3.0)),
    "stuck": ("stuck:signal={signal}", frozenset({STALE}), (3.0, 4.0)),
    "nan": ("nan:signal={signal}", frozenset({"VALUE_NAN"}), (1.0, 3.0)),
    "range": ("range:signal={signal}", frozenset({"VALUE_OUT_OF_RANGE"}), (1.0, 3.0)),
    "counter_jump": ("counter_jump:message={message}", frozenset({COUNTER}), (0.1, 0.1)),
    "duplicate": ("duplicate:rate=1", frozenset({COUNTER}), (1.0, 3.0)),
    "corrupt": ("corrupt:message={message}", frozenset({FRAME}), (1.0, 3.0)),
    "reset": ("reset:node={node}", frozenset({"CAN_NODE_RESET", STALE}), (0.05, 0.3)),
    "flood": ("flood:count=210,id=0x001", frozenset({FRAME, "CAN_RX_OVERRUN"}), (1.0, 3.0)),
}


@dataclass(frozen=True, slots=True)
class Window:
    """One scheduled fault: seconds from the start of the run."""

    kind: str
    text: str
    start: float
    end: float
    codes: frozenset[str]


def fault_schedule(seed: int, first_s: float, last_s: float, gap_s: tuple[float, float]) -> list[Window]:
    """Faults one after another from ``first_s`` to ``last_s``, kinds and targets drawn from ``seed``."""
    rng = np.random.default_rng([seed, 0x50A4])
    kinds = sorted(FAULT_KINDS)
    out: list[Window] = []
    t = first_s
    while True:
        kind = kinds[int(rng.integers(len(kinds)))]
        template, codes, (lo, hi) = FAULT_KINDS[kind]
        duration = float(rng.uniform(lo, hi))
        if t + duration > last_s:
            return out
        text = template.format(
            node=SENSOR_NODES[int(rng.integers(len(SENSOR_NODES)))],
            message=MESSAGES[int(rng.integers(len(MESSAGES)))],
            signal=SIGNALS[int(rng.integers(len(SIGNALS)))],
        )
        out.append(Window(kind, text, t, t + duration, codes))
        t += duration + float(rng.uniform(*gap_s))


def vm_rss_mb() -> float:
    """This process's resident set (VmRSS from /proc/self/status), MB."""
    for line in Path("/proc/self/status").read_text(encoding="ascii").splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


class _SoakRig(SimRig):
    """SimRig that notes (monotonic time) when each fault window starts and ends on the sim's side."""

    def __init__(self, seconds: float, windows: list[Window], epoch: float) -> None:
        texts = tuple(f"{w.text},start={epoch + w.start!r},duration={w.end - w.start!r}" for w in windows)
        super().__init__(seconds, faults=texts)
        self.windows, self.epoch = windows, epoch
        self.began = [math.nan] * len(windows)
        self.ended = [math.nan] * len(windows)

    def _frames(self) -> Iterator[list[can.Message]]:
        i = 0
        for msgs in super()._frames():
            if msgs and i < len(self.windows):  # frames carry sim time: epoch-based, as the faults
                rel = msgs[0].timestamp - self.epoch
                w = self.windows[i]
                if math.isnan(self.began[i]) and rel >= w.start:
                    self.began[i] = time.monotonic()
                if rel >= w.end:
                    self.ended[i] = time.monotonic()
                    i += 1
            yield msgs


class _Tracker:
    """Per tick, O(1): was the current window's fault seen, and did it clear before the next one?"""

    def __init__(self, rig: _SoakRig) -> None:
        self.rig = rig
        n = len(rig.windows)
        self.seen, self.recovered = [False] * n, [False] * n
        self.i = -1

    def __call__(self, t: float, d: Decision) -> None:
        rig = self.rig
        while self.i + 1 < len(rig.windows) and t >= rig.began[self.i + 1]:  # NaN compares False
            self.i += 1
        if self.i < 0:
            return
        i, end = self.i, rig.ended[self.i]
        active = not rig.windows[i].codes.isdisjoint(d.faults)
        if active and not t > end + SEEN_SLACK_S:
            self.seen[i] = True
        elif not active and t > end and self.seen[i]:
            self.recovered[i] = True


def _other_core() -> tuple[int | None, int | None]:
    cpus = sorted(os.sched_getaffinity(0))
    return (cpus[0], cpus[-1]) if len(cpus) > 1 else (None, None)


@flushed_denormals()
def run_soak(minutes: float, seed: int = 0, busy: bool = True) -> dict[str, Any]:
    """Run the soak for ``minutes`` of real time; the figures as a JSON-able dict."""
    from exo_daemon.daemon.rt import limit_malloc_arenas, move_other_threads
    from exo_daemon.runtime import single_threaded_math

    single_threaded_math()
    limit_malloc_arenas()  # before the rig starts its threads, as run_service does
    measured = minutes * 60.0
    warmup = LONG_WARMUP_S if measured >= 300.0 else max(2.0, 0.2 * measured)
    seconds = warmup + measured
    windows = fault_schedule(seed, warmup + 1.0, seconds - 2.0, gap_s=(2.5, 5.0))
    rig = _SoakRig(seconds, windows, epoch=time.time())
    state = tempfile.TemporaryDirectory(prefix="exo-soak-")
    rig.daemon.store = CheckpointStore(state.name, keep=rig.config.checkpoint.keep)
    rig.daemon.writer = CheckpointWriter(rig.daemon.store)
    loop_cpu, busy_cpu = _other_core() if busy else (None, None)
    cpus = os.sched_getaffinity(0)
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    burner = ctx.Process(target=burn, args=(stop, busy_cpu), daemon=True) if busy else None
    tracker = _Tracker(rig)
    rss: dict[str, float] = {"start": math.nan, "max": 0.0}
    next_rss = [math.inf]

    def on_tick(k: int, t: float, d: Decision) -> None:
        tracker(t, d)
        if math.isnan(rss["start"]) and rig.elapsed(t) >= warmup:
            rss["start"] = rss["max"] = vm_rss_mb()
            next_rss[0] = t + 10.0
        elif t >= next_rss[0]:
            rss["max"] = max(rss["max"], vm_rss_mb())
            next_rss[0] = t + 10.0

    if burner is not None:
        burner.start()
    gc.collect()
    gc.freeze()
    try:
        timing = rig.run(on_tick=on_tick, loop_cpu=loop_cpu)  # the loop alone on its CPU, as deployed
        rss_end = vm_rss_mb()
    finally:
        gc.unfreeze()
        stop.set()
        if burner is not None:
            burner.join(5.0)
            if burner.is_alive():
                burner.terminate()
        writer = rig.daemon.writer
        rig.close()
        os.sched_setaffinity(0, cpus)
        move_other_threads(set(cpus))
        state.cleanup()
    pipe = rig.daemon.pipeline
    injected = [i for i, b in enumerate(rig.began) if not math.isnan(b)]
    by_kind: dict[str, list[int]] = {}
    for i in injected:
        row = by_kind.setdefault(windows[i].kind, [0, 0, 0])
        row[0] += 1
        row[1] += int(tracker.seen[i])
        row[2] += int(tracker.recovered[i])
    growth = rss_end - rss["start"]
    return {
        "minutes": minutes,
        "seed": seed,
        "rate_hz": rig.config.loop.rate_hz,
        "ticks": int(timing["ticks"]),
        "misses": int(timing["misses"]),
        "late_ticks": int(timing["late_ticks"]),
        "skipped_periods": int(timing["skipped_periods"]),
        "max_tick_ms": round(float(timing["work_max_ms"]), 3),
        "p50_tick_ms": round(float(timing["work_p50_ms"]), 3),
        "p99_tick_ms": round(float(timing["work_p99_ms"]), 3),
        "warmup_s": warmup,
        "measured_s": measured,
        "rss_start_mb": round(rss["start"], 2),
        "rss_end_mb": round(rss_end, 2),
        "rss_max_mb": round(max(rss["max"], rss_end), 2),
        "rss_growth_mb": round(growth, 2),
        "rss_limit_mb": RSS_LIMIT_MB,
        "rss_ok": bool(growth <= RSS_LIMIT_MB),
        "faults": {
            "injected": len(injected),
            "seen": sum(tracker.seen[i] for i in injected),
            "recovered": sum(tracker.recovered[i] for i in injected),
            "by_kind": by_kind,
        },
        "fault_ticks": dict(rig.daemon.counters.faults_seen),
        "learner_updates": pipe.learner_updates(),
        "model_version": pipe.model_version(),
        "tick_errors": rig.daemon.counters.tick_errors,
        "checkpoints": {"saved": writer.saved if writer else 0, "failed": writer.failed if writer else 0},
        "loop_cpu": loop_cpu,
        "busy_cpu": busy_cpu,
    }


def format_soak(s: dict[str, Any]) -> str:
    """A short human summary."""
    f = s["faults"]
    return (
        f"soak {s['minutes']:g} min: {s['ticks']} ticks, {s['misses']} misses, max tick {s['max_tick_ms']:.2f} ms "
        f"(p99 {s['p99_tick_ms']:.2f}); RSS {s['rss_start_mb']:.1f} → {s['rss_end_mb']:.1f} MB "
        f"({s['rss_growth_mb']:+.2f} MB, limit {s['rss_limit_mb']:g}: {'met' if s['rss_ok'] else 'NOT met'}); "
        f"faults injected {f['injected']}, seen {f['seen']}, recovered {f['recovered']}; "
        f"{s['learner_updates']} learner updates, {s['tick_errors']} tick errors"
    )
