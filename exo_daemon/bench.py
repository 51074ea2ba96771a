"""``exo-daemon bench``: what the daemon costs on the paper's configuration, each figure beside its target.

The service's cost is measured in the real-time runs (:func:`run_realtime`): the daemon's real 33 Hz
loop, learning from the labels the simulated nodes send, for 120 s idle and 120 s with the other core
busy. Its figures are the CPU share of one core (process CPU time / wall time), the tick's p99 with
learning, the deadline misses and the end-to-end latency. The stages are timed back to back on a
realistic stream (smooth, correlated signals through the real pipeline objects), after a warm-up, with
the garbage collector frozen as the daemon does; stage figures are microseconds (p50/p99), the tick
without learning has a target, the rest is information. The targets: :data:`TARGETS`, docs/method.md §8.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from exo_daemon.config import Config, default_config
from exo_daemon.model import PAPER_MODEL, apply_model, load_model
from exo_daemon.pipeline import Pipeline, Sensed
from exo_daemon.runtime import flushed_denormals, single_threaded_math
from exo_daemon.sample_set import SampleSet

STAGES = (
    "skc", "gvf_update", "policy_int8", "decision_int8", "policy_fp32", "learn_step", "tick", "tick_with_learn"
)  # fmt: skip


def synthetic_stream(config: Config, n: int, seed: int = 0) -> tuple[list[SampleSet], list[int]]:
    """Smooth, correlated gait-like signals in physical units with piecewise-constant terrain labels."""
    rng = np.random.default_rng(seed)
    n_sig = len(config.montage.signals)
    phase = rng.uniform(0, 2 * np.pi, n_sig)
    t = np.arange(n)[:, None] / config.loop.rate_hz
    base = 0.5 + 0.35 * np.sin(2 * np.pi * 1.0 * t + phase) + 0.05 * rng.standard_normal((n, n_sig))
    z = np.clip(base, 0.0, 1.0)
    lo = np.array([s.min for s in config.montage.signals])
    span = np.array([s.max - s.min for s in config.montage.signals])
    values = lo + z * span
    labels = (np.arange(n) // 200) % len(config.terrains)
    sets = [SampleSet.from_values(i / config.loop.rate_hz, values[i]) for i in range(n)]
    return sets, [int(v) for v in labels]


def _percentiles(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e6
    return {"p50": round(float(np.percentile(a, 50)), 1), "p99": round(float(np.percentile(a, 99)), 1)}


def _time(fn: Callable[[int], object], n: int) -> list[float]:
    out = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        out.append(time.perf_counter() - t0)
    return out


@flushed_denormals()
def _started(config: Config, init: str) -> Pipeline:
    """A pipeline as the daemon starts it: from the model ``init`` (docs/models.md), or untrained."""
    pipe = Pipeline(config)
    if init:
        apply_model(pipe, load_model(init))
    return pipe


def _learn_throughput(pipe: Pipeline, sets: list[SampleSet], labels: list[int], warmup: int) -> float:
    """Ticks per second with a label on every tick, after ``warmup`` such ticks."""
    for i in range(warmup):
        pipe.step(sets[i], labels[i])
    t0 = time.perf_counter()
    for i in range(warmup, len(sets)):
        pipe.step(sets[i], labels[i])
    return (len(sets) - warmup) / (time.perf_counter() - t0)


def run_bench(
    config: Config | None = None, n: int = 2000, warmup: int = 300, init: str = PAPER_MODEL
) -> dict[str, Any]:
    """Measure every stage of a pipeline started from ``init`` (empty: untrained); returns the JSON
    document ``exo-daemon bench --json`` writes. ``learn_untrained`` is the throughput with learning of
    an untrained start, whose nets learn every layer (docs/method.md §5), timed on a pipeline of its own
    (None when ``init`` is empty: ``learn`` is then that figure)."""
    config = config or default_config()
    single_threaded_math()
    sets, labels = synthetic_stream(config, warmup + n)
    # First, and dropped before the timed pipeline is made: the daemon holds one pipeline, and so
    # does this process at any time, so the peak RSS is one pipeline's with the bench's own data.
    untrained = _learn_throughput(Pipeline(config), sets, labels, warmup) if init else None
    gc.collect()
    pipe = _started(config, init)
    for i in range(warmup):  # warm-up: fill the GVFs, the replay buffer, the caches
        pipe.step(sets[i], labels[i])
    gc.collect()
    gc.freeze()
    unit = pipe.policies[pipe.deployed]
    stream = sets[warmup:]
    states = np.array([pipe.normalizer(s.values) for s in stream])
    preds = np.array([pipe.gvfs.update(pipe.coder.active(x), x) for x in states])
    actives = [pipe.coder.active(x) for x in states]
    pipe.windows.reset()
    windowed = np.array([pipe.windows(x) for x in states])
    sigs = windowed if unit.windowed else states  # the deployed net's own signals input
    stages: dict[str, list[float]] = {}
    stages["skc"] = _time(lambda i: pipe.coder.active(states[i]), n)
    stages["gvf_update"] = _time(lambda i: pipe.gvfs.update(actives[i], states[i]), n)
    members = [pipe.policies[k] for k in pipe.members[pipe.deployed]]  # one, or an ensemble's (§4)
    stages["policy_int8"] = _time(lambda i: unit.int8.logits(sigs[i], preds[i]), n)  # one net
    sensed = [Sensed(states[i], preds[i], windowed[i]) for i in range(n)]
    stages["decision_int8"] = _time(lambda i: pipe.probs(sensed[i]), n)  # every member, and their mean
    s32 = torch.from_numpy(sigs.astype(np.float32))
    p32 = torch.from_numpy(preds.astype(np.float32))
    with torch.inference_mode():
        stages["policy_fp32"] = _time(lambda i: unit.net(s32[i : i + 1], p32[i : i + 1]), n)

    def learn_tick(i: int) -> None:  # one labelled tick of the deployed net, as Pipeline.observe steps it
        for u, step in zip(members, pipe.member_steps(pipe.deployed), strict=True):
            u.learner.observe(sigs[i], preds[i], labels[i], step=step)

    stages["learn_step"] = _time(learn_tick, n)
    stages["tick"] = _time(lambda i: pipe.step(stream[i]), n)
    stages["tick_with_learn"] = _time(lambda i: pipe.step(stream[i], labels[warmup + i]), n)
    t0 = time.perf_counter()
    for s in stream:
        pipe.step(s)
    no_learn = n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for i, s in enumerate(stream):
        pipe.step(s, labels[warmup + i])
    learn = n / (time.perf_counter() - t0)
    gc.unfreeze()
    return {
        "init": init,
        "stages_us": {k: _percentiles(stages[k]) for k in STAGES},
        "throughput_ticks_per_s": {
            "no_learn": round(no_learn, 1),
            "learn": round(learn, 1),
            "learn_untrained": None if untrained is None else round(untrained, 1),  # measured apart
        },
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
    }


@dataclasses.dataclass(frozen=True)
class Target:
    """A figure of the bench result (``path`` into its JSON document) and the most it may be."""

    key: str
    figure: str
    path: tuple[str, ...]
    limit: float
    unit: str  # "share" (of one core, shown in %), "ms", "µs", "MB" or "" (a count)

    def value(self, result: dict[str, Any]) -> float | None:
        """The measured figure, or None when the part of the bench that measures it did not run."""
        node: Any = result
        for k in self.path:
            if not isinstance(node, dict) or node.get(k) is None:
                return None
            node = node[k]
        return float(node)

    def show(self, v: float) -> str:
        if self.unit == "share":
            return f"{100.0 * v:.1f} %"
        return f"{v:.2f} ms" if self.unit == "ms" else f"{v:.0f} {self.unit}".rstrip()


#: The service's cost, as a wearer's device pays it (docs/method.md §8): the real-time runs learn from
#: every label the nodes send; the tick without learning is timed back to back.
_IDLE, _LOADED = ("realtime", "idle"), ("realtime", "loaded")
TARGETS = (
    Target("cpu_share_idle", "CPU share of one core, learning, idle", (*_IDLE, "cpu_share"), 0.10, "share"),
    Target("cpu_share_loaded", "CPU share of one core, learning, other core busy",
           (*_LOADED, "cpu_share"), 0.10, "share"),
    Target("tick_p99_learn_idle", "tick p99 with learning, idle", (*_IDLE, "work_p99_ms"), 5.0, "ms"),
    Target("tick_p99_learn_loaded", "tick p99 with learning, other core busy",
           (*_LOADED, "work_p99_ms"), 5.0, "ms"),
    Target("tick_p99_no_learn", "tick p99 without learning", ("stages_us", "tick", "p99"), 1000.0, "µs"),
    Target("e2e_p99", "end-to-end p99, tick start to a subscriber", (*_IDLE, "e2e_ms", "p99"), 2.0, "ms"),
    Target("misses_idle", "deadline misses, idle", (*_IDLE, "misses"), 0.0, ""),
    Target("misses_loaded", "deadline misses, other core busy", (*_LOADED, "misses"), 0.0, ""),
    Target("peak_rss", "peak RSS", ("peak_rss_mb",), 400.0, "MB"),
    Target("recorder_cpu_extra", "recorder: CPU share added (recording run − idle run)",
           ("realtime", "recording", "cpu_share_extra"), 0.02, "share"),
    Target("tick_p99_recording", "tick p99 with learning and the recorder, idle",
           ("realtime", "recording", "work_p99_ms"), 5.0, "ms"),
    Target("misses_recording", "deadline misses with the recorder, idle", ("realtime", "recording", "misses"), 0.0, ""),
)  # fmt: skip


def check_targets(result: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target with its measured value and whether it passes (``pass`` None: not measured)."""
    out = []
    for t in TARGETS:
        v = t.value(result)
        out.append(
            {
                "key": t.key,
                "figure": t.figure,
                "value": v,
                "measured": "not run" if v is None else t.show(v),
                "limit": t.limit,
                "target": "≤ " + t.show(t.limit),
                "pass": None if v is None else v <= t.limit,
            }
        )
    return out


