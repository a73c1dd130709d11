"""Layer 2: plant_node and the controller nodes in one process, on a private context, over real DDS."""

from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool, Trigger  # noqa: E402

from flm_controller.csmc_node import CsmcNode  # noqa: E402
from flm_controller.ismc_node import IsmcNode  # noqa: E402
from flm_core.errors import FlmParameterError  # noqa: E402
from flm_core.laws import make_controller  # noqa: E402
from flm_core.plant import FlexibleLinkPlant, PlantSettings  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_plant.plant_node import PlantNode  # noqa: E402
from flm_ros_common.interface import (  # noqa: E402
    TOPICS,
    named_values_from_message,
    nanoseconds_from_stamp,
    stamp_from_nanoseconds,
    voltage_message,
)
from flm_ros_common.qos import qos_profile  # noqa: E402


class Recorder:
    """Keeps the last message per header stamp of one JointState topic."""

    def __init__(self, ros, topic):
        self.by_stamp = {}
        node = ros.node(f"probe_{topic.replace('/', '_')}")
        node.create_subscription(JointState, topic, self._on_message, qos_profile('data'))

    def _on_message(self, msg):
        self.by_stamp[nanoseconds_from_stamp(msg.header.stamp)] = msg

    def series(self, field, index=0, before_ns=None):
        keys = sorted(k for k in self.by_stamp if before_ns is None or k < before_ns)
        return np.array(keys), np.array([getattr(self.by_stamp[k], field)[index] for k in keys])


def _params(**values):
    return [Parameter(name, value=value) for name, value in values.items()]


def _run_until_stopped(ros, plant, timeout):
    ros.spin_until(plant._stopped, timeout, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    ros.spin_for(0.2)  # let the last messages reach the probes


@pytest.mark.parametrize('disturbance', [False, True], ids=['nominal', 'disturbed'])
def test_lockstep_in_process_matches_offline_simulation(ros_context, disturbance):
    duration = 1.5
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        stop_time=duration, **{'disturbance.enabled': disturbance})))
    ros.add(IsmcNode(context=ros.context))
    states = Recorder(ros, TOPICS['joint_states'])
    measured = Recorder(ros, TOPICS['measured'])
    _run_until_stopped(ros, plant, timeout=60)

    offline = simulate('ismc', {'duration': duration, 'disturbance.enabled': disturbance})
    stamps, theta = states.series('position', 0, before_ns=round(duration * 1e9))
    _, alpha_dot = states.series('velocity', 1, before_ns=round(duration * 1e9))
    np.testing.assert_array_equal(stamps, np.arange(len(offline.time)) * 1_000_000)
    np.testing.assert_array_equal(theta, offline.states[:, 0])
    np.testing.assert_array_equal(alpha_dot, offline.states[:, 3])
    # Each state's effort is the voltage held over the step that ended at it (0 V before the first).
    all_stamps, volts = states.series('effort', 0)
    assert len(all_stamps) == len(offline.time) + 1  # the final state at stop_time too
    assert volts[0] == 0.0
    np.testing.assert_array_equal(volts[1:], offline.voltage)
    np.testing.assert_array_equal(states.series('effort', 1)[1], 0.0)
    np.testing.assert_array_equal(measured.series('effort', 0)[1], volts)
    assert plant.counters()['watchdog_trips'] == 0


