"""Show the rig in RViz: robot_state_publisher with the description, rviz2 with its config.

    ros2 launch flm_bringup flm.launch.py rviz:=true           # the rig and its view (includes this file)
    ros2 launch flm_description view.launch.py rviz:=true      # the view only, next to a running rig

``robot_state_publisher`` reads ``share/flm_description/urdf/flm.urdf`` and turns
``flm/joint_states`` (hub, link) into ``/tf``, the link bent through its mimic joints; ``rviz2`` opens
``share/flm_description/rviz/flm.rviz``. Both start only with ``rviz:=true``, and only where their
packages are installed (a full ROS install: neither comes from PyPI); where one is missing the launch
says so and runs on without the view.
"""

from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

#: The packages the view needs (not installable from PyPI).
VIEWERS = ('robot_state_publisher', 'rviz2')


def _installed(package):
    try:
        get_package_share_directory(package)
    except PackageNotFoundError:
        return False
    return True


def _viewers(context):
    missing = [package for package in VIEWERS if not _installed(package)]
    if missing:
        return [LogInfo(condition=IfCondition(LaunchConfiguration('rviz')),
                        msg=f"rviz:=true: {' and '.join(missing)} not installed (a full ROS install has "
                            'them); running without the robot view')]
    share = get_package_share_directory('flm_description')
    with open(f'{share}/urdf/flm.urdf', encoding='utf-8') as stream:
        description = stream.read()
    return [
        Node(
            package='robot_state_publisher', executable='robot_state_publisher',
            name='robot_state_publisher', output='screen',
            condition=IfCondition(LaunchConfiguration('rviz')),
            parameters=[{'robot_description': ParameterValue(description, value_type=str)}],
            remappings=[('joint_states', 'flm/joint_states')],
        ),
        Node(
            package='rviz2', executable='rviz2', name='rviz2', output='screen',
            condition=IfCondition(LaunchConfiguration('rviz')),
            arguments=['-d', PathJoinSubstitution([FindPackageShare('flm_description'), 'rviz', 'flm.rviz'])],
        ),
    ]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument('rviz', default_value='false', choices=['true', 'false'],
                              description='start robot_state_publisher (flm_description URDF) and rviz2 '
                                          'with share/flm_description/rviz/flm.rviz, where installed'),
        OpaqueFunction(function=_viewers),
    ])
