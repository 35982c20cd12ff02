#!/usr/bin/env bash
# The real ROS 2 Jazzy command line and launch system (ros2 launch / run / topic / node / param /
# interface, launch_ros) for the tests, built into .ros2cli/ (git-ignored) against the project's
# venv, when the sources of these tools sit beside the repository (../shared/ros2-jazzy-cli/, as
# in CI). In a plain clone nothing happens and the tests that need the tools skip, saying why (a
# ROS 2 Jazzy install on PATH serves them as well). Idempotent: a build from the same sources for
# the same venv is kept (seconds); a first build takes about a minute.
#
#   scripts/ros2cli.sh        (make test runs it)
#   source scripts/env.sh && source .ros2cli/env.sh      then: ros2 launch sfc_bringup ...
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${SFC_VENV:-$ROOT/.venv}"
SRC="$ROOT/../shared/ros2-jazzy-cli"
[ -f "$SRC/build.sh" ] || exit 0
[ -x "$VENV/bin/python" ] || { echo "ros2cli: no venv at $VENV (run make setup first)" >&2; exit 1; }
bash "$SRC/build.sh" "$ROOT/.ros2cli" "$VENV"
