"""launch/flm.launch.py read without ``launch`` installed: its arguments and what it starts.

The launch packages are not installable from PyPI here, so these checks parse the file: the
declared arguments (names, defaults, choices, descriptions), the files it names, and the idioms
(FindPackageShare + PathJoinSubstitution, IfCondition on ``record``). Where ``launch_ros`` is
importable the description is also built for real (tests/packaging runs ``ros2 launch``).
"""

from __future__ import annotations

import ast
import importlib.util
import os
import sys
from pathlib import Path

import pytest
import rosutil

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
    """The nodes, packages and config files come from the system definition, not from here."""
    imports = [n for n in tree.body if isinstance(n, ast.ImportFrom) and n.module == 'flm_bringup.system']
    assert [a.name for n in imports for a in n.names] == ['rig']
    nodes = _calls(tree, 'Node')
    assert len(nodes) == 1, 'one Node per node of the rig, built in a loop over rig(controller)'
    keywords = {k.arg: ast.unparse(k.value) for k in nodes[0].keywords}
    assert keywords['package'] == 'node.package' and keywords['executable'] == 'node.executable'
    assert keywords['name'] == 'node.name'
    assert keywords['parameters'].startswith('[_config(node.config)')
    source = LAUNCH.read_text()
    assert 'for node in rig(controller):' in source
    for controller in EXPECTED['controller'][1]:
        assert (BRINGUP / 'config' / f'{controller}_node.yaml').is_file()
    assert _calls(tree, 'FindPackageShare') and _calls(tree, 'PathJoinSubstitution')
    conditions = _calls(tree, 'IfCondition')
    assert len(conditions) == 1
    assert ast.unparse(conditions[0]) == "IfCondition(LaunchConfiguration('record'))"
    # The launch arguments reach the plant's parameters under their declared names.
    assert "'disturbance.enabled': LaunchConfiguration('disturbance')" in source
    assert "'mode': LaunchConfiguration('mode')" in source


def test_the_definition_gives_the_launch_its_nodes():
    pytest.importorskip('rclpy')
    from flm_bringup.system import rig

    for controller in EXPECTED['controller'][1]:
        nodes = rig(controller)
        assert [(n.package, n.executable) for n in nodes] == [
            ('flm_bringup', 'recorder'), ('flm_plant', 'plant_node'),
            ('flm_controller', f'{controller}_node')]
        for node in nodes:
            assert (BRINGUP / 'config' / node.config).is_file()


def test_a_required_node_that_exits_ends_the_launch(tree):
    """Issue 13 item 7: every node gets an OnProcessExit handler that emits Shutdown with a reason."""
    handlers = _calls(tree, 'OnProcessExit')
    assert len(handlers) == 1
    keywords = {k.arg: ast.unparse(k.value) for k in handlers[0].keywords}
    assert keywords == {'target_action': 'action', 'on_exit': 'on_exit'}
    assert [ast.unparse(c) for c in _calls(tree, 'Shutdown')] == ['Shutdown(reason=reason)']
    assert _calls(tree, 'LogInfo') and _calls(tree, 'EmitEvent') and _calls(tree, 'RegisterEventHandler')
    source = LAUNCH.read_text()
    assert 'actions += [action, _required(action, node.name)]' in source
    # a shutdown already under way (Ctrl-C) is not reported once per node
    assert 'if context.is_shutdown:' in source


def test_recorder_bag_parameter_is_declared(tree):
    pytest.importorskip('rclpy')
    from flm_tools.recorder import PARAMETERS

    assert "[{'bag':" in LAUNCH.read_text()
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


LAUNCH_SERVICE = r'''
import sys
import launch
from launch.actions import IncludeLaunchDescription
from launch.launch_description_sources import PythonLaunchDescriptionSource
service = launch.LaunchService()
service.include_launch_description(IncludeLaunchDescription(
    PythonLaunchDescriptionSource(sys.argv[1]),
    launch_arguments=[tuple(a.split(':=', 1)) for a in sys.argv[2:]]))
sys.exit(service.run())
'''


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not importable here (not on PyPI)')
def test_launch_ends_when_the_recorder_refuses_its_bag(processes, tmp_path):
    """Issue 13 item 7, for real: bag:=EXISTING makes the recorder exit 2, and the launch ends
    with the reason instead of running plant and controller unrecorded."""
    existing = tmp_path / 'existing.mcap'
    existing.write_bytes(b'precious')
    roots = {str(Path(importlib.util.find_spec(name).origin).parents[1])
             for name in ('launch', 'launch_ros', 'osrf_pycommon')}
    path = os.pathsep.join([*sorted(roots), os.environ.get('PYTHONPATH', '')]).rstrip(os.pathsep)
    run = processes.start(sys.executable, '-c', LAUNCH_SERVICE, LAUNCH, 'record:=true',
                          f'bag:={existing}', extra_env={'PYTHONPATH': path}, name='launch')
    run.wait(timeout=120)
    output = run.output()
    assert 'recorder: error: ' in output and 'already exists' in output
    assert 'flm.launch.py: recorder exited with status 2: the rig needs every node; shutting down' in output
    assert existing.read_bytes() == b'precious'
    assert rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, processes.token) == []