def format_table(result: dict[str, Any]) -> str:
    """The human-readable form of a bench result: the targets first, then the figures for information."""
    lines = [f"{'figure':<54}{'measured':>12}{'target':>12}  pass"]
    by_key = {t.key: t for t in TARGETS}
    for row in result.get("targets") or check_targets(result):
        t = by_key[row["key"]]
        v = "not run" if row["value"] is None else t.show(row["value"])
        ok = {True: "pass", False: "FAIL", None: "-"}[row["pass"]]
        lines.append(f"{row['figure']:<54}{v:>12}{row['target']:>12}  {ok}")
    lines.append(f"started from: {result['init'] or 'nothing (untrained)'}")
    lines.append(f"\n{'stage (back to back)':<22}{'p50 µs':>10}{'p99 µs':>10}")
    for k, st in result["stages_us"].items():
        lines.append(f"{k:<22}{st['p50']:>10.1f}{st['p99']:>10.1f}")
    tp = result["throughput_ticks_per_s"]
    untrained = (
        "" if tp["learn_untrained"] is None else f" ({tp['learn_untrained']:.0f} from an untrained start)"
    )
    lines.append(
        f"throughput: {tp['no_learn']:.0f} ticks/s without learning, {tp['learn']:.0f} with{untrained}"
    )
    for name, r in (result.get("realtime") or {}).items():
        busy = (
            "" if r["busy_cpu"] is None else f", cpu {r['busy_cpu']} busy {100.0 * r['busy_cpu_share']:.0f} %"
        )
        lines += [
            f"real time, {name}: {r['seconds']:g} s, {r['ticks']} ticks, {r['misses']} misses, tick p50 / p99 "
            f"{r['work_p50_ms']:.2f} / {r['work_p99_ms']:.2f} ms, {r['labels_used']} labels, "
            f"{r['learn_steps']} learn steps, {r['int8_swaps']} int8 swaps "
            f"({r['misses_after_swap']} missed)",
            f"  CPU {100.0 * r['cpu_share']:.1f} % of one core, the loop's thread "
            f"{100.0 * r['loop_thread_cpu_share']:.1f} % (on cpu {r['loop_cpu']}){busy}",
        ]
        if "e2e_ms" in r:
            e = r["e2e_ms"]
            lines.append(f"  end-to-end: p50 {e['p50']} ms, p99 {e['p99']} ms, of {e['samples']} samples")
        if "recorded_ticks" in r:
            lines.append(f"  recorded {r['recorded_ticks']} ticks ({r['recorder_dropped']} dropped), "
                         f"{r['recorded_bytes_per_min'] / 1e6:.2f} MB a minute")  # fmt: skip
    return "\n".join(lines)


