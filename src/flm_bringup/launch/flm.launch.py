"""Bring up the flexible-link rig: plant, one sliding-mode controller and (optionally) the recorder.

    ros2 launch flm_bringup flm.launch.py                       # I-SMC, no disturbance, lockstep
    ros2 launch flm_bringup flm.launch.py controller:=csmc disturbance:=true bag:=runs/csmc_d.mcap
    ros2 launch flm_bringup flm.launch.py controller:=dismc observer:=true duration:=35
    ros2 launch flm_bringup flm.launch.py params_file:=my_gains.yaml record:=false
    ros2 launch flm_bringup flm.launch.py rviz:=true            # + robot_state_publisher and rviz2
    ros2 launch flm_bringup flm.launch.py compose:=true duration:=35  # the loop in one process
    ros2 launch flm_bringup flm.launch.py --show-args

The rig is the one ``flm run`` starts, from the same definition (:mod:`flm_bringup.system`):
:func:`~flm_bringup.system.rig_plan` gives the nodes, their packages, their start order and their
parameter layers (each node's file of ``share/flm_bringup/config``, then ``params_file``, a YAML
with a ``node_name: ros__parameters:`` section per node or ``/**`` for all, then the launch
arguments), every law of :data:`~flm_bringup.system.CONTROLLERS`, and ``observer:=true`` puts
observer_node between plant and controller; ``compose:=true`` runs plant, observer and controller
in one ``composed_loop`` process (:func:`~flm_bringup.system.rig_processes`). The plant starts
paused; ``rig_starter`` resumes it once :func:`~flm_bringup.system.start_problems` is empty
(every node up, the recorder holding every snapshot and matched to every per-sample publisher,
every node's per-sample endpoints matched), the rule ``flm run`` applies, so the bag holds the run
from sample 0.

Every node is required: when one exits (a refused parameter, a bag that exists, a crash), or
``rig_starter`` gives up (it names what never came up), the launch is shut down with the reason
printed, so a rig never runs on without its recorder or with half its nodes.
"""

import os
import tempfile

from launch import LaunchDescription
from launch.actions import (
    DeclareLaunchArgument,
    EmitEvent,
    IncludeLaunchDescription,
    LogInfo,
    OpaqueFunction,
    RegisterEventHandler,
)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.launch_description_sources import PythonLaunchDescriptionSource
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

from flm_bringup.system import LAUNCH_ARGUMENTS, NODES, rig_plan, rig_processes


def _required(action, name, on_success=True):
    """End the launch, saying why, when the node of ``action`` exits (unless it is ending anyway);
    with ``on_success=False`` only when it exits non-zero (rig_starter's exit 0 means done).
    """
    def on_exit(event, context):
        if context.is_shutdown or (event.returncode == 0 and not on_success):
            return None
        reason = f'{name} exited with status {event.returncode}: the rig needs every node'
        return [LogInfo(msg=f'flm.launch.py: {reason}; shutting down'),
                EmitEvent(event=Shutdown(reason=reason))]

    return RegisterEventHandler(OnProcessExit(target_action=action, on_exit=on_exit))


def _overrides_file(process):
    """A composed process's per-node overrides as a parameter file (launch_ros writes its own
    for dict parameters the same way, in the temporary directory).
    """
    with tempfile.NamedTemporaryFile('w', prefix=f'{process.name}_', suffix='.yaml',
                                     delete=False) as stream:
        stream.write(process.overrides_yaml())
    return stream.name


def _nodes(context):
    def argument(name):
        return LaunchConfiguration(name).perform(context)

    controller = argument('controller')
    observer = argument('observer') == 'true'
    record = argument('record') == 'true'
    params_file = argument('params_file')
    if params_file:
        params_file = os.path.abspath(os.path.expanduser(params_file))
        if not os.path.isfile(params_file):
            raise RuntimeError(f'params_file:={params_file} is not a file')
    bag, duration = argument('bag'), argument('duration')
    # The link's settings go to the plant as typed values (its parameters refuse a bad one).
    link = {name: kind(argument(name)) for name, kind in
            (('link_model', str), ('link_modes', int), ('modal_damping', float)) if argument(name)}
    plan = rig_plan(controller, observer=observer, record=record, params_file=params_file or None,
                    bag=os.path.abspath(os.path.expanduser(bag)) if bag else None,
                    duration=float(duration) if duration else None, mode=argument('mode'),
                    disturbance=argument('disturbance') == 'true', node_parameters={'plant_node': link})
    actions = []
    for process in rig_processes(plan, compose=argument('compose') == 'true'):
        if len(process.nodes) == 1:
            start, = process.nodes
            action = Node(package=start.node.package, executable=start.node.executable,
                          name=start.node.name, output='screen',
                          parameters=[*map(str, start.files), start.overrides])
        else:
            # No name: it would rename every node of the process. A dict would reach them all
            # too (launch_ros writes it for /**), so their overrides go in a file keyed by node.
            action = Node(package=NODES[process.executable].package, executable=process.executable,
                          output='screen', arguments=list(process.arguments),
                          parameters=[*map(str, process.files), _overrides_file(process)])
        actions += [action, _required(action, process.name)]
    starter = NODES['rig_starter']
    options = ['--controller', controller, '--timeout', argument('start_timeout')]
    options += (['--observer'] if observer else []) + ([] if record else ['--no-record'])
    action = Node(package=starter.package, executable=starter.executable, name=starter.name,
                  output='screen', arguments=options)
    return actions + [action, _required(action, starter.name, on_success=False)]


def _robot_view():
    # rviz:=true (declared there): robot_state_publisher + rviz2, where installed (issue 16).
    return IncludeLaunchDescription(PythonLaunchDescriptionSource(
        PathJoinSubstitution([FindPackageShare('flm_description'), 'launch', 'view.launch.py'])))


def generate_launch_description():
    arguments = [
        DeclareLaunchArgument(name, default_value=default, description=description,
                              **({'choices': choices} if choices else {}))
        for name, (default, description, choices) in LAUNCH_ARGUMENTS.items()
    ]
    return LaunchDescription([*arguments, OpaqueFunction(function=_nodes), _robot_view()])
