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

# The pip wheels have no ros2 CLI: provide `ros2 run <pkg> <exe> [args]` (only that verb) so the
# commands in the README are the same as on a full ROS 2 Jazzy install. A real `ros2` wins.
if ! command -v ros2 >/dev/null 2>&1 || [ "$(type -t ros2)" = "function" ]; then
  ros2() {
    if [ "${1:-}" != "run" ] || [ $# -lt 3 ]; then
      echo "ros2 (nerfdyn pip shim): only 'ros2 run <package> <executable> [args...]' is available here" >&2
      return 2
    fi
    local exe
    exe="$(python -c 'import sys; from ament_index_python.packages import get_package_prefix as p; print(p(sys.argv[1]))' "$2" 2>/dev/null)/lib/$2/$3"
    if [ ! -x "${exe}" ]; then
      echo "ros2 run: no executable '$3' in package '$2' (looked for ${exe})" >&2
      return 1
    fi
    shift 3
    "${exe}" "$@"
  }
fi
