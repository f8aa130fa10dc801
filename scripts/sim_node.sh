#!/usr/bin/env bash
# The main job: sim_node with its defaults (the source's case (e)), DDS on
# this machine only. Extra arguments go to the node, e.g.
#   scripts/sim_node.sh --ros-args --params-file config/case_b.yaml -p record_mcap:=run.mcap
set -euo pipefail
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"
[ -x .venv/bin/sim_node ] || bash scripts/setup_venv.sh
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RERUN_ANALYTICS=0
cat >&2 <<MSG
sim_node: /quasirigid_sim/{orientation,pose,principal_moments,inertia,energy,temperature,angular_velocity,imu,markers,events} and /clock
  (ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}, localhost discovery). Watch it from another terminal:
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python examples/listener.py
  The log below reports the flips of e2 and the relaxation to the major axis (case (e): relaxed at t ≈ 50).
  Ctrl-C to stop.
MSG
exec .venv/bin/sim_node "$@"
