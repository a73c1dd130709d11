"""Layer 2: observer_node in one process with the plant and a controller, over real DDS."""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from numpy.testing import assert_allclose, assert_array_equal  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_controller.dcsmc_node import DcsmcNode  # noqa: E402
from flm_controller.dismc_node import DismcNode  # noqa: E402
from flm_controller.ismc_node import IsmcNode  # noqa: E402
from flm_controller.observer_node import INTERNALS_NAMES, INTERNALS_TOPIC, ObserverNode  # noqa: E402
from flm_core.errors import FlmParameterError  # noqa: E402
from flm_core.model import FlexibleLinkParameters  # noqa: E402
from flm_core.observers import make_observer  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_plant.plant_node import PlantNode  # noqa: E402
from flm_ros_common.interface import (  # noqa: E402
    TOPICS,
    nanoseconds_from_stamp,
    stamp_from_nanoseconds,
)
from flm_ros_common.qos import qos_profile  # noqa: E402

#: Bench conditions of the extended comparison, gauge noise included: a re-sent lockstep sample
#: carries the reading of its first publication, so the run repeats the offline one bit for bit.
BENCH = {'preset': 'bench', 'disturbance.enabled': True, 'uncertainty.k_stiff': 1.2,
         'uncertainty.j_eq': 0.8}


class Recorder:
    """Keeps the last message per header stamp of one JointState topic."""

    def __init__(self, ros, topic):
        self.by_stamp = {}
        node = ros.node(f"probe_{topic.replace('/', '_')}")
        node.create_subscription(JointState, topic, self._on_message, qos_profile('data'))

    def _on_message(self, msg):
        self.by_stamp[nanoseconds_from_stamp(msg.header.stamp)] = msg

    def series(self, field, before_ns=None):
        keys = sorted(k for k in self.by_stamp if before_ns is None or k < before_ns)
        return np.array(keys), np.array([list(getattr(self.by_stamp[k], field)) for k in keys])


def _params(**values):
    return [Parameter(name, value=value) for name, value in values.items()]


NODE_CLASSES = {'ismc': IsmcNode, 'dcsmc': DcsmcNode, 'dismc': DismcNode}


#: (controller kind, its settings, observer type) of each lockstep case.
CASES = {
    'ismc-kalman': ('ismc', {}, 'kalman'),
    'dismc-kalman': ('dismc', {'lambda': 10.0, 'switching': 'boundary_layer', 'boundary_layer': 1.0},
                     'kalman'),
    'dcsmc-super_twisting': ('dcsmc', {'lambda': 10.0, 'switching': 'boundary_layer',
                                       'boundary_layer': 0.3}, 'super_twisting'),
}


