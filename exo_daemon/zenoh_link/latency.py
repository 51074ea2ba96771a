"""End-to-end latency of ``<prefix>/terrain/mode`` across processes on loopback (for the benchmark).

The publisher is the real :class:`ZenohOutputs` (REAL_TIME, express, DROP); the subscriber is
:mod:`.probe` in another process. Each mode message carries its send time (``t_ns``, CLOCK_MONOTONIC,
system-wide on Linux); latency = probe receive time − ``t_ns``. Publishing follows absolute deadlines
(docs/method.md §8, loop timing) at the control rate.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..config import PAPER_TERRAINS, ZenohConfig
from .probe import ProbeProcess
from .protocol import decode_mode
from .publisher import ZenohOutputs
from .session import loopback_endpoint, open_session


def summarize_latency(latencies_ns: list[int], sent: int) -> dict[str, Any]:
    """p50 / p99 / max / mean in ms, plus sent / received / lost counts."""
    lat = np.asarray(latencies_ns, dtype=np.float64) / 1e6
    stats: dict[str, Any] = {"sent": sent, "received": int(lat.size), "lost": sent - int(lat.size)}
    if lat.size:
        p50, p99 = np.percentile(lat, [50, 99])
        stats |= {
            "p50_ms": float(p50),
            "p99_ms": float(p99),
            "max_ms": float(lat.max()),
            "mean_ms": float(lat.mean()),
        }
    return stats


def measure_e2e_latency(
    samples: int = 300, rate_hz: float = 33.0, prefix: str = "exo/latency"
) -> dict[str, Any]:
    """Publish ``samples`` mode messages at ``rate_hz`` to a subscriber in another process; latency stats."""
    endpoint = loopback_endpoint()
    session = open_session(ZenohConfig(listen=(endpoint,)))
    outputs = ZenohOutputs(session, prefix, PAPER_TERRAINS, ())
    probe = ProbeProcess(endpoint, outputs.keys.mode, samples, timeout_s=samples / rate_hz + 20.0)
    try:
        probe.wait_ready()
        deadline = time.monotonic() + 10.0
        while not outputs.mode_matched() and time.monotonic() < deadline:
            time.sleep(0.01)
        period, next_t = 1.0 / rate_hz, time.monotonic()
        for i in range(samples):
            outputs.publish_mode(i % len(PAPER_TERRAINS), 1.0, tick=i, t_ns=time.monotonic_ns())
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        received = probe.samples()
    finally:
        probe.kill()
        outputs.close()
        session.close()
    latencies = [t_recv - decode_mode(raw).t_ns for t_recv, raw in received]
    return {
        **summarize_latency(latencies, samples),
        "rate_hz": rate_hz,
        "errors": outputs.stats()["publish_errors"],
    }


if __name__ == "__main__":
    print(measure_e2e_latency())
