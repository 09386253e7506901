#!/usr/bin/env bash
# Create .venv with what this machine is missing; a second run installs nothing.
#   scripts/setup.sh base   -> estimator + replay (+ ROS wheels if no ROS 2 Jazzy is sourced)
#   scripts/setup.sh test   -> base + test tools (pytest, ruff, mujoco, mcap, colcon)
# Where ROS 2 Jazzy is sourced (ROS_DISTRO=jazzy and rclpy importable) the venv sees the system
# packages and the PyPI ROS wheels are NOT installed.
set -euo pipefail
cd "$(dirname "$0")/.."
what=${1:-base}
venv=.venv
py=${PYTHON:-python3}

use_system_ros=0
if [ "${ROS_DISTRO:-}" = "jazzy" ] && "$py" -c 'import rclpy' 2>/dev/null; then
  use_system_ros=1
fi

reqs=(requirements/base.txt)
[ "$use_system_ros" = 1 ] || reqs+=(requirements/ros-wheels.txt)
[ "$what" = test ] && reqs+=(requirements/test.txt)

stamp_key=$(cat "${reqs[@]}" setup.py | sha256sum | cut -c1-16)-$use_system_ros
stamp="$venv/.installed-$what-$stamp_key"
if [ -f "$stamp" ]; then
  exit 0
fi

if [ ! -x "$venv/bin/python" ]; then
  if [ "$use_system_ros" = 1 ]; then
    "$py" -m venv --system-site-packages "$venv"
  else
    "$py" -m venv "$venv"
  fi
fi
echo "setup: installing ${reqs[*]} into $venv" >&2
# uv installs the same pinned requirements in seconds where pip takes a minute or more (a fresh CI machine);
# pip is the fallback when uv cannot be installed.
if "$venv/bin/python" -m pip install -q --disable-pip-version-check uv 2>/dev/null && [ -x "$venv/bin/uv" ]; then
  "$venv/bin/uv" pip install -q --python "$venv/bin/python" "${reqs[@]/#/-r}"
  # The package itself, editable, so that its console scripts exist in the venv.
  "$venv/bin/uv" pip install -q --python "$venv/bin/python" --no-deps -e .
else
  "$venv/bin/python" -m pip install -q --disable-pip-version-check "${reqs[@]/#/-r}"
  "$venv/bin/python" -m pip install -q --disable-pip-version-check --no-deps -e .
fi
rm -f "$venv"/.installed-"$what"-*
touch "$stamp"
