# shellcheck shell=bash
# The one line a user needs after `make setup`:   source scripts/env.sh
# Puts the project's venv, the ROS 2 Jazzy wheels and the built ros_ws/ on the environment, without
# the re-exec that ros-wheels-bootstrapper would otherwise do on every Python start.
_sfc_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
export SFC_ROOT="$_sfc_root"
export SFC_VENV="${SFC_VENV:-$_sfc_root/.venv}"
_sfc_site="$SFC_VENV/lib/python3.11/site-packages"
_sfc_libs="$SFC_VENV/lib"
for _d in "$_sfc_site"/ros_*.libs; do [ -d "$_d" ] && _sfc_libs="$_sfc_libs:$_d"; done
case ":${LD_LIBRARY_PATH:-}:" in *":$SFC_VENV/lib:"*) ;; *) export LD_LIBRARY_PATH="$_sfc_libs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}";; esac
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export VIRTUAL_ENV="$SFC_VENV"
case ":$PATH:" in *":$SFC_VENV/bin:"*) ;; *) export PATH="$SFC_VENV/bin:$PATH";; esac
case ":$PATH:" in *":$_sfc_root/bin:"*) ;; *) export PATH="$_sfc_root/bin:$PATH";; esac
export ROS_DISTRO=jazzy
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
if [ -f "$_sfc_root/ros_ws/install/setup.bash" ] && [ -n "${BASH_VERSION:-}" ]; then
  # shellcheck disable=SC1091
  source "$_sfc_root/ros_ws/install/setup.bash"
elif [ -f "$_sfc_root/ros_ws/install/setup.sh" ]; then
  # shellcheck disable=SC1091
  COLCON_CURRENT_PREFIX="$_sfc_root/ros_ws/install" . "$_sfc_root/ros_ws/install/setup.sh"
fi
# The plain Python packages of the checkout (not ROS packages, so not on the workspace's paths):
# `python -m sfc_bench.mpc`, `python -m sfc_cli`, scripts that import the experiment layer
for _p in sfc_case_study2 sfc_bench sfc_experiments sfc_cli; do
  case ":${PYTHONPATH:-}:" in *":$_sfc_root/$_p:"*) ;; *) export PYTHONPATH="$_sfc_root/$_p${PYTHONPATH:+:$PYTHONPATH}";; esac
done
# The venv root must stay on the ament index after the workspace is sourced (std_msgs etc. live there).
case ":${AMENT_PREFIX_PATH:-}:" in *":$SFC_VENV:"*) ;; *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$SFC_VENV";; esac
case ":${CMAKE_PREFIX_PATH:-}:" in *":$SFC_VENV:"*) ;; *) export CMAKE_PREFIX_PATH="${CMAKE_PREFIX_PATH:+$CMAKE_PREFIX_PATH:}$SFC_VENV";; esac
unset _sfc_root _sfc_site _sfc_libs _d _p
