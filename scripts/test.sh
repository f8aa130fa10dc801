#!/usr/bin/env bash
# The project's test command (README quick start; .ci/run runs exactly this).
# Sets up the venv if needed, then ruff and pytest. Extra arguments go to pytest.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
[ -x .venv/bin/python ] || bash scripts/setup_venv.sh
# Mesa's Vulkan for the headless screenshot tests (apt, once; a no-op when present).
bash scripts/setup_system.sh
# DDS stays on this machine; the ROS test fixtures also pick a private domain.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# Logs and rerun's config in a throw-away place, rerun analytics off.
scratch=$(mktemp -d /tmp/quasirigid-test.XXXXXX)
export ROS_LOG_DIR="$scratch/ros-log" XDG_CONFIG_HOME="$scratch/config" XDG_DATA_HOME="$scratch/data"
export RERUN_ANALYTICS=0 RERUN_TELEMETRY_ENABLED=false
rerun_bin=$(.venv/bin/python -c 'import os, rerun_cli; print(os.path.dirname(rerun_cli.__file__))')/rerun
"$rerun_bin" analytics disable >/dev/null 2>&1 || true
.venv/bin/ruff check .
# the kernels compiled before any test starts a node: an edit to core/*.py starts a new numba cache, and a
# node compiling its T > 0 kernels mid-test (tens of seconds, holding its lock) outlasts the tests' waits
# for its parameter answers and topics (1 s when the cache is warm)
.venv/bin/python -m quasirigid_sim.core.warmup
.venv/bin/python -m pytest "$@"
