#!/usr/bin/env bash
# The whole test suite, from a fresh clone: set-up, then pytest (the vcan tests boot a VM when the
# kernel has no vcan; see tests/vcan/). EXO_SETUP_DONE=1 skips the set-up (.ci/run has just run it).
set -euo pipefail
cd "$(dirname "$0")/.."
[ "${EXO_SETUP_DONE:-}" = 1 ] || bash scripts/setup.sh
# Everything, the systemd VM test included (tests/systemd/, docs/deployment.md).
exec .venv/bin/python -m pytest -q "$@"
