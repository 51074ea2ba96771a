#!/usr/bin/env bash
# The main job, from a fresh clone: set-up, then the demo — simulated sensor nodes, the daemon's real
# 33 Hz loop and a Zenoh subscriber on loopback, about a minute, learning from the user's selections —
# watched by the web dashboard (exo-dashboard --web), whose address is printed first.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# A free loopback port for the daemon's Zenoh endpoint, and 8080 for the page when it is free.
read -r zenoh web < <(.venv/bin/python -c '
import socket
from exo_daemon.zenoh_link.session import loopback_endpoint
with socket.socket() as s:
    try:
        s.bind(("127.0.0.1", 8080))
    except OSError:
        s.bind(("127.0.0.1", 0))
    print(loopback_endpoint(), s.getsockname()[1])
')
.venv/bin/exo-dashboard --web --listen "127.0.0.1:$web" --connect "$zenoh" >/dev/null &
web_pid=$!
trap 'kill "$web_pid" 2>/dev/null || true' EXIT
echo "run: watch it live: open http://127.0.0.1:$web/ in a browser on this machine (the web dashboard)"
.venv/bin/exo-daemon demo --listen "$zenoh" "$@"
