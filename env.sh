# Source this (after `make build`) for an interactive shell with everything the Makefile uses:
#   source env.sh && iltd3 --help && navigator --help
# It activates .venv, makes rclpy's wheels visible to the ament index, overlays the colcon install, puts the
# package's executables (lib/iltd3_nav, where `ros2 run` finds them) on PATH, and keeps DDS on loopback
# unless you set ROS_AUTOMATIC_DISCOVERY_RANGE yourself.
_iltd3_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
case ":${PYTHONPATH:-}:${AMENT_PREFIX_PATH:-}:" in
  *:/opt/ros/*) echo "env.sh: this shell has a system ROS sourced (/opt/ros): its Python 3.12 packages would mix" \
                     "with .venv's 3.11 ones; open a fresh shell for .venv, or use the README's ROS 2 Jazzy path" >&2 ;;
esac
source "$_iltd3_root/.venv/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
source "$_iltd3_root/install/setup.bash"
export PATH="$_iltd3_root/install/iltd3_nav/lib/iltd3_nav:$PATH"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
unset _iltd3_root
