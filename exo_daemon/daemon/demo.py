"""``exo-daemon demo``: simulated sensor nodes, the daemon and a Zenoh subscriber, all on loopback.

firmware_sim walks a simulated participant over every terrain, twice, sending frames on a python-can
``virtual`` bus at 33 Hz; the daemon runs its real loop on it and publishes over a Zenoh peer listening
on 127.0.0.1 (multicast scouting off); a second Zenoh session subscribes to the mode like a dashboard
would. The daemon starts from the shipped population model (``packaged:paper_synthetic``, trained on
other simulated participants; docs/models.md), so the participant walking is one it has never seen.
Optionally (``warmup_s``) it first learns, in lockstep, from simulated minutes of the same participant.
Live, at first the user's mode selections reach the daemon (it keeps learning from them); then they
are withheld (:func:`demo_phases`: the withheld part holds :data:`WITHHELD_CHANGES` terrain changes when
the run is long enough), and what is scored, from the tick on which no selection can still reach the
gate or the learner, is the controller deciding alone: the published mode (after the confidence gate),
the int8 net's raw votes, and at the changes the latency, the share decided by the second foot contact
and the false switches per minute (:mod:`exo_daemon.evaluation.transitions`; the contacts are the ones
the decision stage found). The live line shows each switch and whether it came at a foot contact.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from collections import Counter, deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np
import zenoh

from exo_daemon.canbus.ingest import CanIngest
from exo_daemon.config import Config, default_config
from exo_daemon.evaluation.transitions import scored_changes, stepless_indices, transition_metrics
from exo_daemon.model import PAPER_MODEL, ModelError, check_init
from exo_daemon.runtime import flushed_denormals
from exo_daemon.zenoh_link import protocol as P
from exo_daemon.zenoh_link.publisher import ZenohOutputs
from exo_daemon.zenoh_link.session import loopback_endpoint, open_session
from firmware_sim.gait import simulate
from firmware_sim.participant import participant as sim_participant
from firmware_sim.scenario import Scenario, Segment
from firmware_sim.sender import send_ticks
from firmware_sim.session import sim_session

from .clock import RealClock
from .rt import configure_realtime
from .service import Daemon

log = logging.getLogger(__name__)


DEMO_SEGMENT_S = 10.0
DEMO_MODEL = PAPER_MODEL
#: Terrain changes the withheld part of a long enough demo holds.
WITHHELD_CHANGES = 4


def demo_scenario(seconds: float, terrains: tuple[str, ...]) -> Scenario:
    """The terrains in turn, ``DEMO_SEGMENT_S`` each, round after round until ``seconds`` are filled.

    Short segments in rounds let a minute of learning see every terrain several times, so the policy
    that is left alone in the last third has learned them all, not only the latest few.
    """
    n = max(len(terrains), int(-(-seconds // DEMO_SEGMENT_S)))
    return Scenario(
        "demo",
        tuple(Segment(terrains[i % len(terrains)], DEMO_SEGMENT_S) for i in range(n)),
        transition_s=0.5,
    )


def demo_phases(truth: Sequence[int], config: Config, label_max_age_s: float) -> tuple[float, float]:
    """``(labels_until_s, scored_from_s)`` of a demo walking ``truth`` (the terrain per tick).

    The selections stop at ``labels_until_s``; the last one made then still holds the gate for
    ``decision.manual_hold_s`` and reaches the learner while at most ``label_max_age_s`` old, so scoring
    starts one tick after both. The withheld part holds the last :data:`WITHHELD_CHANGES` scored changes
    (:func:`~exo_daemon.evaluation.transitions.scored_changes`), scoring from a second before the first
    of them, if that leaves at least a third of the run labelled; otherwise the selections stop at two
    thirds.
    """
    rate = config.loop.rate_hz
    seconds = len(truth) / rate
    settle = max(config.decision.manual_hold_s, label_max_age_s) + 1.0 / rate
    changes = scored_changes(np.asarray(truth, dtype=np.int64), rate)
    until = seconds * 2.0 / 3.0
    if len(changes) >= WITHHELD_CHANGES:
        first = changes[-WITHHELD_CHANGES][0] / rate - 1.0 - settle
        until = first if first >= seconds / 3.0 else until
    return until, until + settle


class _ModeSubscriber:
    """A dashboard-like subscriber in its own Zenoh session: counts and decodes mode samples."""

    def __init__(self, endpoint: str, prefix: str, n_terrains: int) -> None:
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.n_terrains = n_terrains
        self.received = 0
        self.decode_errors = 0
        self.last: P.ModeMessage | None = None
        self._sub = self.session.declare_subscriber(P.Keys(prefix).mode, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            self.last = P.decode_mode(sample.payload.to_bytes(), self.n_terrains)
            self.received += 1
        except P.ProtocolError:
            self.decode_errors += 1

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


class SimRig:
    """firmware_sim on a private virtual bus → the daemon's real loop → Zenoh on loopback.

    The user's selections reach the daemon until ``labels_until_s`` (then they are withheld, so the
    policy decides on its own). ``truth`` is the simulated terrain now. ``premade`` makes every frame
    before the run (for the benchmark; memory grows with ``seconds``). ``node_phase``: when in the
    daemon's period the nodes send, as a fraction of it (their clocks are not the daemon's; 0 would
    have every frame land exactly at the daemon's deadlines). Used by the demo, the real-time
    benchmark and the soak.
    """

    def __init__(
        self,
        seconds: float,
        participant: int = 0,
        labels_until_s: float = float("inf"),
        faults: tuple[str, ...] = (),
        config: Config | None = None,
        premade: bool = False,
        node_phase: float = 0.5,
        listen: str | None = None,
    ) -> None:
        self.channel = f"exo-sim-{time.monotonic_ns()}"
        self.endpoint = listen or loopback_endpoint()  # the Zenoh endpoint watchers connect to
        base = config or default_config()
        self.config = dataclasses.replace(
            base,
            can=dataclasses.replace(base.can, interface="virtual", channel=self.channel),
            zenoh=dataclasses.replace(
                base.zenoh, mode="peer", listen=(self.endpoint,), connect=(), multicast_scouting=False
            ),
        )
        self.seconds = seconds
        if not 0.0 <= node_phase < 1.0:
            raise ValueError(f"node_phase is a fraction of the period in [0, 1); got {node_phase!r}")
        self.node_delay_s = node_phase / self.config.loop.rate_hz
        self.labels_until_s = labels_until_s
        self.truth = 0
        self.clock = RealClock(self.config.loop.spin_s)
        self._stop = threading.Event()
        self._t_start = 0.0
        # longer than the run: the simulator's walk falls short of its segments' nominal durations
        scenario = demo_scenario(seconds + 2 * DEMO_SEGMENT_S, self.config.terrains)
        self.scenario, self.participant = scenario, participant
        self.session = open_session(self.config.zenoh)  # first: a bad endpoint leaves nothing open
        frames = sim_session(
            scenario, participant, faults=faults, labels="always", config=self.config, t0=time.time()
        )
        # premade: every frame is made before the run, so the simulator's own work (gait model, DBC
        # encoding) does not share the daemon's interpreter while it is measured; the nodes then only send.
        self._session_frames = list(frames) if premade else frames
        self._sim_bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self._sim = threading.Thread(target=self._send, name="firmware-sim", daemon=True)
        self.ingest = CanIngest(self.config)
        holder: dict[str, Daemon] = {}
        self.outputs = ZenohOutputs.from_config(
            self.session,
            self.config,
            health=lambda: holder["d"].status() if "d" in holder else {},
            model_version=lambda: holder["d"].pipeline.model_version() if "d" in holder else 0,
        )
        self.daemon = Daemon(self.config, self.ingest, self.outputs, self.clock)
        holder["d"] = self.daemon

    def truth_timeline(self) -> list[int]:
        """The terrain of each tick the nodes will send: the same walk, simulated alone (no frames)."""
        ticks = simulate(
            self.scenario,
            sim_participant(self.participant),
            self.config.terrains,
            self.config.loop.rate_hz,
            0,
        )
        return [t.terrain for t in ticks]

    def _frames(self) -> Any:
        for tick, msgs in self._session_frames:
            if self._stop.is_set():
                return
            self.truth = tick.terrain
            if self.clock.now() - self._t_start > self.labels_until_s:
                msgs = [m for m in msgs if not _is_mode_select(m)]
            yield msgs

    def _send(self) -> None:
        time.sleep(self.node_delay_s)
        send_ticks(self._sim_bus, self._frames(), self.config.loop.rate_hz)

    def elapsed(self, t: float) -> float:
        return t - self._t_start

    def run(self, on_tick: Any = None, loop_cpu: int | None = None) -> dict[str, Any]:
        """Start the nodes and the daemon; run the real loop for ``seconds``; returns timing.

        ``loop_cpu``: the loop runs alone on that CPU, every other thread (nodes, CAN notifier, Zenoh)
        on the rest, as :func:`~exo_daemon.daemon.rt.configure_realtime` with ``isolate`` does.
        """
        self.daemon.start()
        self._t_start = self.clock.now()
        self._sim.start()
        if loop_cpu is not None:
            configure_realtime((loop_cpu,), None, isolate=True)
        return self.daemon.run(stop=_Deadline(self.clock, self._t_start + self.seconds), on_tick=on_tick)

    def close(self) -> None:
        self._stop.set()
        self._sim.join(timeout=2.0)
        self.daemon.close()
        self.outputs.close()
        self.session.close()
        self._sim_bus.shutdown()


def warm_up(rig: SimRig, seconds: float, participant: int) -> dict[str, Any]:
    """Test-then-train the rig's pipeline on ``seconds`` of the participant's simulated walk, in lockstep.

    The same ``Pipeline.step`` the evaluation runs (no clock, no bus); prints its progress.
    """
    from exo_daemon.evaluation.sources import synthetic_ticks

    pipe = rig.daemon.pipeline
    before = pipe.learner_updates()  # the model's own count
    n = round(seconds * rig.config.loop.rate_hz)
    ticks = synthetic_ticks(f"{participant:02d}", rig.config, max_steps=n) if n > 0 else None
    hits = total = 0
    if ticks is not None:
        every = max(1, ticks.steps // 5)
        t0 = time.monotonic()
        for k, (sample_set, label) in enumerate(ticks):
            r = pipe.step(sample_set, label)
            if label is not None:
                hits, total = hits + int(r.terrain == label), total + 1
            if (k + 1) % every == 0 or k + 1 == ticks.steps:
                print(
                    f"warm-up: {k + 1:5d}/{ticks.steps} ticks of recorded walking learned in "
                    f"{time.monotonic() - t0:4.1f} s; the policy's own votes right so far: {hits / max(total, 1):.0%}",
                    flush=True,
                )
    return {
        "seconds": seconds,
        "ticks": 0 if ticks is None else ticks.steps,
        "prequential_accuracy": _ratio(hits, total),
        "learner_updates": pipe.learner_updates() - before,  # during the warm-up
        "learner_updates_before": before,
    }


@flushed_denormals()
def run_demo(
    seconds: float = 60.0,
    json_path: str | None = None,
    participant: int = 0,
    warmup_s: float = 180.0,
    listen: str | None = None,
    init: str = DEMO_MODEL,
    record: str | None = None,
) -> dict[str, Any]:
    """Start from ``init`` (empty: untrained), warm up (``warmup_s`` simulated seconds in lockstep),
    then run the demo for ``seconds`` of real time; prints live lines and returns the summary.
    ``record``: a directory to record the live run into (docs/recording.md).

    A model ``init`` names that this config cannot use is a :class:`~exo_daemon.model.ModelError`
    before anything starts (never an untrained run that says it started from it).
    """
    if not seconds > 0 or not warmup_s >= 0:
        raise ValueError(f"seconds must be > 0 and warmup_s >= 0; got {seconds!r}, {warmup_s!r}")
    base = default_config()
    config = dataclasses.replace(base, policy=dataclasses.replace(base.policy, init=init))
    if init:
        check_init(init, config)  # the demo's bus is virtual: simulated models are allowed
    rig = SimRig(seconds, participant, labels_until_s=math.inf, listen=listen, config=config)
    walk = rig.truth_timeline()[: round(seconds * rig.config.loop.rate_hz)]
    train_until, scored_from = demo_phases(walk, rig.config, rig.daemon.label_max_age_s)
    rig.labels_until_s = train_until
    print(watch_commands(rig.endpoint, rig.config.zenoh.prefix), flush=True)
    rig.daemon.restore()  # the shipped model first, so the warm-up personalizes it
    if init and rig.daemon.restore_status != "initial_model":
        rig.close()
        raise ModelError(f"model {init}: could not be applied (see the log above); nothing was run")
    warm = warm_up(rig, warmup_s, participant)
    recorder = None
    if record is not None:
        from exo_daemon.recording.recorder import record_daemon

        start = rig.daemon.restore_status + (f" + {warmup_s:g} s warm-up" if warm["ticks"] else "")
        recorder = record_daemon(
            rig.daemon, rig.ingest, record, start=start, participant=f"{participant:02d}"
        )
    terrains = rig.config.terrains
    subscriber = _ModeSubscriber(rig.endpoint, rig.config.zenoh.prefix, len(terrains))
    time.sleep(0.5)  # let the subscriber's session connect
    scored = {"train": [0, 0], "test": [0, 0], "policy": [0, 0], "policy_test": [0, 0]}
    withheld: dict[str, list[int]] = {"truth": [], "mode": [], "contact": []}
    next_print = [1.0]
    pipe = rig.daemon.pipeline

    recent: deque[int] = deque(maxlen=round(5 * rig.config.loop.rate_hz))  # the policy's own votes

    def show(k: int, t: float, d: Any) -> None:
        elapsed = rig.elapsed(t)
        phase = "train" if elapsed <= train_until else "settle" if elapsed < scored_from else "test"
        if phase != "settle":
            scored[phase][0] += int(d.mode == rig.truth)
            scored[phase][1] += 1
        if phase == "test":
            withheld["truth"].append(rig.truth)
            withheld["mode"].append(d.mode)
            withheld["contact"].append(int(d.at_contact))
        if d.switched:
            print(
                f"{elapsed:5.1f}s {phase:6} switch to {d.terrain:<13} ({d.source}) "
                f"{'at a foot contact' if d.at_contact else 'not at a foot contact'}; truth {terrains[rig.truth]}",
                flush=True,
            )
        r = rig.daemon.last_result
        if r is not None:  # test-then-train: the int8 net's vote before this tick's label reached it
            hit = int(r.terrain == rig.truth)
            recent.append(hit)
            scored["policy"][0] += hit
            scored["policy"][1] += 1
            if phase == "test":  # the raw votes, on the same scored ticks
                scored["policy_test"][0] += hit
                scored["policy_test"][1] += 1
        if elapsed >= next_print[0]:
            next_print[0] += 2.0
            conf = 0.0 if d.confidence != d.confidence else d.confidence
            acc = sum(recent) / len(recent) if recent else 0.0
            print(
                f"{elapsed:5.1f}s {phase:6} truth {terrains[rig.truth]:<13} mode {d.terrain:<13} "
                f"({d.source:6} {conf:4.2f})  policy right {acc:4.0%} of the last 5 s  "
                f"updates {pipe.learner_updates():5d}  faults {','.join(d.faults) or '-'}",
                flush=True,
            )

    try:
        timing = rig.run(on_tick=show)
        daemon = rig.daemon
        rate = rig.config.loop.rate_hz
        changes = transition_metrics(
            withheld["mode"], withheld["truth"], rate, withheld["contact"], stepless_indices(terrains)
        )
        summary = {
            "ticks": daemon.counters.ticks,
            "deadline_misses": int(daemon.loop.stats.misses),
            "accuracy": _ratio(*scored["test"]),
            "policy_accuracy_withheld": _ratio(*scored["policy_test"]),
            "transition_latency_s_median": _round(changes["latency_s_median"]),
            "withheld": {
                "labels_until_s": round(train_until, 3),
                "scored_from_s": round(scored_from, 3),
                "ticks": scored["test"][1],
                "majority_share": _ratio(
                    max(Counter(withheld["truth"]).values(), default=0), len(withheld["truth"])
                ),
                "changes": changes["n_changes"],
                "changes_with_contacts": changes["n_changes_with_contacts"],
                "by_second_contact": _round(changes["by_second_contact"]),
                "false_switches_per_min_steady": _round(changes["false_switches_per_min_steady"]),
                "false_switches_per_min_transition": _round(changes["false_switches_per_min_transition"]),
                "switches": int(
                    sum(a != b for a, b in zip(withheld["mode"], withheld["mode"][1:], strict=False))
                ),
                "switches_at_contact": int(
                    sum(
                        a != b and c
                        for a, b, c in zip(
                            withheld["mode"], withheld["mode"][1:], withheld["contact"][1:], strict=False
                        )
                    )
                ),
            },
            "accuracy_while_labelled": _ratio(*scored["train"]),
            "policy_prequential_accuracy": _ratio(*scored["policy"]),
            "init": init,
            "restore": daemon.restore_status,
            "mode_samples_received": subscriber.received,
            "mode_switches": daemon.counters.mode_switches,
            "faults": dict(daemon.counters.faults_seen),
            "learner_updates": pipe.learner_updates(),
            "model_version": pipe.model_version(),
            "warmup": warm,
            "timing": timing,
        }
    finally:  # the Zenoh sessions and the bus close whatever happened (their threads keep a process alive)
        subscriber.close()
        rig.close()
    if recorder is not None:
        files = [str(p) for p in recorder.files]
        summary["recording"] = {**recorder.status(), "files": files}
        print(f"recorded {recorder.ticks} ticks ({recorder.dropped} dropped) into {', '.join(files)}")
    print(_format_summary(summary))
    if json_path:
        Path(json_path).write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {json_path}")
    return summary


def watch_commands(endpoint: str, prefix: str) -> str:
    """What the demo prints first: its Zenoh endpoint and the two commands that watch it."""
    opts = f"--connect {endpoint}" + ("" if prefix == "exo" else f" --prefix {prefix}")
    return (
        f"Zenoh: the daemon listens on {endpoint} (key prefix {prefix}; fix it with --listen ENDPOINT).\n"
        f"Watch it in a terminal:   exo-dashboard {opts}\n"
        f"or in a browser:          exo-dashboard --web {opts}   (then open http://127.0.0.1:8080/)"
    )


def _is_mode_select(msg: can.Message) -> bool:
    from exo_daemon.canbus.dbc import load_database

    global _MODE_ID
    if _MODE_ID is None:
        _MODE_ID = load_database("").get_message_by_name("MODE_SELECT").frame_id
    return bool(msg.arbitration_id == _MODE_ID)


_MODE_ID: int | None = None


class _Deadline:
    def __init__(self, clock: RealClock, t_end: float) -> None:
        self.clock, self.t_end = clock, t_end

    def is_set(self) -> bool:
        return self.clock.now() >= self.t_end


def _ratio(hits: int, n: int) -> float:
    return round(hits / n, 4) if n else 0.0


def _round(v: float) -> float | None:
    """A figure for the JSON summary: None when undefined (NaN)."""
    return None if not math.isfinite(v) else round(float(v), 3)


def _fig(v: float | None, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def _format_summary(s: dict[str, Any]) -> str:
    t, w = s["timing"], s["withheld"]
    by2 = _fig(None if w["by_second_contact"] is None else 100 * w["by_second_contact"], ".0f")
    return (
        f"\nsummary: {s['ticks']} ticks, {s['deadline_misses']} deadline misses, "
        f"tick p50 {t.get('work_p50_ms', 0):.2f} ms / p99 {t.get('work_p99_ms', 0):.2f} ms\n"
        f"  while the user's selections were withheld (scored from {w['scored_from_s']:.1f} s, "
        f"{w['ticks']} ticks, {w['changes']} terrain changes): published mode right {s['accuracy']:.1%}, "
        f"the int8 net's raw votes right {s['policy_accuracy_withheld']:.1%}, median transition "
        f"latency {_fig(s['transition_latency_s_median'], '.2f')} s\n"
        f"  false switches per minute {_fig(w['false_switches_per_min_steady'], '.2f')} in steady state, "
        f"{_fig(w['false_switches_per_min_transition'], '.2f')} within 1 s of a change; changes decided by the "
        f"second foot contact {by2} % (of {w['changes_with_contacts']} with contacts); "
        f"{w['switches_at_contact']} of {w['switches']} switches at a foot contact\n"
        f"  started from: {s['init'] or 'nothing (untrained)'} ({s['restore']})\n"
        f"  mode samples received by the subscriber: {s['mode_samples_received']}, "
        f"mode switches: {s['mode_switches']}, learner updates: {s['learner_updates']}, "
        f"int8 model version: {s['model_version']}\n"
        f"  faults seen (ticks): {s['faults'] or 'none'}"
    )
