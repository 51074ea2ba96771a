"""The numerical environment of every thread that computes: one BLAS thread, subnormal floats flushed.

The daemon's loop (:mod:`exo_daemon.daemon.rt`), training and the evaluation's tasks all set it up from
here, so that an evaluated or trained net computes exactly as the loop does (docs/method.md §8).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import numpy as np


def single_threaded_math() -> None:
    """One thread for torch's intra-op pool and for every BLAS/OpenMP pool loaded now (threadpoolctl).

    The loop's matrices are small, so worker threads buy nothing; worse, OpenBLAS workers keep
    spinning after a call on the other core, where the CAN notifier and Zenoh run. Measured there: a
    NumPy matmul after publishing delayed the mode sample by up to 6 ms; with one thread, under 1 ms.
    Call it after the numerical modules are imported (their BLAS libraries must be loaded).
    """
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(1)
    threadpool_limits(limits=1)


def denormals_flushed() -> bool:
    """Whether the calling thread flushes subnormal float results to zero (a float32 probe)."""
    return bool(np.multiply(np.float32(2e-38), np.float32(0.25)) == 0.0)


@contextlib.contextmanager
def flushed_denormals() -> Iterator[bool]:
    """Flush subnormal floats to zero (x86 FTZ/DAZ, ``torch.set_flush_denormal``) in the calling thread.

    A float32 below 1.18e-38 costs x86 a microcode assist on every operation that makes or reads it.
    Adam's moments decay by β an update wherever a weight goes unused; before the GVF traces were cut at
    machine epsilon, the TOTD weight update ran about half its time on such values (docs/method.md §8). Results differ only where a value would have been below 1.18e-38. Yields False
    where the CPU has no such mode. The previous mode is restored on exit; usable as a decorator.
    """
    import torch

    before = denormals_flushed()
    on = bool(torch.set_flush_denormal(True))
    try:
        yield on
    finally:
        torch.set_flush_denormal(before)
