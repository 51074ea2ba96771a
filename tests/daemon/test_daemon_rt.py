"""configure_realtime degrades with a log line instead of raising; freeze_gc freezes the heap."""

from __future__ import annotations

import errno
import gc
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from exo_daemon.config import GVFGroup
from exo_daemon.daemon import rt
from exo_daemon.daemon.rt import configure_realtime, freeze_gc
from exo_daemon.gvf import GVFBank
from exo_daemon.runtime import denormals_flushed, flushed_denormals

REPO = Path(__file__).resolve().parents[2]


def _child(code: str, env: dict[str, str] | None = None) -> object:
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**(os.environ if env is None else env), "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_nothing_requested_changes_nothing() -> None:
    for cpus in (None, ()):
        res = configure_realtime(cpus, None)
        assert res.affinity is None and res.fifo_priority is None and res.messages == ()


def test_affinity_to_the_current_cpus_is_applied() -> None:
    cpus = tuple(sorted(os.sched_getaffinity(0)))
    res = configure_realtime(cpus, None)
    assert res.affinity == cpus and res.messages == ()


def test_impossible_affinity_degrades_with_one_log_line(caplog: pytest.LogCaptureFixture) -> None:
    before = os.sched_getaffinity(0)
    with caplog.at_level(logging.WARNING, logger=rt.__name__):
        res = configure_realtime((4095,), None)
    assert res.affinity is None and len(res.messages) == 1 and "4095" in res.messages[0]
    assert len(caplog.records) == 1
    assert os.sched_getaffinity(0) == before


def test_fifo_eperm_degrades(monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.WARNING, logger=rt.__name__):
        res = configure_realtime(None, 50)
    assert res.fifo_priority is None
    assert "EPERM" in res.messages[0] and "LimitRTPRIO" in res.messages[0]
    assert len(caplog.records) == 1


def test_fifo_priority_out_of_range_is_refused_without_trying() -> None:
    res = configure_realtime(None, 1000)
    assert res.fifo_priority is None and "outside" in res.messages[0]


def test_real_fifo_request_either_applies_or_degrades() -> None:
    """In a throwaway child (never make the test process real-time on a shared machine)."""
    code = (
        "import json, os; from exo_daemon.daemon.rt import configure_realtime; "
        "r = configure_realtime(None, 10); "
        "print(json.dumps([r.fifo_priority, list(r.messages), os.sched_getscheduler(0) == os.SCHED_FIFO]))"
    )
    priority, messages, is_fifo = _child(code)
    if priority is None:
        assert messages and not is_fifo
    else:
        assert priority == 10 and is_fifo and messages == []


def test_freeze_gc_moves_live_objects_to_the_permanent_generation() -> None:
    try:
        frozen = freeze_gc()
        assert frozen > 0 and gc.get_freeze_count() == frozen
    finally:
        gc.unfreeze()


def test_isolate_leaves_the_loop_cpu_to_the_calling_thread_alone() -> None:
    """In a child: a running thread is moved off the loop's CPU; a thread started later by it stays off."""
    code = """
import json, os, threading
from exo_daemon.daemon.rt import configure_realtime
cpus = sorted(os.sched_getaffinity(0))
seen, go = {}, threading.Event()
def worker():
    go.wait()
    seen["worker"] = sorted(os.sched_getaffinity(0))
    t = threading.Thread(target=lambda: seen.__setitem__("child", sorted(os.sched_getaffinity(0))))
    t.start(); t.join()
w = threading.Thread(target=worker); w.start()
r = configure_realtime((cpus[0],), None, isolate=True)
go.set(); w.join()
print(json.dumps({"cpus": cpus, "affinity": r.affinity, "others": r.others, "self": sorted(os.sched_getaffinity(0)), **seen}))
"""
    got = _child(code)
    assert isinstance(got, dict)
    cpus = got["cpus"]
    assert got["affinity"] == [cpus[0]] and got["self"] == [cpus[0]]
    if len(cpus) == 1:  # nowhere else to go: the other threads stay
        assert got["others"] is None and got["worker"] == cpus
    else:
        assert got["others"] == cpus[1:] and got["worker"] == cpus[1:] and got["child"] == cpus[1:]


def test_single_threaded_math_gives_torch_and_every_blas_one_thread() -> None:
    code = """
import json, numpy, scipy.linalg, torch
from threadpoolctl import threadpool_info
from exo_daemon.runtime import single_threaded_math
single_threaded_math()
print(json.dumps({"torch": torch.get_num_threads(), "pools": [p["num_threads"] for p in threadpool_info()]}))
"""
    got = _child(code)
    assert isinstance(got, dict)
    assert got["torch"] == 1 and got["pools"] and set(got["pools"]) == {1}


def test_flushed_denormals_zeroes_subnormal_results_and_restores_the_mode() -> None:
    tiny = np.float32(2e-38)  # normal; a quarter of it is not (float32's smallest normal: 1.18e-38)
    assert not denormals_flushed() and np.multiply(tiny, np.float32(0.25)) > 0
    with flushed_denormals() as on:
        if not on:
            pytest.skip("this CPU has no flush-to-zero mode")
        assert np.multiply(tiny, np.float32(0.25)) == 0 and denormals_flushed()
        with flushed_denormals():
            pass
        assert denormals_flushed()  # a nested use restores the outer one's mode, not the default
    assert not denormals_flushed() and np.multiply(tiny, np.float32(0.25)) > 0


def test_gvf_traces_hold_no_subnormals_even_unflushed() -> None:
    """The TOTD trace decays by γλ a step where a feature is inactive; the bank drops an entry once it
    falls below machine epsilon (docs/method.md §3), long before it could go subnormal."""
    group = GVFGroup(gamma=0.5, lambda_=0.5, alpha=0.1)  # γλ = 0.25: 0.25**64 < 1.18e-38
    bank = GVFBank(400, 4, 2, (group,), np.float32)
    z = np.array([0.3, 0.7])
    for k in range(120):
        bank.update(np.arange(4) + 4 * (k % 100), z)  # each feature active once, then decaying
    e = bank.groups[0].e
    assert not denormals_flushed()
    assert int(((e != 0) & (np.abs(e) < np.finfo(np.float32).tiny)).sum()) == 0
    assert 0 < np.count_nonzero(e) < 120  # the recent features still carry a trace, the old ones none


def test_malloc_arenas_are_capped_on_glibc() -> None:
    """In a child (the cap is process-wide): glibc accepts it; elsewhere it degrades to False."""
    import platform

    got = _child(
        "import json; from exo_daemon.daemon.rt import limit_malloc_arenas; print(json.dumps(limit_malloc_arenas(2)))"
    )
    assert got is (platform.libc_ver()[0] == "glibc")


def test_numpy_huge_page_advice_is_off_unless_the_operator_set_it() -> None:
    """Importing the package turns NumPy's transparent-huge-page advice off (docs/method.md §10), before
    NumPy reads it; an operator's own ``NUMPY_MADVISE_HUGEPAGE`` wins."""
    code = """
import json, exo_daemon, numpy
print(json.dumps(numpy._core.multiarray._set_madvise_hugepage(False)))
"""
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    assert _child(code, env) is False
    assert _child(code, {**env, "NUMPY_MADVISE_HUGEPAGE": "1"}) is True
