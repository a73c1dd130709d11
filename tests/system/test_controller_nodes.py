"""dcsmc_node and dismc_node: executables in lockstep through observer_node, live damping.* parameters."""

from __future__ import annotations

import numpy as np
import pytest
import rosutil

rclpy = pytest.importorskip('rclpy')

from numpy.testing import assert_allclose, assert_array_equal  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_bringup import system  # noqa: E402
from flm_bringup.tables import node_parameters  # noqa: E402
from flm_controller.csmc_node import CsmcNode  # noqa: E402
from flm_controller.dcsmc_node import DcsmcNode  # noqa: E402
from flm_controller.dismc_node import DismcNode  # noqa: E402
from flm_controller.ismc_node import IsmcNode  # noqa: E402
from flm_core.damping import DAMPING_SPECS, DampingDesign, design_surface  # noqa: E402
from flm_core.errors import FlmParameterError  # noqa: E402
from flm_core.extended import VARIANTS, row_settings  # noqa: E402
from flm_core.model import FlexibleLinkParameters, coefficients  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_ros_common.interface import TOPICS, nanoseconds_from_stamp  # noqa: E402
from flm_ros_common.qos import qos_profile  # noqa: E402

#: case -> (row of flm_core.extended.VARIANTS, feedback of its FEEDBACKS)
CASES = {
    'dcsmc_node-super_twisting': (next(v for v in VARIANTS if v.controller == 'dcsmc'),
                                  'super_twisting'),
    'dismc_node-kalman': (next(v for v in VARIANTS if v.controller == 'dismc'), 'kalman'),
}


class TopicProbe:
    """Last message per header stamp of one JointState topic."""

    def __init__(self, ros, topic):
        self.by_stamp = {}
        self.subscription = ros.node(f"probe_{topic.replace('/', '_')}").create_subscription(
            JointState, topic, self._on_message, qos_profile('data'))

    def _on_message(self, msg):
        self.by_stamp[nanoseconds_from_stamp(msg.header.stamp)] = msg

    def series(self, before_ns, *fields):
        keys = sorted(k for k in self.by_stamp if k < before_ns)
        rows = [[v for name in fields for v in getattr(self.by_stamp[k], name)] for k in keys]
        return np.array(keys), np.array(rows)


@pytest.mark.slow
@pytest.mark.parametrize('case', list(CASES))
def test_executables_in_lockstep_through_the_observer_equal_the_offline_run(
        ros_context, processes, case):
    variant, feedback = CASES[case]
    kind = variant.controller
    duration = 3.0
    ros = ros_context
    states = TopicProbe(ros, TOPICS['joint_states'])
    estimates = TopicProbe(ros, TOPICS['observer_state'])
    commands = TopicProbe(ros, TOPICS['voltage_command'])
    # The probes' readers count among the subscribers each node must have matched, and must
    # have matched every writer themselves.
    watch = rosutil.DiagnosticsWatch(ros, listeners={
        'states': states.subscription, 'estimates': estimates.subscription,
        'commands': commands.subscription})
    # Every parameter of the extended table's row, as flm table --extended --ros starts the nodes.
    parameters = node_parameters(variant, feedback)
    assert set(parameters) == {'plant_node', 'observer_node', f'{kind}_node'}
    assert parameters[f'{kind}_node']['state_topic'] == TOPICS['observer_state']
    # The applied voltage is published once per step (not re-sent): the plant starts paused and
    # is resumed once the rig is ready (the launcher's rule), so the observer cannot miss the first one.
    plant = processes.start('plant_node', *rosutil.ros_param_args(
        {**parameters['plant_node'], 'stop_time': duration, 'start_paused': True}))
    observer = processes.start('observer_node', *rosutil.ros_param_args(parameters['observer_node']))
    controller = processes.start(f'{kind}_node', *rosutil.ros_param_args(parameters[f'{kind}_node']))
    watch.start_rig(system.rig(kind, observer=True, record=False), [plant, observer, controller])
    end_ns = round(duration * 1e9)
    ros.spin_until(lambda: end_ns in states.by_stamp, timeout=300,
                   message=lambda: f'sim reached {max(states.by_stamp, default=0) * 1e-9:.3f} s')
    ros.spin_for(0.3)
    for process in (controller, observer, plant):
        assert process.stop() == 0, process.describe()

    offline = simulate(kind, row_settings(variant, feedback, duration))
    stamps, true_state = states.series(end_ns, 'position', 'velocity')
    assert_array_equal(stamps, np.arange(3000) * 1_000_000)
    assert_array_equal(true_state, offline.states)
    est_stamps, estimate = estimates.series(end_ns, 'position', 'velocity')
    assert_array_equal(est_stamps, stamps)
    assert_array_equal(estimate, offline.estimates)
    cmd_stamps, command = commands.series(end_ns, 'effort')
    assert_array_equal(cmd_stamps, stamps)
    assert_array_equal(command[:, 0], offline.command)
    # The run moved: the link-damping law tracks from x(0) = [0.1, 0, 0, 0] through the estimate.
    assert abs(true_state[-1, 0] - offline.reference[-1, 0]) < 0.01
    assert np.ptp(command[:, 0]) > 0.1


