"""Decision and safety: confidence gate with hysteresis, manual override, named fault checks.

``Decider(config).decide(tick_time, sample_set, result, LoopFacts(...)) -> Decision`` once per tick.
"""

from __future__ import annotations

from .checks import LoopFacts, RateCounter, build_checks
from .decider import Decider, Decision, safe_mode_index
from .gate import ConfidenceGate
from .safety import SafetyMonitor

__all__ = [
    "ConfidenceGate",
    "Decider",
    "Decision",
    "LoopFacts",
    "RateCounter",
    "SafetyMonitor",
    "build_checks",
    "safe_mode_index",
]
