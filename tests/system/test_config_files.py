"""config/*.yaml: every key is a parameter its node declares, with a value the node accepts.

Layer 1 checks the files against the spec tables with ROS's typing rules (a double parameter
refuses an integer; an array holds one type); layer 2 starts each node class on the file in a
private context and reads the values back, so a key the node does not declare (ROS ignores it
silently) or a value it refuses fails here.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import yaml

from flm_bringup.params import flatten_parameters
from flm_core.errors import FlmParameterError

CONFIG = Path(__file__).resolve().parents[2] / 'src' / 'flm_bringup' / 'config'
FILES = {'plant_node': 'plant_node.yaml', 'ismc_node': 'ismc_node.yaml', 'csmc_node': 'csmc_node.yaml',
         'dcsmc_node': 'dcsmc_node.yaml', 'dismc_node': 'dismc_node.yaml',
         'observer_node': 'observer_node.yaml', 'recorder': 'recorder.yaml'}
#: Declared by rclpy on every node.
RCLPY = {'use_sim_time': False, 'start_type_description_service': True}


def _load(node):
    data = yaml.safe_load((CONFIG / FILES[node]).read_text())
    assert list(data) == [node], f'{FILES[node]} must hold exactly one section, {node}'
    assert list(data[node]) == ['ros__parameters']
    return flatten_parameters(data[node]['ros__parameters'])


def _node_specs(node):
    """{name: spec} of what the node declares (ParameterSpec for ours, descriptor tuples for the recorder)."""
    pytest.importorskip('rclpy')
    if node == 'plant_node':
        from flm_plant.plant_node import plant_node_specs
        return {s.name: s for s in plant_node_specs('paper')}
    if node == 'ismc_node':
        from flm_controller.ismc_node import IsmcNode
        return {s.name: s for s in IsmcNode.parameter_specs()}
    if node == 'csmc_node':
        from flm_controller.csmc_node import CsmcNode
        return {s.name: s for s in CsmcNode.parameter_specs()}
    if node in ('dcsmc_node', 'dismc_node', 'observer_node'):
        from flm_bringup.params import node_parameter_specs
        return node_parameter_specs(node)
    from flm_tools.recorder import PARAMETERS
    return dict(PARAMETERS)


def _ros_type_ok(kind, value):
    """ROS's strictness: the YAML type must be the parameter type, no int -> double promotion."""
    if kind == 'bool':
        return isinstance(value, bool)
    if kind == 'int':
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == 'float':
        return isinstance(value, float)
    if kind == 'str':
        return isinstance(value, str)
    return isinstance(value, list) and value and all(isinstance(v, float) for v in value)


def _check_recorder_value(name, value, entry):
    from rcl_interfaces.msg import ParameterType

    default, descriptor = entry
    kinds = {ParameterType.PARAMETER_DOUBLE: 'float', ParameterType.PARAMETER_INTEGER: 'int',
             ParameterType.PARAMETER_STRING: 'str', ParameterType.PARAMETER_BOOL: 'bool'}
    kind = kinds.get(descriptor.type)
    assert kind is not None, f'{name}: set a {descriptor.type} parameter in the YAML with care'
    assert _ros_type_ok(kind, value), f'recorder {name} = {value!r} is not a {kind}'
    for bounds in list(descriptor.floating_point_range) + list(descriptor.integer_range):
        assert bounds.from_value <= value <= bounds.to_value, f'recorder {name} = {value!r} out of range'


@pytest.mark.parametrize('node', list(FILES), ids=list(FILES))
def test_every_key_is_declared_with_a_valid_value(node):
    values = _load(node)
    specs = _node_specs(node)
    assert values, f'{FILES[node]} is empty'
    for name, value in values.items():
        if name in RCLPY:
            assert isinstance(value, bool), f'{node} {name} must be a bool'
            continue
        assert name in specs, f'{FILES[node]}: {node} declares no parameter {name!r}'
        spec = specs[name]
        if node == 'recorder':
            _check_recorder_value(name, value, spec)
            continue
        assert _ros_type_ok(spec.kind, value), (
            f'{FILES[node]}: {name} = {value!r} must be a {spec.kind} for ROS (write 5.0, not 5)')
        try:
            spec.validate(value)
        except FlmParameterError as error:
            pytest.fail(f'{FILES[node]}: {error}')


