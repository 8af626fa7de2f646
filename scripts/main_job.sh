#!/usr/bin/env bash
# The README's main job: the four-machine system, a 3-cycle fault at generator 3, the coordinated
# NMPC+LQR controller, lockstep co-simulation over ROS 2 between separate processes, recorded to a
# rosbag2 and ending in a summary, figures and metrics under out/main_job (or $1).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$(bash "$ROOT/scripts/bootstrap.sh")"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export MPLBACKEND=Agg
OUT="${1:-$ROOT/out/main_job}"
exec "$VENV/bin/tcsc_scenario" --case four_machine --fault-bus 3 --fault-cycles 3 \
  --controller coordinated --mode lockstep --duration 10 --out "$OUT"
