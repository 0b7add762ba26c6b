# Source me. The network rule: no DDS traffic off loopback, ever.
# ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST keeps discovery on this machine; a per-run domain id
# keeps concurrent runs apart; ROS_LOCALHOST_ONLY (deprecated) stays unset.
_venv="${VENV:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/.venv}"
unset ROS_LOCALHOST_ONLY
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
case "$ROS_AUTOMATIC_DISCOVERY_RANGE" in
  LOCALHOST|OFF) ;;
  *) echo "ros_env.sh: ROS_AUTOMATIC_DISCOVERY_RANGE must be LOCALHOST or OFF here" >&2; return 1 ;;
esac
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 101 ))}"
export AMENT_PREFIX_PATH="$_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export PATH="$_venv/bin:$PATH"
unset _venv
