#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, then pytest (the vcan tests boot a VM when the
# kernel has no vcan; see tests/vcan/). EXO_SETUP_DONE=1 skips the set-up (.ci/run has just run it).
set -euo pipefail
cd "$(dirname "$0")/.."
[ "${EXO_SETUP_DONE:-}" = 1 ] || bash scripts/setup.sh
# The systemd VM test is not in the default run yet (tests/systemd/test_service_in_vm.py says why).
exec .venv/bin/python -m pytest -q -m "not systemd_vm" "$@"
