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
import signal
import sys
from pathlib import Path

import pytest
import rosutil

BRINGUP = Path(__file__).resolve().parents[2] / 'src' / 'flm_bringup'
LAUNCH = BRINGUP / 'launch' / 'flm.launch.py'

EXPECTED = {
    'controller': ('ismc', ['csmc', 'ismc', 'dcsmc', 'dismc']),
    'observer': ('false', ['true', 'false']),
    'disturbance': ('false', ['true', 'false']),
    'mode': ('lockstep', ['lockstep', 'realtime']),
    'duration': ('', None),
    'link_model': ('', None),
    'link_modes': ('', None),
    'modal_damping': ('', None),
    'record': ('true', ['true', 'false']),
    'bag': ('', None),
    'params_file': ('', None),
    'start_timeout': ('60', None),
    'compose': ('false', ['true', 'false']),
}


@pytest.fixture(scope='module')
def tree():
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def test_declared_arguments(tree):
    """The launch file declares every argument of the system definition, with its description."""
    from flm_bringup.system import CONTROLLERS, LAUNCH_ARGUMENTS

    assert list(LAUNCH_ARGUMENTS) == list(EXPECTED)
    assert LAUNCH_ARGUMENTS['controller'][2] == list(CONTROLLERS)
    for name, (default, choices) in EXPECTED.items():
        got_default, description, got_choices = LAUNCH_ARGUMENTS[name]
        assert got_default == default, name
        assert got_choices == choices, name
        assert len(description) > 20, f'{name} needs a description a person can act on'
    declare = _calls(tree, 'DeclareLaunchArgument')
    assert len(declare) == 1, 'one DeclareLaunchArgument, over the definition\'s LAUNCH_ARGUMENTS'
    keywords = {k.arg for k in declare[0].keywords}
    assert {'default_value', 'description'} <= keywords
    loops = [ast.unparse(c.iter) for c in ast.walk(tree) if isinstance(c, ast.comprehension)]
    assert 'LAUNCH_ARGUMENTS.items()' in loops


def test_the_launch_starts_what_the_plan_says(tree):
    """Its processes, nodes and parameter layers are rig_plan's and rig_processes' (what flm run
    starts), and rig_starter."""
    imports = [n for n in tree.body if isinstance(n, ast.ImportFrom) and n.module == 'flm_bringup.system']
    assert sorted(a.name for n in imports for a in n.names) == ['LAUNCH_ARGUMENTS', 'NODES', 'rig_plan',
                                                                 'rig_processes']
    nodes = [{k.arg: ast.unparse(k.value) for k in n.keywords} for n in _calls(tree, 'Node')]
    assert len(nodes) == 3, 'a Node for a process of one node, one for a composed process, rig_starter'
    single, composed = (kw for kw in nodes if kw['package'] != 'starter.package')
    assert single['package'] == 'start.node.package'
    assert single['executable'] == 'start.node.executable' and single['name'] == 'start.node.name'
    assert single['parameters'] == '[*map(str, start.files), start.overrides]'
    # a composed process keeps its nodes' names (no name=), its options, its files and the
    # per-node overrides file last
    assert 'name' not in composed
    assert composed['executable'] == 'process.executable'
    assert composed['arguments'] == 'list(process.arguments)'
    assert composed['parameters'] == '[*map(str, process.files), _overrides_file(process)]'
    processes = _calls(tree, 'rig_processes')
    assert [ast.unparse(c) for c in processes] == [
        "rig_processes(plan, compose=argument('compose') == 'true')"]
    assert 'stream.write(process.overrides_yaml())' in LAUNCH.read_text()
    plans = _calls(tree, 'rig_plan')
    assert len(plans) == 1
    passed = {k.arg for k in plans[0].keywords}
    assert passed == {'observer', 'record', 'params_file', 'bag', 'duration', 'mode', 'disturbance',
                      'node_parameters'}


def test_a_required_node_that_exits_ends_the_launch(tree):
    """Issue 13 item 7: every node gets an OnProcessExit handler that emits Shutdown with a reason;
    rig_starter's only when it fails."""
    handlers = _calls(tree, 'OnProcessExit')
    assert len(handlers) == 1
    keywords = {k.arg: ast.unparse(k.value) for k in handlers[0].keywords}
    assert keywords == {'target_action': 'action', 'on_exit': 'on_exit'}
    assert [ast.unparse(c) for c in _calls(tree, 'Shutdown')] == ['Shutdown(reason=reason)']
    assert _calls(tree, 'LogInfo') and _calls(tree, 'EmitEvent') and _calls(tree, 'RegisterEventHandler')
    required = [ast.unparse(c) for c in _calls(tree, '_required')]
    assert required == ['_required(action, process.name)',
                        '_required(action, starter.name, on_success=False)']
    source = LAUNCH.read_text()
    # a shutdown already under way (Ctrl-C) is not reported once per node
    assert 'if context.is_shutdown or (event.returncode == 0 and not on_success):' in source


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


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not importable here (not on PyPI)')
def test_a_composed_launch_records_the_offline_run(ros_context, processes, tmp_path):
    """compose:=true for real: recorder and composed_loop, each node given its own layers (the
    plant's stop_time and disturbance reach the plant alone), and the bag is the offline run."""
    import numpy as np

    from flm_core.simulation import simulate
    from flm_tools.analysis import analyze_bag

    bag = tmp_path / 'composed.mcap'
    roots = {str(Path(importlib.util.find_spec(name).origin).parents[1])
             for name in ('launch', 'launch_ros', 'osrf_pycommon')}
    path = os.pathsep.join([*sorted(roots), os.environ.get('PYTHONPATH', '')]).rstrip(os.pathsep)
    run = processes.start(sys.executable, '-c', LAUNCH_SERVICE, LAUNCH, 'compose:=true',
                          'controller:=csmc', 'disturbance:=true', 'duration:=2', f'bag:={bag}',
                          extra_env={'PYTHONPATH': path}, name='launch')
    watch = rosutil.DiagnosticsWatch(ros_context)
    ros_context.depend_on([run])  # the launch ending fails the wait at once
    run.wait_for_output(r'rig_starter: recorder, plant_node, csmc_node ready after', timeout=120)
    started = run.output()
    assert '[composed_loop-2]: process started' in started and 'plant_node-' not in started
    # the plant's report at its stop_time: the one the recorder must hold before the launch ends
    ros_context.spin_until(lambda: float(watch.reports.get('/plant_node: plant', {}).get(
        'sim_time', 0.0)) >= 2.0, timeout=120)
    ros_context.spin_for(1.0)  # the recorder takes the last batch
    run.send_signal(signal.SIGINT)
    assert run.wait(timeout=60) == 0, run.describe()
    assert f'recorder: wrote {bag}' in run.output()
    record = analyze_bag(bag)
    offline = simulate('csmc', {'duration': 2.0, 'disturbance.enabled': True})
    np.testing.assert_array_equal(record.states, offline.states)
    np.testing.assert_array_equal(record.voltage, offline.voltage)
    assert rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, processes.token) == []
