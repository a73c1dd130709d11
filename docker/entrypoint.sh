#!/bin/bash
# The ROS 2 Jazzy underlay, then the flm_ros overlay built in /ws/install, then the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
exec "$@"
