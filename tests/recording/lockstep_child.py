"""A child process recording ticks as fast as it can until it is killed (tests/recording)."""

from __future__ import annotations

import sys

from exo_daemon.bench import synthetic_stream
from exo_daemon.config import default_config
from exo_daemon.daemon.clock import VirtualClock
from exo_daemon.daemon.run import LockstepIngest
from exo_daemon.daemon.service import Daemon
from exo_daemon.recording.recorder import record_daemon


def main(directory: str) -> None:
    config = default_config()
    sets, _ = synthetic_stream(config, 200)
    ingest = LockstepIngest(iter(sets * 1000))
    daemon = Daemon(config, ingest, None, VirtualClock())
    recorder = record_daemon(daemon, ingest, directory)
    k = 0
    while True:
        daemon.tick(k, k / config.loop.rate_hz)
        k += 1
        if k % 50 == 0:
            print(recorder.ticks, flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