def write_json(result: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(result, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")


def _busy(stop_at: float, cpu: int | None, spinning: Any) -> None:  # pragma: no cover - a child process
    import os

    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    spinning.set()
    x = 0
    while time.monotonic() < stop_at:
        x += 1


def _cpu_seconds_of(pid: int) -> float:
    """CPU time another process of this machine has had, from ``/proc/<pid>/schedstat`` (ns on the CPU)."""
    return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0]) / 1e9


@flushed_denormals()
def run_realtime(
    seconds: float,
    loaded: bool,
    probe_samples: int = 0,
    init: str = PAPER_MODEL,
    config: Config | None = None,
    record: str | Path | None = None,
) -> dict[str, Any]:
    """The daemon's real 33 Hz loop with learning on simulated nodes and real Zenoh (docs/method.md §8),
    on ``config`` (default: the packaged one), started from the model ``init`` (``policy.init``; empty:
    untrained). The nodes send the user's selection with every tick's frames, so the daemon learns as
    it would from a user who labels all the time.

    ``loaded``: a busy process spins on the core the loop is not on (``busy_cpu``; its measured share
    ``busy_cpu_share``). ``probe_samples``: a Zenoh subscriber in another process receives that many
    mode samples; their age since tick start is the end-to-end latency. Re-quantizations (int8 hot
    swaps) are counted with the misses on their ticks.

    ``cpu_share``: this process's CPU time over the wall time, from the end of the first tick to the end
    of the run: the loop, the CAN notifier, Zenoh, the checkpoint writer, and the simulated nodes' sender
    (the bus's stand-in, so the figure errs high); the subscriber and the busy process are other processes.
    ``loop_thread_cpu_share``: the loop's thread alone. ``record``: the session recorder writes into
    that directory (docs/recording.md); its writer thread counts in ``cpu_share``, its files in
    ``recorded_bytes_per_min``.

    As on the device, the loop thread has its core to itself (``configure_realtime(isolate=True)``):
    the nodes' sender, the CAN notifier and Zenoh run on the other, with the probe (the motor
    controller's stand-in). The nodes' frames are made before the run and sent half a period off the
    daemon's deadlines, so the simulator's own work does not share the daemon's interpreter.
    """
    import multiprocessing
    import os

    from exo_daemon.daemon.demo import SimRig
    from exo_daemon.daemon.rt import move_other_threads
    from exo_daemon.zenoh_link.probe import ProbeProcess
    from exo_daemon.zenoh_link.protocol import Keys, decode_mode

    single_threaded_math()
    base = config or default_config()
    rig = SimRig(
        seconds,
        premade=True,
        config=dataclasses.replace(base, policy=dataclasses.replace(base.policy, init=init)),
    )
    cpus = sorted(os.sched_getaffinity(0))
    loop_cpu, other_cpu = (cpus[0], cpus[-1]) if len(cpus) > 1 else (cpus[0], None)
    load = None
    if loaded:
        ctx = multiprocessing.get_context("spawn")
        spinning = ctx.Event()
        load = ctx.Process(
            target=_busy, args=(time.monotonic() + seconds + 90.0, other_cpu, spinning), daemon=True
        )
        load.start()
        if not spinning.wait(60.0):
            raise RuntimeError("the busy process did not start within 60 s")
    probe = (
        ProbeProcess(
            rig.endpoint, Keys(rig.config.zenoh.prefix).mode, probe_samples, seconds + 30.0, cpu=other_cpu
        )
        if probe_samples
        else None
    )
    if probe is not None:
        probe.wait_ready()
        time.sleep(0.5)
    recorder = None
    if record is not None:
        from exo_daemon.recording.recorder import record_daemon

        recorder = record_daemon(rig.daemon, rig.ingest, record)
    pipe = rig.daemon.pipeline
    swaps = {"n": 0, "missed": 0, "version": pipe.model_version(), "misses": 0}
    start: dict[str, float] = {}

    def on_tick(k: int, t: float, d: Any) -> None:
        if not start:  # the window of the CPU share opens after the first tick (start-up excluded)
            start.update(wall=time.monotonic(), process=time.process_time(), thread=time.thread_time())
            start["busy"] = _cpu_seconds_of(load.pid) if load is not None and load.pid else 0.0
        misses = rig.daemon.loop.stats.misses
        if pipe.model_version() != swaps["version"]:  # a swap happened at the end of this tick's learning
            swaps["n"] += 1
            swaps["version"] = pipe.model_version()
            swaps["pending"] = 1
        elif swaps.pop("pending", 0) and misses > swaps["misses"]:
            swaps["missed"] += 1
        swaps["misses"] = misses

    gc.collect()
    gc.freeze()
    try:
        timing = rig.run(on_tick=on_tick, loop_cpu=loop_cpu if other_cpu is not None else None)
        thread_s = time.thread_time() - start["thread"]  # the loop's thread is this one
        process_s = time.process_time() - start["process"]
        busy_s = _cpu_seconds_of(load.pid) - start["busy"] if load is not None and load.pid else 0.0
        wall_s = time.monotonic() - start["wall"]
    finally:
        gc.unfreeze()
        rig.close()
        os.sched_setaffinity(0, set(cpus))
        move_other_threads(set(cpus))  # Zenoh's runtime outlives the session: give it every CPU back
        if load is not None:
            load.terminate()
            load.join(5.0)
    c = rig.daemon.counters
    out: dict[str, Any] = {
        "seconds": seconds,
        "ticks": int(timing["ticks"]),
        "misses": int(timing["misses"]),
        "work_p50_ms": round(float(timing["work_p50_ms"]), 3),
        "work_p99_ms": round(float(timing["work_p99_ms"]), 3),
        "work_max_ms": round(float(timing["work_max_ms"]), 3),
        "cpu_share": round(process_s / wall_s, 4),
        "loop_thread_cpu_share": round(thread_s / wall_s, 4),
        "loop_cpu": loop_cpu if other_cpu is not None else None,
        "busy_cpu": other_cpu if loaded else None,
        "busy_cpu_share": round(busy_s / wall_s, 4) if loaded else None,
        "labels_used": c.labels_used,  # the labels that reached the learner in this run, and
        "learn_steps": c.learn_steps,  # the steps they made (a label lands in each member's replay)
        "learn_skipped": c.learn_skipped,  # those left out: too little of the period remained
        "learner_updates": pipe.learner_updates(),  # the learners' count, the model's own included
        "int8_swaps": swaps["n"],
        "misses_after_swap": swaps["missed"],
    }
    if recorder is not None:  # rig.close() finished its files
        size = sum(p.stat().st_size for p in recorder.files if p.exists())
        out.update(recorded_ticks=recorder.ticks, recorder_dropped=recorder.dropped,
                   recorded_bytes_per_min=round(size / max(wall_s, 1e-9) * 60.0))  # fmt: skip
    if probe is not None:
        received = probe.samples()
        lat = np.array([(t_recv - decode_mode(raw).t_ns) / 1e6 for t_recv, raw in received])
        out["e2e_ms"] = {
            "p50": round(float(np.percentile(lat, 50)), 3) if lat.size else None,
            "p99": round(float(np.percentile(lat, 99)), 3) if lat.size else None,
            "samples": int(lat.size),
        }
    return out


def run_full_bench(
    config: Config | None = None, n: int = 2000, realtime_s: float = 120.0, init: str = PAPER_MODEL
) -> dict[str, Any]:
    """Core stages, then (``realtime_s`` > 0) the real-time runs, idle with the end-to-end latency and
    with the other core busy, each started from the model ``init`` (empty: untrained); then every
    target beside its figure (``targets``, :func:`check_targets`)."""
    result = run_bench(config, n=n, init=init)
    if realtime_s > 0:
        probes = min(2000, int(realtime_s * 30))
        result["realtime"] = {
            "idle": run_realtime(realtime_s, loaded=False, probe_samples=probes, init=init, config=config),
            "loaded": run_realtime(realtime_s, loaded=True, init=init, config=config),
        }
        with tempfile.TemporaryDirectory(prefix="exo-bench-rec-") as d:  # the idle run again, recording
            rec = run_realtime(
                realtime_s, loaded=False, probe_samples=probes, init=init, config=config, record=d
            )
        rec["cpu_share_extra"] = round(rec["cpu_share"] - result["realtime"]["idle"]["cpu_share"], 4)
        result["realtime"]["recording"] = rec
    result["targets"] = check_targets(result)
    return result
