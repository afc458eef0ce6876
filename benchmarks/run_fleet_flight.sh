#!/usr/bin/env bash
# The fleet flown as processes on a GPU machine (docs/PERFORMANCE.md, "Fleet in real time"):
#
#     bash benchmarks/run_fleet_flight.sh [OUTDIR] [WHEELS]
#
# OUTDIR defaults to $OUT (the device tool's output folder) or results/fleet_flight; WHEELS (default .whl, made by
# benchmarks/device_wheels.sh) are installed into python3 first where rclpy does not import. Builds this tree with
# colcon into a temporary workspace, then flies 4 vehicles on 1 fleet node and 32 vehicles on 1, 2 and 4 nodes with
# single controllers for reference (benchmarks/fleet_flight.py --trace), and writes one .tgz per step (the JSON, the
# traces, the output and the fleet nodes' logs) to OUTDIR. VEHICLES32 (default 32), VEHICLES32_NODES (default 1,2,4)
# and STEP_S (default 300) change the second step; DEVICE (default cuda) and FLEET_ARGS (more fleet_flight.py
# options, e.g. the sizes) apply to both.
set -uo pipefail
cd "$(dirname "$(readlink -f "${BASH_SOURCE[0]}")")/.."
OUTDIR="${1:-${OUT:-results/fleet_flight}}"
WHEELS="${2:-.whl}"
mkdir -p "$OUTDIR"
T0=$(date +%s)
if ! python3 -c "import rclpy" 2>/dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile "$WHEELS"/*.whl "$WHEELS"/colcon/*.whl
fi
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-$((RANDOM % 102))} PYTHONUNBUFFERED=1
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
WORK=$(mktemp -d)
(nvidia-smi --query-gpu=name,driver_version --format=csv; nproc; lscpu | grep -i "model name") > "$WORK/machine.txt" 2>&1
P=$PWD
mkdir -p "$WORK/ws" && (cd "$WORK/ws" && python3 -m colcon build --base-paths "$P" > "$WORK/colcon.txt" 2>&1) \
  || { tail -20 "$WORK/colcon.txt"; exit 1; }
echo "built in $(( $(date +%s) - T0 )) s"
step() {
  local name=$1 limit=$2; shift 2
  mkdir -p "$WORK/$name"
  timeout "$limit" python3 benchmarks/fleet_flight.py --device "${DEVICE:-cuda}" --install "$WORK/ws/install" \
    --startup-timeout 60 --trace "$@" ${FLEET_ARGS:-} --out "$WORK/$name" > "$WORK/$name/out.txt" 2>&1
  echo "$name: rc $? at $(( $(date +%s) - T0 )) s"
  grep -E '^\| [0-9]+ \| [0-9]+ \||a batch' "$WORK/$name/out.txt" | cut -c1-300
  local logs
  logs=$(grep -o '/tmp/fleet_flight_[A-Za-z0-9_]*' "$WORK/$name/out.txt" | head -1)
  [ -n "$logs" ] && cp "$logs"/*fleet*.log "$WORK/$name/" 2>/dev/null
  (cd "$WORK" && tar -czf "$OUTDIR/$name.tgz" "$name" machine.txt)
}
step fleet_4x1 100 --vehicles 4 --nodes 1
step fleet_32 "${STEP_S:-300}" --vehicles "${VEHICLES32:-32}" --nodes "${VEHICLES32_NODES:-1,2,4}" --singles
