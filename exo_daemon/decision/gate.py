"""The confidence gate: terrain switching with hysteresis and a manual override.

Policy: a tick is *confident* when the policy's top probability reaches ``confidence_threshold``. The mode
switches to a new terrain after ``switch_ticks`` consecutive confident ticks naming that same terrain,
and never sooner than ``min_dwell_s`` after the previous switch (a run that completes inside the dwell
switches as soon as the dwell ends, if it is still unbroken). Any other tick — unconfident, confident in
the current mode, or confident in a different terrain — restarts the count, so alternating confident
candidates never switch (no chattering).

Safe timing (docs/method.md §11): with ``at_contact`` and a foot-contact signal (``contact`` not None),
a switch that is due waits for a foot contact and happens on that tick, the moment the new mode's
assistance is needed; it is dropped if a confident vote for another terrain or for the current mode
comes first (an unconfident tick does not drop it), and it happens without a contact once it has waited
``contact_wait_s`` (the feet at rest: standing, or steps the detector does not see). With
``stepless_at_once``, a switch into or out of a mode without steps (``stepless``: standing, sitting)
does not wait: there is no gait cycle on one side. Without a contact signal the switch happens when
due, as above.

Manual: a fresh selection (at most ``manual_window_s`` old) sets the mode at once and holds it against the
policy for ``manual_hold_s`` from the moment it was made. The policy's run keeps counting during a hold,
so a policy that has disagreed all along may switch as soon as the hold ends.

:meth:`force` puts the gate into a given mode (the safe mode on a fault): counts and holds are dropped,
the dwell restarts, and selections made up to then are discarded, never applied later.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from exo_daemon.config import DecisionConfig

NO_CANDIDATE = -1


class ConfidenceGate:
    """Hysteresis over the policy's terrain votes, plus the manual override. Pure: time is passed in."""

    def __init__(
        self,
        config: DecisionConfig,
        n_terrains: int,
        initial_mode: int,
        stepless: frozenset[int] = frozenset(),
    ) -> None:
        if not 0 <= initial_mode < n_terrains:
            raise ValueError(f"initial_mode {initial_mode} is not a terrain index in [0, {n_terrains})")
        self.config = config
        self.n_terrains = n_terrains
        self.stepless = stepless
        self.mode = initial_mode
        self.candidate = NO_CANDIDATE
        self.count = 0
        self.last_switch_t = -math.inf
        self.pending = NO_CANDIDATE  # a due switch waiting for a foot contact
        self.pending_since = -math.inf
        self.hold_until = -math.inf
        self._discard_until = -math.inf  # selections made at or before this time are ignored

    def _valid_selection(self, selection: object) -> bool:
        return (
            isinstance(selection, int | np.integer)
            and not isinstance(selection, bool)
            and 0 <= int(selection) < self.n_terrains
        )

    def _manual(self, t: float, selection: int | None, age_s: float) -> bool:
        """Apply a fresh, valid selection; True if one applied this tick."""
        c = self.config
        if selection is None or not self._valid_selection(selection):
            return False
        if not (math.isfinite(age_s) and 0.0 <= age_s <= c.manual_window_s):
            return False
        made_at = t - age_s
        if made_at <= self._discard_until:
            return False
        sel = int(selection)
        if sel != self.mode:
            self.mode = sel
            self.last_switch_t = t
        self.hold_until = made_at + c.manual_hold_s
        return True

    def _count(self, terrain: int, confidence: float) -> None:
        confident = confidence >= self.config.confidence_threshold
        if confident and terrain != self.pending:
            self.pending = NO_CANDIDATE  # a confident vote against the waiting switch drops it
        if confident and terrain != self.mode:
            if terrain == self.candidate:
                self.count += 1
            else:
                self.candidate, self.count = terrain, 1
        else:
            self.candidate, self.count = NO_CANDIDATE, 0

    def _switch(self, t: float, terrain: int) -> None:
        self.mode = terrain
        self.last_switch_t = t
        self.candidate, self.count = NO_CANDIDATE, 0
        self.pending = NO_CANDIDATE

    def update(
        self,
        t: float,
        vote: tuple[int, float] | None,
        selection: int | None = None,
        selection_age_s: float = math.inf,
        contact: bool | None = None,
    ) -> tuple[int, Literal["manual", "policy"]]:
        """One tick: the policy's ``vote`` (terrain, confidence; ``None`` = no usable vote), the user's
        latest selection and whether a foot made contact on this tick (``None``: no contact signal).
        Returns ``(mode, source)``, source ``"manual"`` or ``"policy"``."""
        manual = self._manual(t, selection, selection_age_s)
        if vote is None:
            self.candidate, self.count = NO_CANDIDATE, 0
            self.pending = NO_CANDIDATE
        else:
            self._count(*vote)
        if manual or t < self.hold_until:
            self.pending = NO_CANDIDATE
            return self.mode, "manual"
        c = self.config
        if self.count >= c.switch_ticks and t - self.last_switch_t >= c.min_dwell_s:
            stepless = c.stepless_at_once and (self.mode in self.stepless or self.candidate in self.stepless)
            if contact is None or not c.at_contact or stepless:
                self._switch(t, self.candidate)
            elif self.pending != self.candidate:
                self.pending, self.pending_since = self.candidate, t
        if self.pending != NO_CANDIDATE and (contact or t - self.pending_since >= c.contact_wait_s):
            self._switch(t, self.pending)
        return self.mode, "policy"

    def force(self, t: float, mode: int) -> None:
        """Hold ``mode`` now (the safe mode during a fault); drop counts, holds and pending selections."""
        self.mode = mode
        self.last_switch_t = t
        self.candidate, self.count = NO_CANDIDATE, 0
        self.pending = NO_CANDIDATE
        self.hold_until = -math.inf
        self._discard_until = t
