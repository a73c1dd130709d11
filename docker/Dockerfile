# flm_ros on the official ROS 2 Jazzy image. The workspace is built with exactly the colcon command
# tests/packaging/test_packaging_colcon.py runs (there with temporary bases):
#
#   docker build -f docker/Dockerfile -t flm_ros .          # from the repository root
#   docker run --rm -it flm_ros ros2 pkg executables flm_controller
#   docker compose -f docker/compose.yaml up                # plant, controller, recorder
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-o", "pipefail", "-c"]

# The image has rclpy, launch, launch_ros, the message packages and colcon. Our package.xml's
# python3-* exec_depends come from Ubuntu, except those with no Ubuntu package (their rosdep keys
# end in -pip): pip, pinned as in requirements.txt.
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
      python3-numpy python3-scipy python3-matplotlib python3-yaml python3-zstandard python3-lz4 \
      python3-dask python3-distributed python3-tqdm python3-pip \
 && rm -rf /var/lib/apt/lists/* \
 && pip3 install --no-cache-dir --break-system-packages mcap==1.6.0 mcap-ros2-support==0.6.0 \
      foxglove-sdk==0.30.3 pymoo==0.6.2

WORKDIR /ws
COPY src/ src/
RUN source /opt/ros/jazzy/setup.bash \
 && colcon --log-base log build --base-paths src --build-base build --install-base install \
 && rm -rf build log

COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["bash"]