def test_gain_change_takes_effect_on_next_sample(ros_context):
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(stop_time=0.5)))
    ros.add(CsmcNode(context=ros.context))
    commands = Recorder(ros, TOPICS['voltage_command'])
    client_node = ros.node('param_client')
    _run_until_stopped(ros, plant, timeout=60)

    client = AsyncParameterClient(client_node, '/csmc_node')
    assert client.wait_for_services(timeout_sec=10.0)
    future = client.set_parameters([Parameter('switching_gain', value=8.0)])
    ros.spin_until(future.done, 10.0)
    assert future.result().results[0].successful
    future = AsyncParameterClient(client_node, '/plant_node').set_parameters(
        [Parameter('stop_time', value=1.0)])
    ros.spin_until(future.done, 10.0)
    assert future.result().results[0].successful
    _run_until_stopped(ros, plant, timeout=60)

    # The same loop on the core, switching K at the 500th sample.
    core_plant = FlexibleLinkPlant(PlantSettings.from_mapping({}), 1e-3)
    law = make_controller('csmc')
    expected = []
    for k in range(1000):
        if k == 500:
            law.retune(gains=make_controller('csmc', {'switching_gain': 8.0}).gains)
        out = law.update(core_plant.t, core_plant.state)
        expected.append(out.voltage)
        core_plant.step(out.voltage)
    stamps, volts = commands.series('effort', 0, before_ns=1_000_000_000)
    np.testing.assert_array_equal(stamps, np.arange(1000) * 1_000_000)
    np.testing.assert_allclose(volts, expected, rtol=0, atol=1e-12)
    # And the change mattered from that very sample: with K = 5 throughout, sample 500 differs.
    unchanged = simulate('csmc', {'duration': 1.0}).command
    assert abs(volts[500] - unchanged[500]) > 1e-5
    assert np.max(np.abs(volts[500:] - unchanged[500:])) > 5e-4
    np.testing.assert_array_equal(volts[:500], unchanged[:500])


@pytest.mark.parametrize('name, value, reason', [
    ('exponent', 1.0, '(0, 1)'),
    ('exponent', 0.0, '(0, 1)'),
    ('exponent', 1.5, 'out of range'),
    ('switching_gain', -1.0, 'out of range'),
    ('switching_gain', math.nan, ''),
    ('switching_gain', math.inf, ''),
    ('switching_gain', 8, 'type'),
    ('law', 'magic', 'model, paper'),
    ('state_topic', 'other', 'read-only'),
], ids=lambda v: str(v))
def test_rejected_parameter_change_keeps_old_value_and_says_why(ros_context, name, value, reason):
    ros = ros_context
    ros.add(IsmcNode(context=ros.context))
    client = AsyncParameterClient(ros.node('param_client'), '/ismc_node')
    assert client.wait_for_services(timeout_sec=10.0)
    before = client.get_parameters([name])
    ros.spin_until(before.done, 10.0)
    future = client.set_parameters([Parameter(name, value=value)])
    ros.spin_until(future.done, 10.0)
    result = future.result().results[0]
    assert not result.successful
    assert result.reason, 'a rejection must say why'
    assert reason in result.reason
    after = client.get_parameters([name])
    ros.spin_until(after.done, 10.0)
    assert after.result().values[0] == before.result().values[0]


def test_invalid_start_up_value_fails_at_construction(ros_context):
    with pytest.raises(FlmParameterError, match="'exponent'"):
        IsmcNode(context=ros_context.context, parameter_overrides=_params(exponent=1.0))


def test_integer_start_up_value_of_a_float_parameter_is_taken_as_a_float(ros_context):
    # `-p stop_time:=10` is what people type; rclpy alone would refuse it with a traceback.
    plant = PlantNode(context=ros_context.context, parameter_overrides=_params(stop_time=10))
    try:
        value = plant.get_parameter('stop_time')
        assert value.type_ == Parameter.Type.DOUBLE and value.value == 10.0
    finally:
        plant.destroy_node()


def test_wrong_type_start_up_value_is_one_clear_error(ros_context):
    with pytest.raises(FlmParameterError, match=r"stop_time: expected a number, got 'soon'"):
        PlantNode(context=ros_context.context, parameter_overrides=_params(stop_time='soon'))


def test_hostile_commands_are_never_integrated(ros_context):
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(preset='bench')))
    pub = ros.node('hostile').create_publisher(JointState, TOPICS['voltage_command'], 1000)
    states = Recorder(ros, TOPICS['joint_states'])
    ros.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
    sent = [math.nan, math.inf, -math.inf, 1e6, -1e6, 5.0]
    for k, volts in enumerate(sent):
        pub.publish(voltage_message(stamp_from_nanoseconds(k * 1_000_000), volts))
        ros.spin_until(lambda k=k: plant.plant.k == k + 1, 10.0)
    # State k + 1 carries the voltage the amplifier applied for command k.
    ros.spin_until(lambda: all(k * 1_000_000 in states.by_stamp for k in range(1, len(sent) + 1)), 10.0)
    volts = [states.by_stamp[k * 1_000_000].effort[0] for k in range(1, len(sent) + 1)]
    np.testing.assert_array_equal(volts, [0.0, 0.0, 0.0, 10.0, -10.0, 5.0])
    assert np.all(np.isfinite(plant.plant.state))
    assert plant.counters()['rejected_commands'] == 3
    assert plant.counters()['saturated_samples'] == 2


