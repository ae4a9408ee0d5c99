# Source this to work in the pip ROS 2 environment:  source env.sh
# It activates .venv, makes the pip ROS wheels' ament index visible, and overlays ros2_ws/install.
# `source env.sh --no-workspace` skips the overlay (used by `make build`).
_nerfdyn_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck disable=SC1091
source "${_nerfdyn_root}/.venv/bin/activate"
case ":${AMENT_PREFIX_PATH:-}:" in
  *":${VIRTUAL_ENV}:"*) ;;
  *) export AMENT_PREFIX_PATH="${VIRTUAL_ENV}${AMENT_PREFIX_PATH:+:${AMENT_PREFIX_PATH}}" ;;
esac
if [ "${1:-}" != "--no-workspace" ] && [ -f "${_nerfdyn_root}/ros2_ws/install/setup.bash" ]; then
  # colcon's scripts read unset variables; relax nounset while sourcing them.
  _nerfdyn_u=$(set +o | grep nounset); set +u
  # shellcheck disable=SC1091
  source "${_nerfdyn_root}/ros2_ws/install/setup.bash"
  eval "${_nerfdyn_u}"; unset _nerfdyn_u
fi
unset _nerfdyn_root
