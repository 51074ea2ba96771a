"""The safety monitor: runs every named check each tick and latches faults until clear.

A fault is active from the first tick its check fires (same tick: no delay) until it has been clear for
its recovery time (``safety.recovery_s``, or its entry in ``safety.recovery``). Every fault latches this
way. A check that raises is itself a fault under its own code (fail closed): bad input never crashes the
loop. Pure and deterministic: time is passed in.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from typing import TYPE_CHECKING

from exo_daemon.config import Config
from exo_daemon.sample_set import BusHealth, SampleSet

if TYPE_CHECKING:  # the pipeline pulls in torch; only its type is needed here
    from exo_daemon.pipeline import TickResult

from .checks import Check, LoopFacts, build_checks

NO_FAULTS: tuple[str, ...] = ()


class SafetyMonitor:
    """Named checks with per-fault latching; :meth:`update` returns the active reason codes."""

    def __init__(self, config: Config) -> None:
        sc = config.safety
        self.checks: tuple[Check, ...] = build_checks(config)
        overrides = {r.code: r.recovery_s for r in sc.recovery}
        self.recovery_s = {c.code: overrides.get(c.code, sc.recovery_s) for c in self.checks}
        self._last_fired = {c.code: -math.inf for c in self.checks}
        self.details: dict[str, str] = {}  # code -> the latest detail of each fault that ever fired
        self.active: tuple[str, ...] = NO_FAULTS

    def update(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> tuple[str, ...]:
        """Run every check at tick time ``t``; the active (fired or not yet recovered) reason codes."""
        active: list[str] | None = None
        for check in self.checks:
            code = check.code
            try:
                detail = check(t, s, r, f)
            except Exception as err:  # a malformed input must not crash the loop: fail closed
                detail = f"check failed on bad input: {type(err).__name__}: {err}"
            if detail is not None:
                self._last_fired[code] = t
                self.details[code] = detail
            elif not t - self._last_fired[code] < self.recovery_s[code]:
                continue
            if active is None:
                active = []
            active.append(code)
        self.active = NO_FAULTS if active is None else tuple(active)
        return self.active

    def warm(self, t: float, s: SampleSet, r: TickResult | None, f: LoopFacts) -> None:
        """Run every check again on the last tick's inputs, its bus-health deltas zeroed, and discard
        the results: their code is back in the CPU's caches for the next tick (docs/method.md §9).
        Changes nothing: with no new events a rate window only drops what the last tick at ``t``
        already dropped, and a check that tracks values sees the ones it stored at ``t``."""
        quiet = dataclasses.replace(s, health=BusHealth(bus_state=s.health.bus_state))
        for check in self.checks:
            with contextlib.suppress(Exception):  # reported by update() on the tick itself
                check(t, quiet, r, f)

    def describe(self) -> tuple[str, ...]:
        """``"CODE: detail"`` for each active fault (its latest detail), for logs and status."""
        return tuple(f"{code}: {self.details.get(code, '')}" for code in self.active)
