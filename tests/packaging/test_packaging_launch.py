"""`ros2 launch flm_bringup flm.launch.py` against the installed package, where launch_ros exists.

launch and launch_ros have no PyPI wheels, so in the project venv these tests skip (tests/bringup
reads the launch file's AST instead). On a full ROS 2 Jazzy install, or a venv with launch_ros
added, they load the INSTALLED launch file through the ament index, as `ros2 launch` does, and
resolve every node it would start to an executable in ``lib/<package>``.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
from pathlib import Path

import packaging_spec as spec
import pytest
import rosutil

if importlib.util.find_spec('launch_ros') is None:
    pytest.skip('launch_ros is not importable here (no PyPI wheel; it comes with a ROS 2 Jazzy install)',
                allow_module_level=True)

from ament_index_python.packages import get_package_share_directory  # noqa: E402
from launch import LaunchContext  # noqa: E402
from launch.actions import DeclareLaunchArgument, OpaqueFunction  # noqa: E402
from launch.launch_description_sources import get_launch_description_from_python_launch_file  # noqa: E402
from launch_ros.actions import Node  # noqa: E402
from launch_ros.substitutions import ExecutableInPackage  # noqa: E402

from flm_bringup.system import LAUNCH_ARGUMENTS  # noqa: E402

#: The launch file's arguments: name -> default (the system definition's).
ARGUMENTS = {name: default for name, (default, _, _) in LAUNCH_ARGUMENTS.items()}


@pytest.fixture(scope='module')
def launch_file():
    path = os.path.join(get_package_share_directory('flm_bringup'), 'launch', 'flm.launch.py')
    assert os.path.isfile(path), f'{path} is not installed'
    return path


def _nodes(launch_file, **arguments):
    """The Node actions the description yields for *arguments* (nothing is started)."""
    description = get_launch_description_from_python_launch_file(launch_file)
    context = LaunchContext()
    context.launch_configurations.update(ARGUMENTS)
    context.launch_configurations.update(arguments)
    nodes = []
    for entity in description.entities:
        if isinstance(entity, OpaqueFunction):
            nodes += [a for a in entity.execute(context) or [] if isinstance(a, Node)]
        elif isinstance(entity, Node):
            nodes.append(entity)
    return context, [n for n in nodes if n.condition is None or n.condition.evaluate(context)]


def test_installed_launch_file_declares_the_issue_arguments(launch_file):
    description = get_launch_description_from_python_launch_file(launch_file)
    declared = {a.name: a for a in description.entities if isinstance(a, DeclareLaunchArgument)}
    assert set(declared) >= {'controller', 'disturbance', 'mode', 'record', 'bag', 'params_file'}
    assert set(declared) == set(ARGUMENTS)
    for name, default in ARGUMENTS.items():
        assert ''.join(s.perform(LaunchContext()) for s in declared[name].default_value) == default
        assert declared[name].description


STARTER = ('flm_bringup', 'rig_starter')


@pytest.mark.parametrize(('arguments', 'expected'), [
    ({}, {('flm_plant', 'plant_node'), ('flm_controller', 'ismc_node'), ('flm_bringup', 'recorder'),
          STARTER}),
    ({'controller': 'csmc', 'record': 'false'},
     {('flm_plant', 'plant_node'), ('flm_controller', 'csmc_node'), STARTER}),
    ({'compose': 'true', 'observer': 'true'},
     {('flm_bringup', 'composed_loop'), ('flm_bringup', 'recorder'), STARTER}),
], ids=['defaults', 'csmc-no-recorder', 'composed'])
def test_every_node_resolves_to_an_installed_executable(launch_file, arguments, expected):
    context, nodes = _nodes(launch_file, **arguments)
    assert {(n.node_package, n.node_executable) for n in nodes} == expected
    for node in nodes:
        path = ExecutableInPackage(node.node_executable, node.node_package).perform(context)
        assert spec.is_executable_file(Path(path)), path


def test_ros2_launch_show_args(launch_file):
    if importlib.util.find_spec('ros2launch') is None:
        pytest.skip('ros2launch (the `ros2 launch` verb) is not importable here')
    ros2 = rosutil.venv_bin() / 'ros2'
    argv = [os.fspath(ros2) if ros2.exists() else 'ros2',
            'launch', 'flm_bringup', 'flm.launch.py', '--show-args']
    result = subprocess.run(argv, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    for name in ARGUMENTS:
        assert f"'{name}':" in result.stdout