@pytest.mark.parametrize('case', list(CASES))
def test_lockstep_through_the_observer_matches_the_offline_run(ros_context, case):
    kind, gains, observer_type = CASES[case]
    duration = 0.3
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        stop_time=duration, **BENCH)))
    observer = ros.add(ObserverNode(context=ros.context, parameter_overrides=_params(
        publish_internals=True, **{'observer.type': observer_type})))
    ros.add(NODE_CLASSES[kind](context=ros.context, parameter_overrides=_params(
        state_topic=TOPICS['observer_state'], voltage_limit=10.0, **gains)))
    states = Recorder(ros, TOPICS['joint_states'])
    estimates = Recorder(ros, TOPICS['observer_state'])
    internals = Recorder(ros, INTERNALS_TOPIC)
    ros.spin_until(plant._stopped, 90, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    ros.spin_for(0.2)

    offline = simulate(kind, {**BENCH, **gains, 'voltage_limit': 10.0, 'feedback': 'observer',
                              'observer.type': observer_type, 'duration': duration})
    end = round(duration * 1e9)
    stamps, positions = states.series('position', before_ns=end)
    assert_array_equal(stamps, np.arange(len(offline.time)) * 1_000_000)
    assert_array_equal(positions, offline.states[:, :2])
    est_stamps, est_positions = estimates.series('position', before_ns=end)
    _, est_velocities = estimates.series('velocity', before_ns=end)
    assert_array_equal(est_stamps, stamps)
    assert_array_equal(np.hstack([est_positions, est_velocities]), offline.estimates)
    _, values = internals.series('position', before_ns=end)
    assert list(internals.by_stamp[0].name) == INTERNALS_NAMES
    assert np.all(np.isfinite(values[:, 1:]))
    assert np.all(np.isfinite(values[:, 0])) == (observer_type == 'kalman')
    assert observer.counters()['bad_measurements'] == 0
    assert observer.counters()['missing_voltages'] == 0


def _measured(stamp_ns, theta, alpha, volts=None):
    """A sensors message as the plant sends it: ``volts`` held over the step before (no effort: None)."""
    msg = JointState()
    msg.header.stamp = stamp_from_nanoseconds(stamp_ns)
    msg.name = ['hub', 'link']
    msg.position = [float(theta), float(alpha)]
    if volts is not None:
        msg.effort = [float(volts), 0.0]
    return msg


class Driver:
    """Publishes sensor readings (with the applied voltage) to an observer node and waits for answers."""

    def __init__(self, ros, observer):
        self.ros = ros
        node = ros.node('sensors')
        self.measured = node.create_publisher(JointState, TOPICS['measured'], 1000)
        self.by_stamp = {}
        self.received = 0
        node.create_subscription(JointState, TOPICS['observer_state'], self._on_estimate, qos_profile('data'))
        ros.spin_until(lambda: self.measured.get_subscription_count() > 0
                       and observer._estimate_pub.get_subscription_count() > 0, 10.0)

    def _on_estimate(self, msg):
        self.by_stamp[nanoseconds_from_stamp(msg.header.stamp)] = msg
        self.received += 1

    def send_measured(self, stamp_ns, theta, alpha, volts=0.0, answered=True):
        before = self.received
        self.measured.publish(_measured(stamp_ns, theta, alpha, volts))
        if answered:
            self.ros.spin_until(lambda: self.received > before, 10.0)
        else:
            self.ros.spin_for(0.3)
            assert self.received == before

    def estimate(self, stamp_ns):
        msg = self.by_stamp[stamp_ns]
        return np.array([*msg.position, *msg.velocity])


def test_resends_resets_and_bad_readings(ros_context):
    ros = ros_context
    node = ros.add(ObserverNode(context=ros.context))
    drive = Driver(ros, node)
    core = make_observer({}, FlexibleLinkParameters(), 1e-3)
    ms = 1_000_000

    # The first sample of a run uses 0 V whatever its effort says (nothing was applied before it).
    drive.send_measured(0, 0.10, 0.001, volts=3.0)
    expected0 = core.update((0.10, 0.001), 0.0).state
    assert_allclose(drive.estimate(0), expected0, rtol=0, atol=0)
    before1 = core.snapshot()
    drive.send_measured(1 * ms, 0.11, 0.002, volts=0.5)
    assert_array_equal(drive.estimate(1 * ms), core.update((0.11, 0.002), 0.5).state)
    # A resend of sample 1 with another reading replaces it (keep the last), not a second step.
    drive.send_measured(1 * ms, 0.12, 0.0, volts=0.5)
    core.resume(before1)
    expected1 = core.update((0.12, 0.0), 0.5).state
    assert_array_equal(drive.estimate(1 * ms), expected1)
    assert node.duplicates == 1
    drive.send_measured(2 * ms, 0.13, 0.001, volts=-0.25)
    assert_array_equal(drive.estimate(2 * ms), core.update((0.13, 0.001), -0.25).state)
    # A reading that is not two finite numbers is counted and not answered.
    drive.send_measured(3 * ms, math.nan, 0.0, answered=False)
    assert node.bad_measurements == 1
    # Time going back (plant reset) restarts from the measurement.
    drive.send_measured(0, 0.1, 0.0)
    assert_allclose(drive.estimate(0), [0.1, 0.0, 0.0, 0.0], atol=1e-15)
    assert node.resets == 1
    assert node.samples == 5
    assert node.missing_voltages == 0


def test_a_measurement_without_a_voltage_holds_the_last_one_and_is_counted(ros_context):
    ros = ros_context
    node = ros.add(ObserverNode(context=ros.context))
    drive = Driver(ros, node)
    core = make_observer({}, FlexibleLinkParameters(), 1e-3)
    ms = 1_000_000
    drive.send_measured(0, 0.10, 0.001)
    core.update((0.10, 0.001), 0.0)
    drive.send_measured(1 * ms, 0.11, 0.002, volts=0.5)
    core.update((0.11, 0.002), 0.5)
    for k, volts in ((2, None), (3, math.nan)):
        drive.send_measured(k * ms, 0.12, 0.002, volts=volts)
        assert_array_equal(drive.estimate(k * ms), core.update((0.12, 0.002), 0.5).state)
    assert node.missing_voltages == 2
    assert node.samples == 4


def test_live_retune_keeps_the_estimate_and_bad_values_are_refused(ros_context):
    ros = ros_context
    node = ros.add(ObserverNode(context=ros.context))
    drive = Driver(ros, node)
    ms = 1_000_000
    drive.send_measured(0, 0.1, 0.0)
    drive.send_measured(1 * ms, 0.1001, 0.0, volts=0.2)
    snapshot = node.observer.snapshot()
    client = AsyncParameterClient(ros.node('param_client'), '/observer_node')
    assert client.wait_for_services(timeout_sec=10.0)
    future = client.set_parameters([Parameter('observer.process_noise', value=[0.01, 0.01])])
    ros.spin_until(future.done, 10.0)
    assert future.result().results[0].successful
    assert_array_equal(node.observer.snapshot(), snapshot)
    assert node.observer.settings.process_noise == (0.01, 0.01)
    for name, value, reason in [('observer.type', 'luenberger', 'kalman, super_twisting'),
                                ('observer.gauge_noise_std', -1.0, 'out of range'),
                                ('rate', 500.0, 'read-only')]:
        future = client.set_parameters([Parameter(name, value=value)])
        ros.spin_until(future.done, 10.0)
        result = future.result().results[0]
        assert not result.successful and reason in result.reason
    assert node.counters()['rejected_parameters'] == 3


def test_invalid_start_up_value_fails_at_construction(ros_context):
    with pytest.raises(FlmParameterError, match="'observer.type' = 'luenberger'"):
        ObserverNode(context=ros_context.context, parameter_overrides=_params(
            **{'observer.type': 'luenberger'}))
    with pytest.raises(FlmParameterError, match="'observer.process_noise'.*exactly 2 elements"):
        ObserverNode(context=ros_context.context, parameter_overrides=_params(
            **{'observer.process_noise': [1.0, 1.0, 1.0]}))
