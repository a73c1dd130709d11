"""Bring up the flexible-link rig: plant, one sliding-mode controller and (optionally) the recorder.

    ros2 launch flm_bringup flm.launch.py                       # I-SMC, no disturbance, lockstep
    ros2 launch flm_bringup flm.launch.py controller:=csmc disturbance:=true bag:=runs/csmc_d.mcap
    ros2 launch flm_bringup flm.launch.py params_file:=my_gains.yaml record:=false
    ros2 launch flm_bringup flm.launch.py rviz:=true            # + robot_state_publisher and rviz2
    ros2 launch flm_bringup flm.launch.py --show-args

The nodes, their packages and config files and their order come from the system definition,
:mod:`flm_bringup.system` (``flm run`` starts its processes from the same definition). Each node
reads its own file from ``share/flm_bringup/config`` (``plant_node.yaml``,
``<controller>_node.yaml``, ``recorder.yaml``: the paper's settings), then ``params_file`` (one
YAML with a ``node_name: ros__parameters:`` section per node to override, or ``/**`` for all), then
the launch arguments.

Every node is required: when one exits (a refused parameter, a bag that exists, a crash) the
launch is shut down with the reason printed, so a rig never runs on without its recorder or with
half its nodes.

The nodes start together. In lockstep the plant holds t = 0, re-sending its first sample, until
the controller answers, so the start-up order does not change the run; the recorder, though, may
join after the first samples were sent. ``flm run`` starts the plant paused and resumes it only
once the recorder's status says it is ready (the definition's "ready").
"""

import os

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    IncludeLaunchDescription,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
)
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from flm_bringup.system import rig

#: name -> (default, description, choices or None). A plain literal: tests read it from the AST.
ARGUMENTS = {
    'controller': ('ismc', 'sliding-mode law: ismc (integral SMC, eq 26) or csmc (conventional SMC, '
                   'eq 23)', ['ismc', 'csmc']),
    'disturbance': ('false', "add the paper's eq 27 disturbance, 0.02 sin(t), to every state "
                    'derivative', ['true', 'false']),
    'mode': ('lockstep', 'plant stepping: lockstep (steps once the command for the sample is in; '
             'deterministic) or realtime (wall-clock timer at the plant rate)', ['lockstep', 'realtime']),
    'record': ('true', 'start the MCAP recorder (flm_bringup recorder)', ['true', 'false']),
    'bag': ('', 'path of the MCAP bag the recorder writes (an existing file is never overwritten); '
            "empty: the recorder's default name", None),
    'params_file': ('', 'extra parameter YAML applied after the per-node config files, with a '
                    'node_name: ros__parameters: section per node (or /** for all); empty: none',
                    None),
}


def _config(name):
    """A file of share/flm_bringup/config."""
    return PathJoinSubstitution([FindPackageShare('flm_bringup'), 'config', name])


def _required(action, name):
    """End the launch, saying why, when the node of ``action`` exits (unless it is ending anyway)."""
    def on_exit(event, context):
        if context.is_shutdown:
            return None
        reason = f'{name} exited with status {event.returncode}: the rig needs every node'
        return [LogInfo(msg=f'flm.launch.py: {reason}; shutting down'),
                EmitEvent(event=Shutdown(reason=reason))]

    return RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))


def _nodes(context):
    # An empty string is not a valid parameter value or file for launch_ros, so the optional
    # params_file and bag are resolved here and left out when empty.
    controller = LaunchConfiguration('controller').perform(context)
    params_file = LaunchConfiguration('params_file').perform(context)
    bag = LaunchConfiguration('bag').perform(context)
    extra = []
    if params_file:
        params_file = os.path.abspath(os.path.expanduser(params_file))
        if not os.path.isfile(params_file):
            raise RuntimeError(f'params_file:={params_file} is not a file')
        extra = [params_file]
    # What the launch arguments set, by role, after the files.
    overrides = {
        'plant': [{'mode': LaunchConfiguration('mode'),
                   'disturbance.enabled': LaunchConfiguration('disturbance')}],
        'recorder': [{'bag': os.path.abspath(os.path.expanduser(bag))}] if bag else [],
    }
    actions = []
    for node in rig(controller):
        action = Node(
            package=node.package, executable=node.executable, name=node.name, output='screen',
            parameters=[_config(node.config), *extra, *overrides.get(node.role, [])],
            condition=(IfCondition(LaunchConfiguration('record')) if node.role == 'recorder'
                       else None),
        )
        actions += [action, _required(action, node.name)]
    return actions


def _robot_view():
    # rviz:=true (declared there): robot_state_publisher + rviz2, where installed (issue 16).
    return IncludeLaunchDescription(PythonLaunchDescriptionSource(
        PathJoinSubstitution([FindPackageShare('flm_description'), 'launch', 'view.launch.py'])))


def generate_launch_description():
    arguments = [
        DeclareLaunchArgument(name, default_value=default, description=description,
                              **({'choices': choices} if choices else {}))
        for name, (default, description, choices) in ARGUMENTS.items()
    ]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes), _robot_view()])
