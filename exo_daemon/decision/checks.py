"""The named fault checks: one small class per reason code (docs/method.md §8).

A check is called once per tick with the tick time, the sample set, the pipeline's result (``None`` if the
pipeline produced none) and the loop's own facts. It returns ``None`` when healthy, else a short detail
string saying why; the reason code is its ``code``. Checks never read a clock: time is passed in.
Latching and recovery are the monitor's job (:mod:`.safety`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from exo_daemon.config import Config, SafetyConfig
from exo_daemon.sample_set import SampleSet

if TYPE_CHECKING:  # the pipeline pulls in torch; only its type is needed here
    from exo_daemon.pipeline import TickResult

BoolArray = NDArray[np.bool_]
BUS_STATES_OK = ("active", "passive")
BUS_STATES_OFF = ("bus_off", "down")


@dataclass(frozen=True, slots=True)
class LoopFacts:
    """What only the daemon loop knows, passed in each tick.

    ``checkpoint_restore_failed``: checkpoints existed but none could be restored (or applied), so the
    model started fresh. Falling back to the previous checkpoint is not a failure.
    """

    deadline_misses_in_row: int = 0
    learner_updates: int = 0
    checkpoint_restore_failed: bool = False


class Check(Protocol):
    """A named fault check."""

    code: str

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None: ...


def _names(names: tuple[str, ...], mask: BoolArray, what: str, limit: int = 3) -> str:
    """``"emg_l_ta, knee_l (+2 more) <what>"`` for the channels set in ``mask``."""
    idx = np.flatnonzero(mask)
    shown = ", ".join(names[i] for i in idx[:limit])
    more = f" (+{idx.size - limit} more)" if idx.size > limit else ""
    return f"{shown}{more} {what}"


class _ChannelCheck:
    """Base for per-channel checks: the montage's names and ranges, and a shape guard."""

    code = ""

    def __init__(self, config: Config) -> None:
        signals = config.montage.signals
        self.names = tuple(s.name for s in signals)
        self.n = len(signals)

    def shape_ok(self, s: SampleSet) -> bool:
        return bool(np.shape(s.values) == (self.n,) and np.shape(s.age_s) == (self.n,))


class ChannelMissing(_ChannelCheck):
    """A channel has never delivered a valid value (age ``inf``), or the sample set lacks channels."""

    code = "CHANNEL_MISSING"

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if not self.shape_ok(s):
            return (
                f"sample set has {np.shape(s.values)} values, {np.shape(s.age_s)} ages; montage has {self.n}"
            )
        missing = s.age_s == math.inf
        return _names(self.names, missing, "never received") if missing.any() else None


class ChannelStale(_ChannelCheck):
    """Stale: no valid value within ``max_age_s`` (late), or a value bit-identical for over ``stuck_s``.

    docs/method.md §8: a stale sensor is one whose value has not changed or arrived in time. Time since the
    last change comes from the sample set's ``unchanged_s`` when ingest provides it, else it is tracked here.
    """

    code = "CHANNEL_STALE"

    def __init__(self, config: Config) -> None:
        super().__init__(config)
        self.max_age_s = config.safety.max_age_s
        self.stuck_s = config.safety.stuck_s
        self._last = np.full(self.n, np.nan)
        self._changed_at = np.zeros(self.n)
        self._started = False

    def _unchanged_s(self, t: float, s: SampleSet) -> NDArray[np.float64]:
        given = getattr(s, "unchanged_s", None)
        if given is not None and np.shape(given) == (self.n,):
            return np.asarray(given, dtype=np.float64)
        if not self._started:
            self._changed_at.fill(t)
            self._started = True
        changed = s.values != self._last  # NaN never equals: a NaN channel is never "stuck"
        self._changed_at[changed] = t
        np.copyto(self._last, s.values)
        return t - self._changed_at

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if not self.shape_ok(s):
            return None  # reported by CHANNEL_MISSING
        age = s.age_s
        unchanged = self._unchanged_s(t, s)
        fresh = age <= self.max_age_s  # NaN age counts as late
        if not fresh.all():
            late = ~fresh & (age != math.inf)  # never received: CHANNEL_MISSING's
            if late.any():
                return _names(self.names, late, f"older than {self.max_age_s} s")
        if self.stuck_s > 0.0:
            stuck = unchanged > self.stuck_s
            if stuck.any():
                stuck &= (age != math.inf) & np.isfinite(s.values)
                if stuck.any():
                    return _names(self.names, stuck, f"unchanged for over {self.stuck_s} s (stuck)")
        return None


