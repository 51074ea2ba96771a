"""A busy loop for the soak's "other core kept busy" (docs/reliability.md); no heavy imports (spawned child)."""

from __future__ import annotations

import os
from multiprocessing.synchronize import Event


def burn(stop: Event, cpu: int | None) -> None:  # pragma: no cover - runs in a child process
    """Spin on ``cpu`` (pinned when given) until ``stop`` is set."""
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    x = 0
    while not stop.is_set():
        for _ in range(200_000):
            x += 1
