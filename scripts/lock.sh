#!/usr/bin/env bash
# Refresh the hashed locks from the unpinned requirement files (requirements/*.txt):
#   requirements/lock.txt         everything, ROS 2 Jazzy wheels included (the default set-up)
#   requirements/lock-no-ros.txt  the same without the ROS wheels (QUASIRIGID_NO_ROS_WHEELS=1)
# Needs the network to PyPI; takes a few minutes. Commit both files.
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
[ -x "$here/.venv/bin/python" ] || bash "$here/scripts/setup_venv.sh"
"$here/.venv/bin/python" -m pip install --quiet pip-tools
cd "$here/requirements"
opts=(--quiet --generate-hashes --allow-unsafe --no-emit-find-links --no-emit-index-url --strip-extras)
"$here/.venv/bin/pip-compile" "${opts[@]}" -o lock.txt core.txt sweep.txt test.txt ros-wheels.txt
"$here/.venv/bin/pip-compile" "${opts[@]}" -o lock-no-ros.txt core.txt sweep.txt test.txt
echo "wrote requirements/lock.txt and requirements/lock-no-ros.txt"