def test_reset_and_pause_services(ros_context):
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(stop_time=0.3)))
    ros.add(IsmcNode(context=ros.context, parameter_overrides=_params(publish_internals=True)))
    internals = Recorder(ros, TOPICS['controller_state'])
    _run_until_stopped(ros, plant, timeout=60)
    last = internals.by_stamp[max(internals.by_stamp)]
    assert named_values_from_message(last)['error_integral'] != 0.0

    client_node = ros.node('service_client')
    reset = client_node.create_client(Trigger, 'flm/reset')
    assert reset.wait_for_service(timeout_sec=10.0)
    internals.by_stamp.clear()
    future = reset.call_async(Trigger.Request())
    ros.spin_until(future.done, 10.0)
    assert future.result().success
    ros.spin_until(lambda: 0 in internals.by_stamp, 10.0)
    # The plant is back at t = 0 with the initial state, and the controller restarted its integral.
    assert named_values_from_message(internals.by_stamp[0])['error_integral'] == 0.0
    _run_until_stopped(ros, plant, timeout=60)
    np.testing.assert_array_equal(
        plant.plant.state, simulate('ismc', {'duration': 0.3}).final_state)

    pause = client_node.create_client(SetBool, 'flm/pause')
    assert pause.wait_for_service(timeout_sec=10.0)
    future = pause.call_async(SetBool.Request(data=True))
    ros.spin_until(future.done, 10.0)
    assert future.result().message == 'paused' and plant.paused


def test_realtime_mode_counts_missing_commands_and_applies_zero(ros_context):
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        mode='realtime', rate=200.0, command_timeout=0.5)))
    states = Recorder(ros, TOPICS['joint_states'])
    ros.spin_until(lambda: plant.counters()['watchdog_trips'] == 1, 20.0)
    counters = plant.counters()
    assert counters['missing_commands'] >= 1
    assert counters['watchdog_trips'] == 1
    _, volts = states.series('effort', 0)
    assert len(volts) > 1 and np.all(volts == 0.0)


def _reporting_controller(ros):
    """An ismc node that reports only on a match change (diagnostics_period is 60 s), a probe node,
    and the list its controller reports are collected in (once the report publisher has matched
    the probe: a report goes out once).
    """
    from diagnostic_msgs.msg import DiagnosticArray

    controller = ros.add(IsmcNode(context=ros.context, parameter_overrides=_params(
        diagnostics_period=60.0)))
    reports = []
    probe = ros.node('diagnostics_probe')
    probe.create_subscription(DiagnosticArray, '/diagnostics', lambda msg: reports.extend(
        {kv.key: kv.value for kv in status.values} for status in msg.status
        if status.name == '/ismc_node: controller'), 100)
    ros.spin_until(lambda: controller._report.publisher.get_subscription_count() >= 1, 30)
    return controller, probe, reports


def test_a_controller_reports_whom_its_publishers_send_to_when_it_changes(ros_context):
    # Writer side, and at once: flm run resumes the plant only when every per-sample publisher
    # says it sends to every subscriber.
    from flm_ros_common.interface import matched_key

    ros = ros_context
    controller, probe, reports = _reporting_controller(ros)
    assert controller.get_fully_qualified_name() == '/ismc_node'
    key = matched_key('/flm/voltage_command')
    listener = probe.create_subscription(JointState, TOPICS['voltage_command'], lambda msg: None, 10)
    ros.spin_until(lambda: reports and reports[-1].get(key) == '1', 30, lambda: f'reports: {reports[-3:]}')
    # publish_internals is off: the controller has no per-sample reference publisher at all.
    assert matched_key('/flm/reference') not in reports[-1]
    probe.destroy_subscription(listener)
    ros.spin_until(lambda: reports[-1].get(key) == '0', 30, lambda: f'reports: {reports[-3:]}')


