# shellcheck shell=bash
# Source this file to get swarmnet's environment: ROS 2 Jazzy (system install or the venv of
# PyPI wheels), the project's Python dependencies, and the built workspace (install/).
# scripts/setup.sh must have run once. Works from bash and zsh; sets SWARMNET_ROOT.

SWARMNET_ROOT=$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)
export SWARMNET_ROOT
SWARMNET_VENV=${SWARMNET_VENV:-$SWARMNET_ROOT/.venv}
export SWARMNET_VENV

# A system ROS 2 Jazzy wins unless SWARMNET_PYPI_ROS=1 asks for the wheels.
if [ -f /opt/ros/jazzy/setup.bash ] && [ "${SWARMNET_PYPI_ROS:-0}" != 1 ]; then
  SWARMNET_ROS_MODE=system
else
  SWARMNET_ROS_MODE=pypi
fi
export SWARMNET_ROS_MODE

if [ "${SWARMNET_ENV_NO_ACTIVATE:-0}" != 1 ]; then
  # ROS's setup files read unset variables: relax nounset while sourcing them.
  case $- in *u*) _swarmnet_nounset=1; set +u ;; *) _swarmnet_nounset=0 ;; esac
  if [ "$SWARMNET_ROS_MODE" = system ]; then
    # shellcheck disable=SC1091
    . /opt/ros/jazzy/setup.bash
  fi
  if [ -f "$SWARMNET_VENV/bin/activate" ]; then
    # shellcheck disable=SC1091
    VIRTUAL_ENV_DISABLE_PROMPT=1 . "$SWARMNET_VENV/bin/activate"
  fi
  if [ -f "$SWARMNET_ROOT/install/setup.bash" ]; then
    # shellcheck disable=SC1091
    . "$SWARMNET_ROOT/install/setup.bash"
  fi
  if [ "$SWARMNET_ROS_MODE" = pypi ]; then
    # The wheels' packages live in the venv prefix; keep it on the ament index after
    # install/setup.bash, or std_msgs and friends are "not found".
    case ":${AMENT_PREFIX_PATH:-}:" in
      *":$SWARMNET_VENV:"*) ;;
      *) export AMENT_PREFIX_PATH="${AMENT_PREFIX_PATH:+$AMENT_PREFIX_PATH:}$SWARMNET_VENV" ;;
    esac
    export CMAKE_PREFIX_PATH="${CMAKE_PREFIX_PATH:+$CMAKE_PREFIX_PATH:}$SWARMNET_VENV"
  fi
  export ROS_LOG_DIR=${ROS_LOG_DIR:-$SWARMNET_ROOT/log/ros}
  [ "$_swarmnet_nounset" = 1 ] && set -u
  unset _swarmnet_nounset
fi
