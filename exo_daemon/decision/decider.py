"""The decision of one tick: safety first, then the manual override, then the gated policy.

Precedence, highest first:

1. **Safety.** Any active fault publishes ``safety.safe_mode`` in the same tick (source ``"safe"``).
   A manual selection does *not* override a sensor, bus or loop fault: a user picking a mode while a
   sensor is dead gets the safe mode, and that selection is discarded (not applied when the fault
   clears) — the exo must not change mode by itself seconds later. After recovery the gate starts from
   the safe mode, with the dwell restarted and the policy's count at zero.
   *Model faults* (:data:`MODEL_FAULTS`: untrained model, failed restore, invalid policy output) only
   say the policy must not be trusted; the user's own selection does not depend on it, so while only
   model faults are active a fresh manual selection still applies (source ``"manual"``, the faults
   still reported) — that is how today's exos are driven while the model learns.
2. **Manual.** A fresh selection sets the mode at once and holds it (source ``"manual"``).
3. **Policy**, through the confidence gate (source ``"policy"``), which switches at a foot contact:
   the causal detector (:class:`~exo_daemon.features.contacts.ContactDetector`) runs on every tick's
   sample set (montages without a contact signal keep the gate's plain timing).

The daemon is taken to start in the safe mode: the first decision reports ``switched`` only if it is not
the safe mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from exo_daemon.config import Config
from exo_daemon.features.contacts import ContactDetector, stepless_indices
from exo_daemon.sample_set import SampleSet

if TYPE_CHECKING:  # the pipeline pulls in torch; only its type is needed here
    from exo_daemon.pipeline import TickResult

from .checks import LoopFacts, policy_vote
from .gate import ConfidenceGate
from .safety import NO_FAULTS, SafetyMonitor

Source = Literal["policy", "manual", "safe"]
MODEL_FAULTS = frozenset({"MODEL_UNTRAINED", "CHECKPOINT_RESTORE_FAILED", "POLICY_OUTPUT_INVALID"})
NO_FACTS = LoopFacts()


def safe_mode_index(config: Config) -> int:
    """Index of ``safety.safe_mode`` in ``terrains`` (empty: the first terrain)."""
    name = config.safety.safe_mode
    return config.terrains.index(name) if name else 0


@dataclass(frozen=True, slots=True)
class Decision:
    """The mode to publish this tick and why.

    ``confidence`` is the policy's probability of the published mode (NaN without a usable policy
    output); ``faults`` are the active reason codes and ``details`` say why, one per fault.
    ``at_contact``: a foot made contact on this tick (False without a contact signal); with
    ``switched``, the switch came at a foot contact.
    """

    t: float
    mode: int
    terrain: str
    source: Source
    confidence: float
    faults: tuple[str, ...]
    switched: bool
    details: tuple[str, ...] = ()
    at_contact: bool = False

    @property
    def safe(self) -> bool:
        return self.source == "safe"


class Decider:
    """Safety monitor + confidence gate; call :meth:`decide` once per tick, after the pipeline."""

    def __init__(self, config: Config) -> None:
        self.terrains = config.terrains
        self.safe_mode = safe_mode_index(config)
        self.monitor = SafetyMonitor(config)
        self.gate = ConfidenceGate(
            config.decision, len(config.terrains), self.safe_mode, stepless_indices(config.terrains)
        )
        self.contacts = ContactDetector.from_montage(config.montage, config.loop.rate_hz)
        self._mode = self.safe_mode
        self._last_t = -math.inf
        self._last: tuple[float, SampleSet, TickResult | None, LoopFacts] | None = None

    def warm(self) -> None:
        """The safety checks (the policy output's among them) once more on the last tick's inputs,
        results discarded (:meth:`.safety.SafetyMonitor.warm`; docs/method.md §9). Changes nothing; a
        no-op before the first tick."""
        if self._last is not None:
            self.monitor.warm(*self._last)

    def decide(
        self, tick_time: float, sample_set: SampleSet, result: TickResult | None, facts: LoopFacts = NO_FACTS
    ) -> Decision:
        """Decide the mode at ``tick_time`` (seconds, the loop's clock; ``result`` None if no inference)."""
        if not math.isfinite(tick_time):
            raise ValueError(f"tick_time must be finite; got {tick_time!r}")
        t = max(tick_time, self._last_t)  # a clock that steps back must not reopen a closed dwell or hold
        self._last_t = t
        faults = self.monitor.update(t, sample_set, result, facts)
        self._last = (t, sample_set, result, facts)
        vote = policy_vote(result, len(self.terrains))
        contact = None if self.contacts is None else any(self.contacts.update(sample_set.values))
        source: Source
        if faults and MODEL_FAULTS.issuperset(faults):
            mode, source = self.gate.update(
                t, None, sample_set.mode_selection, sample_set.mode_selection_age_s
            )
            if source != "manual":
                self.gate.force(t, self.safe_mode)
                mode, source = self.safe_mode, "safe"
        elif faults:
            self.gate.force(t, self.safe_mode)
            mode, source = self.safe_mode, "safe"
        else:
            mode, source = self.gate.update(
                t, vote, sample_set.mode_selection, sample_set.mode_selection_age_s, contact
            )
        switched = mode != self._mode
        self._mode = mode
        confidence = float(result.probs[mode]) if vote is not None and result is not None else math.nan
        return Decision(
            t=t,
            mode=mode,
            terrain=self.terrains[mode],
            source=source,
            confidence=confidence,
            faults=faults,
            switched=switched,
            details=self.monitor.describe() if faults else NO_FAULTS,
            at_contact=bool(contact),
        )