#: Rig settings the files set on purpose away from the node's default (the file says why).
DELIBERATE = {'plant_node': {'command_timeout'}}


@pytest.mark.parametrize('node', ['plant_node', 'ismc_node', 'csmc_node', 'dcsmc_node', 'dismc_node',
                                  'observer_node'])
def test_files_hold_the_defaults_so_they_document_the_paper_runs(node):
    """The paper's settings are the defaults; the files must not drift from them."""
    specs = _node_specs(node)
    for name, value in _load(node).items():
        if name in RCLPY or name in DELIBERATE.get(node, ()):
            continue
        default = specs[name].default
        if isinstance(default, float):
            assert math.isclose(value, default, rel_tol=0, abs_tol=0), f'{node} {name}'
        else:
            assert value == default, f'{node} {name}: {value!r} != default {default!r}'


def test_the_papers_settings():
    plant = _load('plant_node')
    assert plant['preset'] == 'paper'
    assert plant['rate'] == 1000.0
    assert plant['mode'] == 'lockstep'
    assert plant['initial_state'] == [0.1, 0.0, 0.0, 0.0]
    assert plant['disturbance.enabled'] is False
    assert plant['disturbance.amplitude'] == [0.02] * 4  # eq 27
    assert plant['disturbance.frequency'] == [1.0] * 4
    assert plant['k_g'] == 70.0
    for controller in ('ismc_node', 'csmc_node'):
        gains = _load(controller)
        assert (gains['switching_gain'], gains['lambda'], gains['exponent']) == (5.0, 2.0, 0.5)
        assert gains['reference.type'] == 'paper'
        assert (gains['reference.sin_amplitude'], gains['reference.cos_amplitude'],
                gains['reference.frequency']) == (0.3, 0.2, 0.5)  # eq 28
        assert gains['use_sim_time'] is True
        assert gains['switching'] == 'power'


@pytest.mark.parametrize('node', list(FILES), ids=list(FILES))
def test_the_node_started_on_its_file_has_every_value(node, ros_domain, tmp_path):
    """Layer 2: the node class reads the file through rcl exactly as given."""
    import rosutil

    args = ['--ros-args', '--params-file', str(CONFIG / FILES[node])]
    with rosutil.private_context(ros_domain.domain_id, args) as context:
        if node == 'plant_node':
            from flm_plant.plant_node import PlantNode
            instance = PlantNode(context=context)
        elif node == 'ismc_node':
            from flm_controller.ismc_node import IsmcNode
            instance = IsmcNode(context=context)
        elif node == 'csmc_node':
            from flm_controller.csmc_node import CsmcNode
            instance = CsmcNode(context=context)
        elif node == 'dcsmc_node':
            from flm_controller.dcsmc_node import DcsmcNode
            instance = DcsmcNode(context=context)
        elif node == 'dismc_node':
            from flm_controller.dismc_node import DismcNode
            instance = DismcNode(context=context)
        elif node == 'observer_node':
            from flm_controller.observer_node import ObserverNode
            instance = ObserverNode(context=context)
        else:
            from flm_tools.recorder import Recorder
            instance = Recorder(context=context, bag=str(tmp_path / 'config.mcap'))
        try:
            for name, value in _load(node).items():
                assert instance.has_parameter(name), f'{node} did not declare {name}'
                actual = instance.get_parameter(name).value
                actual = list(actual) if hasattr(actual, 'tolist') or isinstance(actual, tuple) else actual
                assert actual == value, f'{node} {name}: {actual!r} != {value!r}'
        finally:
            instance.destroy_node()


def test_plant_file_says_which_value_is_not_the_default():
    """Issue 13 item 11: the header must not claim every value is the default."""
    text = (CONFIG / 'plant_node.yaml').read_text()
    header = text.split('\nplant_node:')[0]
    assert 'except\n# command_timeout: 2.0 s here' in header
    assert "default of 0.5 s" in header
    specs = _node_specs('plant_node')
    assert specs['command_timeout'].default == 0.5 and _load('plant_node')['command_timeout'] == 2.0
