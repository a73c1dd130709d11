"""Layer 2: the HotPathExecutor every flm executable spins, in one process on a private context.

It serves the nodes' per-sample subscriptions and timers from a wait set of their own and the rest
(services, parameters, other timers) at least every housekeeping period: the loop must stay the
offline simulation bit for bit, a controller must answer only the newest state, and services and
parameter requests must still be answered while the loop runs flat out.
"""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip('rclpy')

import numpy as np  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from flm_controller.ismc_node import IsmcNode  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_plant.plant_node import PlantNode  # noqa: E402
from flm_ros_common.executor import HotPath, HotPathExecutor, HotSubscription  # noqa: E402
from flm_ros_common.interface import (  # noqa: E402
    TOPICS,
    nanoseconds_from_stamp,
    stamp_from_nanoseconds,
    state_message,
)


@pytest.fixture
def hot(ros_context):
    """The test context with its executor replaced by a HotPathExecutor."""
    ros_context.executor.shutdown(timeout_sec=0)
    ros_context.executor = HotPathExecutor(context=ros_context.context)
    return ros_context


class StampProbe(Node):
    """Every message of a JointState topic, in arrival order.

    Its subscription is on the hot path too: the general wait set is served only every
    housekeeping period, which would let a 1 kHz topic pile up.
    """

    def __init__(self, ros, topic, name):
        super().__init__(name, context=ros.context)
        self.messages = []
        self.subscription = self.create_subscription(JointState, topic, self.messages.append,
                                                     10_000)
        ros.add(self)

    def hot_path(self):
        return HotPath(subscriptions=[HotSubscription(self.subscription)])

    def stamps(self):
        return [nanoseconds_from_stamp(m.header.stamp) for m in self.messages]


def _params(**values):
    return [Parameter(name, value=value) for name, value in values.items()]


def test_housekeeping_period_must_be_positive():
    with pytest.raises(ValueError, match='housekeeping_period'):
        HotPathExecutor(housekeeping_period=0.0)


@pytest.mark.parametrize('disturbance', [False, True], ids=['nominal', 'disturbed'])
def test_lockstep_on_the_hot_path_is_the_offline_simulation(hot, disturbance):
    duration = 1.5
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        stop_time=duration, **{'disturbance.enabled': disturbance})))
    hot.add(IsmcNode(context=hot.context))
    states = StampProbe(hot, TOPICS['joint_states'], 'probe_states')
    applied = StampProbe(hot, TOPICS['applied_voltage'], 'probe_applied')
    hot.spin_until(plant._stopped, 60, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    hot.spin_for(0.2)

    offline = simulate('ismc', {'duration': duration, 'disturbance.enabled': disturbance})
    by_stamp = {nanoseconds_from_stamp(m.header.stamp): m for m in states.messages}
    stamps = np.array(sorted(k for k in by_stamp if k < round(duration * 1e9)))
    np.testing.assert_array_equal(stamps, np.arange(len(offline.time)) * 1_000_000)
    np.testing.assert_array_equal([list(by_stamp[k].position) + list(by_stamp[k].velocity)
                                   for k in stamps], offline.states)
    volts = {nanoseconds_from_stamp(m.header.stamp): m.effort[0] for m in applied.messages}
    np.testing.assert_array_equal([volts[k] for k in sorted(volts)], offline.voltage)
    assert plant.counters()['watchdog_trips'] == 0
    assert plant.counters()['stale_commands'] == 0


def test_controller_answers_only_the_newest_of_a_backlog(hot):
    controller = hot.add(IsmcNode(context=hot.context))
    feeder = hot.node('feeder')
    publisher = feeder.create_publisher(JointState, TOPICS['joint_states'], 10_000)
    commands = StampProbe(hot, TOPICS['voltage_command'], 'probe_commands')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    # Five states queued before the controller runs: it must answer the last one only.
    stamps = [k * 1_000_000 for k in range(5)]
    for stamp in stamps:
        publisher.publish(state_message(stamp_from_nanoseconds(stamp), [0.1, 0.0, 0.0, 0.0]))
    hot.spin_until(lambda: commands.messages, 10)
    hot.spin_for(0.3)
    assert commands.stamps() == [stamps[-1]]
    assert controller.samples == 1
    assert controller.hot_path().subscriptions[0].skipped == 4


def test_services_and_parameters_are_served_while_the_loop_runs(hot):
    plant = hot.add(PlantNode(context=hot.context))
    controller = hot.add(IsmcNode(context=hot.context))
    client_node = hot.node('client')
    pause = client_node.create_client(SetBool, 'flm/pause')
    parameters = AsyncParameterClient(client_node, 'ismc_node')
    hot.spin_until(lambda: plant.stamp_ns > 200_000_000, 60)  # the loop runs flat out

    assert pause.wait_for_service(timeout_sec=10)
    future = pause.call_async(SetBool.Request(data=True))
    hot.spin_until(future.done, 10)
    assert future.result().success and plant.paused
    paused_at = plant.stamp_ns
    hot.spin_for(0.3)
    assert plant.stamp_ns == paused_at

    assert parameters.wait_for_services(timeout_sec=10)
    future = parameters.set_parameters([Parameter('switching_gain', value=8.0)])
    hot.spin_until(future.done, 10)
    assert future.result().results[0].successful
    assert controller.controller.gains.switching_gain == 8.0

    future = pause.call_async(SetBool.Request(data=False))
    hot.spin_until(future.done, 10)
    hot.spin_until(lambda: plant.stamp_ns > paused_at + 100_000_000, 30)


def test_realtime_tick_runs_on_the_hot_path(hot):
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        mode='realtime', stop_time=0.3)))
    hot.spin_until(plant._stopped, 30, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    counters = plant.counters()
    # No controller: every stepped sample is missing its command, at 0 V.
    assert counters['missing_commands'] + counters['watchdog_samples'] == 300
    assert plant.stamp_ns == 300_000_000