class RateCounter:
    """Events over a sliding time window; allocates only when events occur.

    It fires on a tick that brings new events while the window holds more than ``max_count``, so the
    fault's clear time runs from the last offending event (not from when the window empties).
    """

    def __init__(self, window_s: float, max_count: int) -> None:
        self.window_s = window_s
        self.max_count = max_count
        self._events: deque[tuple[float, int]] = deque()
        self.total = 0

    def add(self, t: float, count: int) -> bool:
        """Record ``count`` events at ``t``; True when they bring the window's total over ``max_count``."""
        if count > 0:
            self._events.append((t, count))
            self.total += count
        while self._events and t - self._events[0][0] >= self.window_s:
            self.total -= self._events.popleft()[1]
        return count > 0 and self.total > self.max_count


class ValueNaN(_ChannelCheck):
    """A received channel holds a non-finite value, or a node marked values invalid this tick."""

    code = "VALUE_NAN"

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        invalid = int(getattr(s.health, "invalid_values", 0))
        if invalid > 0:
            return f"{invalid} value(s) sent as invalid"
        if not self.shape_ok(s):
            return None
        finite = np.isfinite(s.values)
        if finite.all():
            return None
        bad = ~finite & (s.age_s != math.inf)
        return _names(self.names, bad, "not finite") if bad.any() else None


class ValueOutOfRange(_ChannelCheck):
    """A value outside its physical range (± ``range_margin``), or ingest dropped too many such values."""

    code = "VALUE_OUT_OF_RANGE"

    def __init__(self, config: Config) -> None:
        super().__init__(config)
        margin = config.safety.range_margin
        signals = config.montage.signals
        self.lo = np.array([sg.min - margin * (sg.max - sg.min) for sg in signals])
        self.hi = np.array([sg.max + margin * (sg.max - sg.min) for sg in signals])
        self.dropped = RateCounter(config.safety.rate_window_s, config.safety.max_out_of_range)

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if self.dropped.add(t, int(s.health.out_of_range)):
            return f"{self.dropped.total} out-of-range value(s) dropped in {self.dropped.window_s} s"
        if not self.shape_ok(s):
            return None
        v = s.values
        inside = (v >= self.lo) & (v <= self.hi)  # False for NaN
        if inside.all():
            return None
        bad = ~inside & np.isfinite(v)  # non-finite: VALUE_NAN's
        return _names(self.names, bad, "outside the physical range") if bad.any() else None


class CANBusOff:
    """The bus is off or down (or reports a state this code does not know: fail closed)."""

    code = "CAN_BUS_OFF"

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        state = s.health.bus_state
        return None if state in BUS_STATES_OK else f"bus state {state!r}"


class CANBusError:
    """Too many CAN error frames in the window, or the controller is error-passive (if configured)."""

    code = "CAN_BUS_ERROR"

    def __init__(self, safety: SafetyConfig) -> None:
        self.passive_is_fault = safety.bus_passive_is_fault
        self.frames = RateCounter(safety.rate_window_s, safety.max_error_frames)

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if self.frames.add(t, int(s.health.error_frames)):
            return f"{self.frames.total} error frame(s) in {self.frames.window_s} s"
        if self.passive_is_fault and s.health.bus_state == "passive":
            return "controller is error-passive"
        return None


class _HealthRate:
    """Base for checks that count bus-health counters over the rate window."""

    code = ""
    what = ""

    def __init__(self, window_s: float, max_count: int) -> None:
        self.counter = RateCounter(window_s, max_count)

    def count(self, s: SampleSet) -> int:
        raise NotImplementedError

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if self.counter.add(t, self.count(s)):
            return f"{self.counter.total} {self.what} in {self.counter.window_s} s"
        return None


class CANCounterErrors(_HealthRate):
    """Frames lost or repeated, from the rolling frame counter (gaps + duplicates)."""

    code = "CAN_COUNTER_ERRORS"
    what = "counter gap(s)/duplicate(s)"

    def count(self, s: SampleSet) -> int:
        return int(s.health.counter_gaps) + int(s.health.duplicates)


class CANFrameErrors(_HealthRate):
    """Frames that failed their CRC or could not be decoded."""

    code = "CAN_FRAME_ERRORS"
    what = "checksum/decode error(s)"

    def count(self, s: SampleSet) -> int:
        return int(s.health.checksum_errors) + int(s.health.decode_errors)


class CANRxOverrun(_HealthRate):
    """Frames dropped because the bounded receive queue was full."""

    code = "CAN_RX_OVERRUN"
    what = "frame(s) dropped by the receive queue"

    def count(self, s: SampleSet) -> int:
        return int(s.health.dropped_rx)