def _params(**values):
    return [Parameter(name, value=value) for name, value in values.items()]


def _set(ros, client, name, value):
    future = client.set_parameters([Parameter(name, value=value)])
    ros.spin_until(future.done, 10.0)
    return future.result().results[0]


@pytest.mark.parametrize('node_class', [DcsmcNode, DismcNode], ids=['dcsmc_node', 'dismc_node'])
def test_damping_parameters_are_declared_live_and_validated(ros_context, node_class):
    ros = ros_context
    node = ros.add(node_class(context=ros.context, parameter_overrides=_params(
        **{'lambda': 10.0, 'damping.link_damping': 0.9})))
    assert node.get_name() == node_class.executable
    for spec in DAMPING_SPECS:
        assert node.has_parameter(spec.name)
    coeffs = coefficients(FlexibleLinkParameters())
    integral = node_class is DismcNode
    assert node.controller.surface == design_surface(DampingDesign(10.0, 0.0, 0.9, integral), coeffs)
    client = AsyncParameterClient(ros.node('param_client'), f'/{node_class.executable}')
    assert client.wait_for_services(timeout_sec=10.0)

    result = _set(ros, client, 'damping.link_frequency', 100.0)
    assert result.successful, result.reason
    assert node.controller.link_frequency == 100.0
    assert node.controller.surface == design_surface(DampingDesign(10.0, 100.0, 0.9, integral), coeffs)
    result = _set(ros, client, 'damping.start_on_surface', False)
    assert result.successful and node.controller.start_on_surface is False
    accepted = node.controller.surface

    refused = [('damping.link_damping', 0.0, 'damping.link_damping'),
               ('law', 'paper', "must be 'model'")]
    if integral:
        # A cross-parameter rule: with this link pair, lambda = 40 would need 1 - k_v <= 0.
        refused.append(('lambda', 40.0, "'damping.link_frequency' = 100.0 cannot be placed"))
    for name, value, reason in refused:
        result = _set(ros, client, name, value)
        assert not result.successful and reason in result.reason, result.reason
    assert node.controller.surface == accepted
    assert node.controller.link_damping == 0.9


def test_the_paper_laws_declare_no_damping_parameters(ros_context):
    for node_class in (CsmcNode, IsmcNode):
        node = ros_context.add(node_class(context=ros_context.context))
        assert not any(node.has_parameter(spec.name) for spec in DAMPING_SPECS)


def test_invalid_start_up_damping_fails_at_construction(ros_context):
    with pytest.raises(FlmParameterError, match="'damping.link_frequency' = 100.0 cannot be placed "
                                                "with lambda = 40.0"):
        DismcNode(context=ros_context.context, parameter_overrides=_params(
            **{'lambda': 40.0, 'damping.link_frequency': 100.0}))


def test_flm_sim_offers_the_damping_laws(capsys):
    import json

    from flm_tools.cli import main

    assert main(['sim', '--controller', 'dismc', '--duration', '1', '--preset', 'bench', '--json',
                 '--set', 'lambda=10.0', '--set', 'feedback=observer']) == 0
    data = json.loads(capsys.readouterr().out)
    offline = simulate('dismc', {'preset': 'bench', 'duration': 1.0, 'lambda': 10.0,
                                 'feedback': 'observer'})
    assert data['controller'] == 'dismc'
    assert_allclose(data['rms_error'], offline.metrics['rms_error'], rtol=0, atol=0)
