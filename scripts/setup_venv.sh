#!/usr/bin/env bash
# Create ./.venv with everything the package, its ROS 2 node and its tests need.
# Idempotent: re-running only installs what is missing.
# QUASIRIGID_NO_ROS_WHEELS=1 skips the ROS 2 wheels (use a system ROS 2 instead).
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
venv=${QUASIRIGID_VENV:-$here/.venv}
python=${PYTHON:-python3}
if [ ! -x "$venv/bin/python" ]; then
  "$python" -m venv "$venv"
fi
"$venv/bin/python" -m pip install --quiet --upgrade pip
reqs=(-r "$here/requirements/core.txt" -r "$here/requirements/test.txt")
if [ "${QUASIRIGID_NO_ROS_WHEELS:-0}" != 1 ]; then
  reqs+=(-r "$here/requirements/ros-wheels.txt")
fi
"$venv/bin/python" -m pip install --quiet "${reqs[@]}"
"$venv/bin/python" -m pip install --quiet --no-deps -e "$here"
echo "venv ready: $venv"