class CANNodeReset:
    """A sensor node restarted this tick (its filters and counters start over)."""

    code = "CAN_NODE_RESET"

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        n = int(s.health.node_resets)
        return f"{n} node reset(s)" if n > 0 else None


class DeadlineMisses:
    """The loop missed ``max_deadline_misses`` deadlines in a row."""

    code = "DEADLINE_MISSES"

    def __init__(self, safety: SafetyConfig) -> None:
        self.max_in_row = safety.max_deadline_misses

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        n = f.deadline_misses_in_row
        return f"{n} deadline misses in a row" if n >= self.max_in_row else None


class ModelUntrained:
    """Too few learner updates, or the deployed int8 net is an older build than ``min_model_version``."""

    code = "MODEL_UNTRAINED"

    def __init__(self, safety: SafetyConfig) -> None:
        self.min_updates = safety.min_learner_updates
        self.min_version = safety.min_model_version

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if f.learner_updates < self.min_updates:
            return f"{f.learner_updates} learner updates < {self.min_updates}"
        if r is not None and r.model_version < self.min_version:
            return f"model version {r.model_version} < {self.min_version}"
        return None


class CheckpointRestoreFailed:
    """The checkpoint restore failed; held until the fresh model has ``min_learner_updates`` updates."""

    code = "CHECKPOINT_RESTORE_FAILED"

    def __init__(self, safety: SafetyConfig) -> None:
        self.min_updates = safety.min_learner_updates

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if f.checkpoint_restore_failed and f.learner_updates < self.min_updates:
            return f"restore failed; retrained {f.learner_updates}/{self.min_updates} updates"
        return None


def policy_vote(r: TickResult | None, n_terrains: int) -> tuple[int, float] | None:
    """The policy's (terrain, confidence) if its output is well-formed, else ``None``."""
    if r is None or not 0 <= r.terrain < n_terrains or not 0.0 <= r.confidence <= 1.0:
        return None
    probs = r.probs
    if np.shape(probs) != (n_terrains,) or not np.isfinite(probs).all():
        return None
    return r.terrain, float(r.confidence)


class PolicyOutputInvalid:
    """No pipeline result this tick, or probabilities / terrain / confidence malformed or non-finite."""

    code = "POLICY_OUTPUT_INVALID"

    def __init__(self, n_terrains: int) -> None:
        self.n_terrains = n_terrains

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if r is None:
            return "no pipeline result"
        if policy_vote(r, self.n_terrains) is None:
            return f"malformed output (terrain {r.terrain!r}, confidence {r.confidence!r})"
        return None


def fresh_selection(s: SampleSet, window_s: float) -> bool:
    """True when the sample set carries a manual selection at most ``window_s`` old."""
    age = s.mode_selection_age_s
    return s.mode_selection is not None and math.isfinite(age) and 0.0 <= age <= window_s


class ManualSelectionInvalid:
    """A fresh manual selection that is not a terrain index: the user's intent is unknown."""

    code = "MANUAL_SELECTION_INVALID"

    def __init__(self, n_terrains: int, window_s: float) -> None:
        self.n_terrains = n_terrains
        self.window_s = window_s

    def __call__(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> str | None:
        if not fresh_selection(s, self.window_s):
            return None
        sel = s.mode_selection
        if isinstance(sel, int | np.integer) and not isinstance(sel, bool) and 0 <= sel < self.n_terrains:
            return None
        return f"selection {sel!r} is not a terrain index in [0, {self.n_terrains})"


def build_checks(config: Config) -> tuple[Check, ...]:
    """Every check, in :data:`~exo_daemon.config.FAULT_CODES` order, minus ``safety.disabled``."""
    sc = config.safety
    n_terrains = len(config.terrains)
    checks: tuple[Check, ...] = (
        ChannelMissing(config),
        ChannelStale(config),
        ValueNaN(config),
        ValueOutOfRange(config),
        CANBusOff(),
        CANBusError(sc),
        CANCounterErrors(sc.rate_window_s, sc.max_counter_errors),
        CANFrameErrors(sc.rate_window_s, sc.max_frame_errors),
        CANRxOverrun(sc.rate_window_s, sc.max_dropped_rx),
        CANNodeReset(),
        DeadlineMisses(sc),
        ModelUntrained(sc),
        CheckpointRestoreFailed(sc),
        PolicyOutputInvalid(n_terrains),
        ManualSelectionInvalid(n_terrains, config.decision.manual_window_s),
    )
    return tuple(c for c in checks if c.code not in sc.disabled)