def test_a_controller_reports_whom_its_state_subscription_hears_when_it_changes(ros_context):
    # Reader side, at once: a subscription drops what a publisher it has not matched yet sends,
    # so flm run also waits until every per-sample subscription hears the rig's publishers.
    from flm_ros_common.interface import matched_publishers_key

    ros = ros_context
    controller, probe, reports = _reporting_controller(ros)
    key = matched_publishers_key('/flm/joint_states')
    writer = probe.create_publisher(JointState, TOPICS['joint_states'], 10)
    ros.spin_until(lambda: reports and reports[-1].get(key) == '1', 30, lambda: f'reports: {reports[-3:]}')
    assert controller._state_sub.subscription.get_publisher_count() == 1
    probe.destroy_publisher(writer)
    ros.spin_until(lambda: reports[-1].get(key) == '0', 30, lambda: f'reports: {reports[-3:]}')


def test_the_plant_reports_at_once_when_the_run_reaches_its_stop_time(ros_context):
    # flm run stops the rig once the bag holds the plant's report from the end of the run (its
    # counters are what flm analyze prints): the report goes out at the last step, not a
    # diagnostics_period later (60 s here).
    from diagnostic_msgs.msg import DiagnosticArray

    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        stop_time=0.2, diagnostics_period=60.0)))
    ros.add(IsmcNode(context=ros.context, parameter_overrides=_params(diagnostics_period=60.0)))
    reports = []
    probe = ros.node('diagnostics_probe')
    probe.create_subscription(DiagnosticArray, '/diagnostics', lambda msg: reports.extend(
        {kv.key: kv.value for kv in status.values} for status in msg.status
        if status.name == '/plant_node: plant'), 100)
    _run_until_stopped(ros, plant, timeout=60)
    ros.spin_until(lambda: any(float(r['sim_time']) == 0.2 for r in reports), 10,
                   lambda: f'reports: {[r["sim_time"] for r in reports]}')
    final = next(r for r in reports if float(r['sim_time']) == 0.2)
    assert int(final['missing_commands']) == 0 and int(final['watchdog_trips']) == 0


@pytest.mark.parametrize('executor', ['hot_path', 'plain'])
def test_a_ticking_realtime_plant_sends_its_periodic_report_in_a_tick_s_slack(ros_context,
                                                                               executor):
    # The report timer is served with the housekeeping (a 300 us poll); a report built there too
    # held the next tick past its time. Ticking, the timer marks the report due and the slack of
    # the next tick sends it (HotPathExecutor); under an executor without a slack, the tick after
    # that; paused (no tick, no slack), the timer sends it itself.
    from flm_ros_common.executor import HotPathExecutor

    ros = ros_context
    if executor == 'hot_path':
        ros.executor = HotPathExecutor(context=ros.context)
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        mode='realtime', rate=200.0, diagnostics_period=60.0, command_timeout=5.0)))
    sent = []  # the ticks since the report fell due, at each report
    publish = plant._diagnostics_pub.publish
    plant._diagnostics_pub.publish = lambda msg: (sent.append(plant._diagnostics_ticks),
                                                  publish(msg))
    ros.spin_until(lambda: plant.stamp_ns > 0, 20, 'the realtime plant did not tick')
    sent.clear()
    plant._on_diagnostics_timer()
    assert sent == [] and plant._diagnostics_due
    ros.spin_until(lambda: sent, 5, 'no tick sent the due report')
    # in a slack: the one pending (0 ticks) or the next tick's (1); without, the second tick
    assert sent in ([[0], [1]] if executor == 'hot_path' else [[2]])
    assert not plant._diagnostics_due
    ros.spin_for(0.1)
    assert len(sent) == 1  # once
    plant._on_pause(SetBool.Request(data=True), SetBool.Response())
    ros.spin_for(0.05)
    sent.clear()
    plant._on_diagnostics_timer()
    assert len(sent) == 1 and not plant._diagnostics_due


def test_clock_goes_out_every_clock_decimation_samples_and_at_the_stop(ros_context):
    from rosgraph_msgs.msg import Clock

    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        stop_time=0.105, clock_decimation=10)))
    ros.add(IsmcNode(context=ros.context))
    clocks = []
    ros.node('clock_probe').create_subscription(
        Clock, '/clock', lambda msg: clocks.append(nanoseconds_from_stamp(msg.clock)), 1000)
    _run_until_stopped(ros, plant, timeout=60)
    # Samples 0, 10, ..., 100 and the last one (105): sim time reaches the stop.
    assert sorted(set(clocks)) == [k * 1_000_000 for k in range(0, 101, 10)] + [105_000_000]


