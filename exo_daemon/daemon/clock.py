"""Clocks for the control loop: the real monotonic clock and a virtual one for replay/evaluation.

docs/method.md §8 (loop timing): deadlines are absolute times on the *monotonic* clock, never wall time.
The same loop code runs with :class:`RealClock` on the device and :class:`VirtualClock` in replay and
evaluation (docs/method.md §7), where time advances instantly and the run is exactly reproducible.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

DEFAULT_SPIN_S = 0.0002
"""Last part of a wait spent spinning on the clock instead of sleeping (trims OS wake-up latency)."""


@runtime_checkable
class Clock(Protocol):
    """A monotonic time source that can wait until an absolute deadline."""

    def now(self) -> float:
        """Seconds on a monotonic scale (arbitrary origin)."""
        ...

    def sleep_until(self, t: float, precise: bool = True) -> None:
        """Return at (or as soon as possible after) time ``t``; return at once if ``t`` is past.
        ``precise=False``: a wait whose end need not be sharp (no busy wait)."""
        ...


class RealClock:
    """``time.monotonic`` with sleeps to an absolute deadline; the final ``spin_s`` is a busy wait.

    The spin trades a little CPU (0.2 ms of 30.3 ms ≈ 0.7 %) for lower start jitter; ``spin_s=0``
    disables it, and so does ``precise=False`` for one wait (the loop's wait for its prepare step).
    """

    def __init__(self, spin_s: float = DEFAULT_SPIN_S) -> None:
        if not 0.0 <= spin_s < 0.1:
            raise ValueError(f"spin_s must be in [0, 0.1) seconds; got {spin_s!r}")
        self.spin_s = spin_s

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float, precise: bool = True) -> None:
        spin = self.spin_s if precise else 0.0
        remaining = t - time.monotonic()
        if remaining > spin:
            time.sleep(remaining - spin)
        while time.monotonic() < t:
            pass


class VirtualClock:
    """A clock that moves only when told: ``sleep_until`` jumps to the deadline, ``advance`` adds work."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float, precise: bool = True) -> None:
        if t > self._t:
            self._t = float(t)

    def advance(self, dt: float) -> None:
        """Let ``dt`` seconds pass (simulated work); negative steps are refused (the clock is monotonic)."""
        if dt < 0:
            raise ValueError(f"a monotonic clock cannot go back; got dt={dt!r}")
        self._t += dt
