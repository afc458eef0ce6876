#!/usr/bin/env bash
# The cp312 wheels a GPU machine without a package index needs to run the nodes and colcon (../shared/ENVIRONMENT.md):
#
#     bash benchmarks/device_wheels.sh [DIR]       # DIR defaults to .whl (git-ignored)
#
# Run here, with the project's venv (make venv): DIR gets the ROS wheels of the venv's freeze for CPython 3.12
# (manylinux_2_28), hypothesis / sortedcontainers / attrs, empy and lark-parser built as wheels (they are sdists);
# DIR/colcon gets colcon and its dependencies with setuptools 68.1.2. On the GPU machine:
#     python3 -m pip install -q --no-index --no-deps --no-compile DIR/*.whl DIR/colcon/*.whl
set -euo pipefail
cd "$(dirname "$(readlink -f "${BASH_SOURCE[0]}")")/.."
DIR="${1:-.whl}"
PIP=".venv/bin/pip"
mkdir -p "$DIR/colcon"
FREEZE=$(mktemp)
trap 'rm -f "$FREEZE" "$FREEZE.ros" "$FREEZE.colcon"' EXIT
$PIP freeze > "$FREEZE"
grep -iE '^ros-' "$FREEZE" > "$FREEZE.ros"
$PIP download -q --no-deps --only-binary=:all: --python-version 3.12 --platform manylinux_2_28_x86_64 \
  --platform manylinux2014_x86_64 -d "$DIR" -r "$FREEZE.ros" \
  $(grep -iE '^(hypothesis|sortedcontainers|attrs)==' "$FREEZE")
$PIP wheel -q --no-deps -w "$DIR" $(grep -iE '^(empy|lark-parser)==' "$FREEZE")
grep -iE '^(colcon|catkin-pkg|distlib|docutils|notify2|argcomplete|packaging|pyparsing|python-dateutil|six)' \
  "$FREEZE" > "$FREEZE.colcon"
echo "setuptools==68.1.2" >> "$FREEZE.colcon"
$PIP download -q --no-deps -d "$DIR/colcon" -r "$FREEZE.colcon"
echo "$(ls "$DIR"/*.whl | wc -l) wheels in $DIR, $(ls "$DIR"/colcon/*.whl | wc -l) in $DIR/colcon ($(du -sh "$DIR" | cut -f1))"
