"""launch/flm.launch.py read without ``launch`` installed: its arguments and what it starts.

The launch packages are not installable from PyPI here, so these checks parse the file: the
declared arguments (names, defaults, choices, descriptions), the files it names, and the idioms
(FindPackageShare + PathJoinSubstitution, IfCondition on ``record``). Where ``launch_ros`` is
importable the description is also built for real (tests/packaging runs ``ros2 launch``).
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

BRINGUP = Path(__file__).resolve().parents[2] / 'src' / 'flm_bringup'
LAUNCH = BRINGUP / 'launch' / 'flm.launch.py'

EXPECTED = {
    'controller': ('ismc', ['ismc', 'csmc']),
    'disturbance': ('false', ['true', 'false']),
    'mode': ('lockstep', ['lockstep', 'realtime']),
    'record': ('true', ['true', 'false']),
    'bag': ('', None),
    'params_file': ('', None),
}


@pytest.fixture(scope='module')
def tree():
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


def _arguments(tree):
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, 'id', '') == 'ARGUMENTS' for t in node.targets):
            return ast.literal_eval(node.value)
    pytest.fail('flm.launch.py has no ARGUMENTS literal')


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def test_declared_arguments(tree):
    arguments = _arguments(tree)
    assert list(arguments) == list(EXPECTED)
    for name, (default, choices) in EXPECTED.items():
        got_default, description, got_choices = arguments[name]
        assert got_default == default, name
        assert got_choices == choices, name
        assert len(description) > 20, f'{name} needs a description a person can act on'
    # ...and every one of them goes through DeclareLaunchArgument with its description.
    declare = _calls(tree, 'DeclareLaunchArgument')
    assert declare, 'no DeclareLaunchArgument'
    keywords = {k.arg for call in declare for k in call.keywords}
    assert {'default_value', 'description'} <= keywords


def test_nodes_packages_and_config_files(tree):
    nodes = _calls(tree, 'Node')
    packages = sorted(k.value.value for n in nodes for k in n.keywords if k.arg == 'package')
    assert packages == ['flm_bringup', 'flm_controller', 'flm_plant']
    source = LAUNCH.read_text()
    for name in ('plant_node.yaml', 'recorder.yaml'):
        assert f"'{name}'" in source and (BRINGUP / 'config' / name).is_file()
    for controller in EXPECTED['controller'][1]:
        assert (BRINGUP / 'config' / f'{controller}_node.yaml').is_file()
    assert "_config(f'{controller}_node.yaml')" in source
    assert _calls(tree, 'FindPackageShare') and _calls(tree, 'PathJoinSubstitution')
    conditions = _calls(tree, 'IfCondition')
    assert len(conditions) == 1
    assert ast.unparse(conditions[0]) == "IfCondition(LaunchConfiguration('record'))"
    # The launch arguments reach the plant's parameters under their declared names.
    assert "'disturbance.enabled': LaunchConfiguration('disturbance')" in source
    assert "'mode': LaunchConfiguration('mode')" in source


def test_recorder_bag_parameter_is_declared(tree):
    pytest.importorskip('rclpy')
    from flm_tools.recorder import PARAMETERS

    assert "{'bag':" in LAUNCH.read_text()
    assert 'bag' in PARAMETERS


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not importable here (not on PyPI); the AST checks above cover '
                           'the file, tests/packaging runs ros2 launch where it exists')
def test_description_builds_with_launch_ros():
    from launch.actions import DeclareLaunchArgument

    spec = importlib.util.spec_from_file_location('flm_launch', LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    declared = {a.name: a for a in description.entities if isinstance(a, DeclareLaunchArgument)}
    assert list(declared) == list(EXPECTED)
    for name, (default, choices) in EXPECTED.items():
        assert declared[name].choices == choices
        assert declared[name].description
        assert ''.join(s.text for s in declared[name].default_value) == default
