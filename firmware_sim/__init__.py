"""Simulated sensor nodes of the exoskeleton: pure gait generator, CAN frame source, CLI."""

from .gait import SIGNAL_NAMES, Tick, simulate
from .participant import Participant, participant
from .scenario import Scenario, load_scenario
from .session import sim_session

__all__ = [
    "SIGNAL_NAMES",
    "Participant",
    "Scenario",
    "Tick",
    "load_scenario",
    "participant",
    "sim_session",
    "simulate",
]