def test_controller_internals_on_request_equal_the_live_copies(ros_context):
    ros = ros_context
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(stop_time=0.2)))
    ros.add(IsmcNode(context=ros.context, parameter_overrides=_params(publish_internals=True)))
    reference = Recorder(ros, TOPICS['reference'])
    internals = Recorder(ros, TOPICS['controller_state'])
    commands = Recorder(ros, TOPICS['voltage_command'])
    _run_until_stopped(ros, plant, timeout=60)
    offline = simulate('ismc', {'duration': 0.2})
    stamps, y_d = reference.series('position', 0, before_ns=200_000_000)
    np.testing.assert_array_equal(stamps, np.arange(200) * 1_000_000)
    np.testing.assert_array_equal(y_d, offline.reference[:, 0])
    _, voltage = internals.series('position', 6, before_ns=200_000_000)
    np.testing.assert_array_equal(voltage, commands.series('effort', 0, before_ns=200_000_000)[1])
    np.testing.assert_array_equal(voltage, offline.command)


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_the_plant_s_tap_carries_every_state_reading_and_command_in_batches(ros_context, mode):
    """``sample_tap: true``: the bytes the plant publishes on flm/joint_states and
    flm/measured_joint_states and every command it receives go out on flm/_sample_tap in batches
    of TAP_BATCH samples, in order, the last batch with the report from the end of the run.
    """
    from std_msgs.msg import UInt8MultiArray

    from flm_ros_common.qos import topic_qos
    from flm_ros_common.sample_tap import TAP_BATCH, tap_records

    ros = ros_context
    batches = []
    probe = ros.node('tap_probe')
    probe.create_subscription(UInt8MultiArray, TOPICS['sample_tap'], batches.append,
                              topic_qos('sample_tap'), raw=True)
    raw = {}
    for role in ('joint_states', 'measured', 'voltage_command'):
        raw[role] = []
        probe.create_subscription(JointState, TOPICS[role], raw[role].append, qos_profile('data'),
                                  raw=True)
    # No periodic report within the run: each one sends the batch so far (the samples before a
    # report go out before it), and where the 1 s one lands depends on the machine's speed.
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=_params(
        stop_time=0.25, sample_tap=True, mode=mode, start_paused=True, diagnostics_period=60.0)))
    ros.add(IsmcNode(context=ros.context))
    ros.spin_until(lambda: plant._tap_pub.get_subscription_count() == 1
                   and plant._command_sub.get_publisher_count() == 1, 20, 'the tap is not matched')
    ros.spin_for(0.3)  # the controller and the probes match the plant's publishers
    plant._on_pause(SetBool.Request(data=False), SetBool.Response())
    _run_until_stopped(ros, plant, timeout=60)
    ros.spin_until(lambda: len(raw['voltage_command']) >= 250, 10, 'commands')
    ros.spin_for(0.3)
    records = [record for batch in batches for record in tap_records(batch)]
    by_role = {role: [data for index, _, data in records if index == i]
               for i, role in enumerate(('joint_states', 'measured', 'voltage_command'))}
    # every state and reading published (251 samples), the same bytes, in order
    assert len(by_role['joint_states']) == 251
    assert by_role['joint_states'] == raw['joint_states']
    assert by_role['measured'] == raw['measured']
    # every command the plant took; the probe heard the same ones
    assert by_role['voltage_command'] == raw['voltage_command'][:len(by_role['voltage_command'])]
    assert len(by_role['voltage_command']) >= 250
    # batches of TAP_BATCH samples, the rest with the report from the end of the run (and the
    # answer to the final state with a report after it)
    sizes = [sum(1 for index, _, _ in tap_records(batch) if index == 0) for batch in batches]
    sizes = [size for size in sizes if size]
    assert sizes == [1] + [TAP_BATCH] * 12 + [10]
    times = [log_time for _, log_time, _ in records]
    assert times == sorted(times)
