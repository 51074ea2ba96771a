"""A Zenoh subscriber in its own process, for tests and the latency benchmark.

``python -m exo_daemon.zenoh_link.probe --connect EP --key K --count N`` prints ``READY`` once
subscribed, then, when N samples arrived (or the timeout passed), one line per sample:
``<receive time, CLOCK_MONOTONIC ns> <payload hex>``, then ``END refused=<n>``. ``--encoding E`` refuses
(counts, does not collect) samples whose encoding is not ``E``, as every subscriber of the protocol
must (docs/protocol.md: each key has one encoding). The receive time is taken in the Zenoh callback;
CLOCK_MONOTONIC is system-wide on Linux, so it compares with the publisher's ``t_ns``. ``--cpu N`` pins
the probe (before Zenoh starts its threads), as a motor controller on its own processor would be.
"""

from __future__ import annotations

import argparse
import os
import queue
import subprocess
import sys
import threading
import time

import zenoh

from ..config import ZenohConfig
from .session import open_session

# The encoding of each output (docs/protocol.md, "Encodings"), as str(zenoh.Encoding) spells it.
ENCODINGS = {
    "mode": "application/octet-stream;exo.mode.v1",
    "probs": "application/octet-stream;exo.probs.v1",
    "predictions": "application/octet-stream;exo.predictions.v1",
    "status": "application/json",
    "query": "application/json",
}


def encoding_ok(encoding: object, kind: str) -> bool:
    """True when a sample's ``encoding`` is the one the protocol gives output ``kind`` (see ENCODINGS)."""
    return str(encoding) == ENCODINGS[kind]


def run(
    connect: str, key: str, count: int, timeout_s: float, cpu: int | None = None, encoding: str | None = None
) -> int:
    """Subscribe, collect ``count`` samples (or until ``timeout_s``), print them; exit code 0 if all came.

    With ``encoding``, a sample of another encoding is refused: counted, not collected.
    """
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    got: list[tuple[int, bytes]] = []
    refused = [0]
    done = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        now = time.monotonic_ns()
        if encoding is not None and str(sample.encoding) != encoding:
            refused[0] += 1
            if refused[0] <= 3:  # a few lines, not one per sample (the parent reads stderr at the end)
                print(f"refused a sample encoded {sample.encoding}, expected {encoding}", file=sys.stderr)
            return
        if len(got) < count:
            got.append((now, sample.payload.to_bytes()))
            if len(got) >= count:
                done.set()

    session = open_session(ZenohConfig(mode="peer", connect=(connect,)))
    sub = session.declare_subscriber(key, on_sample)
    print("READY", flush=True)
    done.wait(timeout_s)
    sub.undeclare()
    session.close()
    sys.stdout.write("".join(f"{t} {data.hex()}\n" for t, data in list(got)))
    sys.stdout.write(f"END refused={refused[0]}\n")
    sys.stdout.flush()
    return 0 if len(got) >= count else 1


class ProbeProcess:
    """Runs the probe as a child process; :meth:`wait_ready` then :meth:`samples`."""

    def __init__(
        self,
        connect: str,
        key: str,
        count: int,
        timeout_s: float = 20.0,
        cpu: int | None = None,
        encoding: str | None = None,
    ) -> None:
        cmd = [sys.executable, "-m", __name__, "--connect", connect, "--key", key, "--count", str(count)]
        cmd += ["--timeout", str(timeout_s)] + (["--cpu", str(cpu)] if cpu is not None else [])
        cmd += ["--encoding", encoding] if encoding is not None else []
        self.timeout_s = timeout_s
        self.refused = 0  # samples of another encoding, known once samples() returned
        self.stderr_text = ""
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self._lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line.rstrip("\n"))
        self._lines.put(None)

    def wait_ready(self, timeout_s: float = 20.0) -> None:
        """Block until the child has subscribed; RuntimeError (with its stderr) if it failed."""
        try:
            line = self._lines.get(timeout=timeout_s)
        except queue.Empty:
            line = None
        if line != "READY":
            self.kill()
            err = self.proc.stderr.read() if self.proc.stderr else ""
            raise RuntimeError(f"probe did not start (got {line!r}): {err[-2000:]}")

    def samples(self, timeout_s: float | None = None) -> list[tuple[int, bytes]]:
        """Wait for the child to finish; its samples as (receive ns, raw bytes)."""
        self.proc.wait(timeout=timeout_s if timeout_s is not None else self.timeout_s + 10.0)
        out: list[tuple[int, bytes]] = []
        while (line := self._lines.get(timeout=5.0)) is not None:
            if line.startswith("END refused="):
                self.refused = int(line.removeprefix("END refused="))
                continue
            t, _, hexdata = line.partition(" ")
            out.append((int(t), bytes.fromhex(hexdata)))
        self.stderr_text = self.proc.stderr.read() if self.proc.stderr else ""
        return out

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="exo-zenoh-probe", description=__doc__)
    ap.add_argument("--connect", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--key", required=True)
    ap.add_argument("--count", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds")
    ap.add_argument("--cpu", type=int, default=None, help="pin the probe to this CPU")
    ap.add_argument("--encoding", default=None, help="refuse samples of any other encoding")
    a = ap.parse_args(argv)
    return run(a.connect, a.key, a.count, a.timeout, a.cpu, a.encoding)


if __name__ == "__main__":
    raise SystemExit(main())
