#!/usr/bin/env bash
# Copyright 2026 kite_mpc developers
# SPDX-License-Identifier: Apache-2.0
#
# Build kite_mpc and fly the closed loop on the simulated kite: runs the installed
# `controller` executable (plant + guidance + MPC nodes over ROS 2) for DURATION seconds
# of real time, recording every MPC tick, then prints a summary and writes a plot.
#   usage: scripts/simulate.sh [OUT_DIR] [DURATION_S] [-- extra --ros-args ...]
# Without extra arguments the kite starts at (phi, beta) = (-20 deg, 36 deg), about 14 m
# outside the left lobe of the figure-of-eight, so the run shows the capture too.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/env.sh
. scripts/env.sh
out="${1:-results/simulate}"
duration="${2:-60}"
case "$duration" in *.*) ;; *) duration="${duration}.0" ;; esac  # a ROS double
shift $(( $# > 2 ? 2 : $# ))
[ "${1:-}" = "--" ] && shift
[ $# -eq 0 ] && set -- -p plant.initial_azimuth:=-0.3490658503988659 \
    -p plant.initial_elevation:=0.6283185307179586  # (-20 deg, 36 deg)
mkdir -p "$out"
# A domain of its own unless the caller chose one (0-232).
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( $$ % 200 + 20 ))}"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$PWD/log/ros}"
prefix="$(python -c "from ament_index_python.packages import get_package_prefix as p; print(p('kite_mpc'))")"
echo "[kite_mpc] ROS_DOMAIN_ID=$ROS_DOMAIN_ID: flying the closed loop for ${duration} s" \
     "($prefix/lib/kite_mpc/controller, the executable 'ros2 run kite_mpc controller' starts)"
"$prefix/lib/kite_mpc/controller" --ros-args \
    -p "run_duration:=${duration}" -p "record_file:=${out}/closed_loop.csv" "$@"
"$prefix/lib/kite_mpc/report" "${out}/closed_loop.csv" --out "$out"   # ros2 run kite_mpc report
