"""Shared Hypothesis settings of the fuzz tests: 10 000 examples each, reproducible.

``derandomize`` makes every run draw the same examples (CI failures reproduce locally); ``database=None``
keeps Hypothesis from writing ``.hypothesis/`` into the working tree. No deadline: the 2-core CI machine
is shared, and a hang is caught by the bounded input sizes, not by a per-example timer.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

# The issue asks for at least 10 000; EXO_FUZZ_EXAMPLES may only raise it (or lower it while developing).
FUZZ_EXAMPLES = int(os.environ.get("EXO_FUZZ_EXAMPLES", "10000"))

FUZZ = settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
