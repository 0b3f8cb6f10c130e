# Source me: the virtual environment, the colcon workspace, and DDS kept on loopback.
#   source scripts/env.sh
_acc_root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export ROS_AUTOMATIC_DISCOVERY_RANGE=${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}
# what a ROS installation's setup script says of itself (ros2 doctor checks them): the PyPI
# wheels of requirements.lock are ROS 2 Kilted (rclpy 9.1)
export ROS_VERSION=2 ROS_PYTHON_VERSION=3 ROS_DISTRO=${ROS_DISTRO:-kilted}
# shellcheck disable=SC1091
source "$_acc_root/.venv/bin/activate"
export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
if [ -f "$_acc_root/ros2_ws/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  source "$_acc_root/ros2_ws/install/setup.bash"
fi
unset _acc_root
