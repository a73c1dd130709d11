# plant, controller and recorder as three containers on one ROS domain; the bag lands in the
# `bags` volume. From the repository root:
#
#   docker compose -f docker/compose.yaml up --build
#   CONTROLLER=csmc STOP_TIME=20.0 docker compose -f docker/compose.yaml up
#   docker compose -f docker/compose.yaml run --rm recorder ls -l /bags
#
# The containers share a bridge network, so discovery must reach the subnet (not LOCALHOST).
# In lockstep (the default) the plant waits at t = 0 until the controller answers; with
# STOP_TIME > 0 it stops stepping at that sim time and the recorder keeps the bag open until
# `docker compose down` (SIGINT to each container) closes it. As in every recorded rig
# (flm_bringup.system.rig_plan), the plant hands the recorder the per-sample topics in batches
# (`sample_tap`): the recorder reads none of the loop's topics.
name: flm_ros

x-flm: &flm
  image: flm_ros:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment:
    ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-42}
    RMW_IMPLEMENTATION: rmw_fastrtps_cpp
    ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET
    # `docker stop` sends SIGINT (a node's Ctrl-C) to the whole group: `ros2 run` and its node
    TINI_KILL_PROCESS_GROUP: "1"
  volumes:
    - bags:/bags
  init: true
  stop_signal: SIGINT
  stop_grace_period: 20s

services:
  plant:
    <<: *flm
    command: >-
      ros2 run flm_plant plant_node --ros-args
      --params-file /ws/install/flm_bringup/share/flm_bringup/config/plant_node.yaml
      -p stop_time:=${STOP_TIME:-20.0} -p sample_tap:=true
  controller:
    <<: *flm
    command: >-
      ros2 run flm_controller ${CONTROLLER:-ismc}_node --ros-args
      --params-file /ws/install/flm_bringup/share/flm_bringup/config/${CONTROLLER:-ismc}_node.yaml
  recorder:
    <<: *flm
    command: >-
      ros2 run flm_bringup recorder --ros-args
      --params-file /ws/install/flm_bringup/share/flm_bringup/config/recorder.yaml
      -p bag:=/bags/${CONTROLLER:-ismc}.mcap -p sample_tap:=true

volumes:
  bags:
