"""Shared Hypothesis settings of the fuzz tests: 3 000 examples each (1 000 with ``EXO_QUICK=1``), reproducible.

``derandomize`` makes every run draw the same examples (CI failures reproduce locally); ``database=None``
keeps Hypothesis from writing ``.hypothesis/`` into the working tree. No deadline: the 2-core CI machine
is shared, and a hang is caught by the bounded input sizes, not by a per-example timer.

Why 3 000: replayed in this fixed order on the code before each fix, the generated examples found the
out-of-range replay labels that crashed every learning step at example 10 (mutated checkpoint arrays),
the huge integer that escaped the config loader as an ``OverflowError`` at example 622 (mutated config
mapping) and a crash of that fuzzer's own mutation helper after 2 050 (at 3 000) to 2 200 (at 10 000). The labels, ingest,
checkpoint-bytes and YAML-text fuzzers failed on no generated example of 10 000 there (the YAML finds
are its explicit ``@example`` cases); the meta fuzzer came with its fixes, so there was nothing to replay.
Examples past the last find replay the same inputs on every run: 3 000 keeps every find with a margin,
at under a third of 10 000's time (checked: all three are found at 3 000, the first two at 1 000).
``EXO_QUICK=1`` (``scripts/test.sh --quick``) runs 1 000. ``EXO_FUZZ_EXAMPLES=N`` sets N.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

QUICK = os.environ.get("EXO_QUICK") == "1"


def examples(full: int, quick: int) -> int:
    """The example count of a fuzzer: ``full``, or ``quick`` under ``EXO_QUICK=1``."""
    return quick if QUICK else full


FUZZ_EXAMPLES = int(os.environ.get("EXO_FUZZ_EXAMPLES", examples(3000, 1000)))

FUZZ = settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)
