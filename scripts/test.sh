#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, then pytest (the vcan tests boot a VM when the
# kernel has no vcan; see tests/vcan/). EXO_SETUP_DONE=1 skips the set-up (.ci/run has just run it).
# --quick: the developer's loop (about 4 min on 2 cores): leaves out the tests marked `long` (the two
# VMs, the browser, the documented demo run), runs the fuzzers and the kill test with fewer examples
# and kills (EXO_QUICK=1), and spreads the tests over one pytest-xdist worker per core
# (EXO_TEST_WORKERS overrides the count).
# The full run stays in one process, so its real-time tests have a core to themselves.
set -euo pipefail
cd "$(dirname "$0")/.."
only=()
if [ "${1:-}" = --quick ]; then
    shift
    export EXO_QUICK=1
    only=(-m "not long" -n "${EXO_TEST_WORKERS:-auto}")
fi
[ "${EXO_SETUP_DONE:-}" = 1 ] || bash scripts/setup.sh
# Everything by default, the systemd VM test included (tests/systemd/, docs/deployment.md); the 25
# slowest tests are listed at the end.
exec .venv/bin/python -m pytest -q --durations=25 "${only[@]}" "$@"
