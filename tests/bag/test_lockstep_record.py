"""Layer 3: a lockstep run of the real nodes, recorded and analysed, is the offline simulation.

recorder, plant_node (paused at t = 0) and a controller run as processes; once the launcher's
readiness rule holds (:class:`rosutil.RigReadiness`: the recorder reports every publisher matched
and every parameter snapshot held, each node every reader matched), the plant is resumed through
its ``flm/pause`` service, stops stepping at ``stop_time``, and the bag's analysis
must give the offline simulator's samples and metrics.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
import rosutil

pytest.importorskip('rclpy')
pytest.importorskip('flm_plant.plant_node', reason="the lead's plant_node is not importable yet")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from flm_bringup.system import (  # noqa: E402
    recorder_shortfall,
    rig,
    run_samples,
)
from flm_core.metrics import METRIC_NAMES  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_tools import cli  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402

STOP_TIME = 1.0


def _finish(ros_context, graph, stop_time: float, processes) -> None:
    """Wait for the run's end and for every sample of it in the bag, then stop ``processes`` in
    order (the recorder last).

    Every message of the run is in the bag before the nodes stop (their history goes with them):
    its silence alone is not enough, a recorder starved of CPU sends no report either (under
    load a sample went missing that way).
    """
    ros_context.spin_until(lambda: graph.sim_ns >= round(stop_time * 1e9), 600,
                           lambda: f'sim time {graph.sim_ns * 1e-9:.3f} s')
    expected = run_samples(stop_time, 1000.0, lockstep=True)
    ros_context.spin_until(
        lambda: not recorder_shortfall(graph.status, expected), 120,
        lambda: 'the recorder holds ' + ', '.join(recorder_shortfall(graph.status, expected)))
    for process in processes:
        process.send_signal(signal.SIGINT)
        assert process.wait(30) == 0, process.describe()


def _start_recorded_rig(processes, path, stop_time: float, controller: str = 'ismc',
                        disturbance: bool | None = None):
    """recorder, plant_node (paused, ``stop_time``) and ``<controller>_node`` as processes,
    the recorder on the plant's tap as a recorded rig runs them (``rig_plan``)."""
    recorder = processes.start('recorder', '--ros-args', '-p', f'bag:={path}', '-p', 'sample_tap:=true')
    plant_args = ['-p', 'sample_tap:=true', '-p', f'stop_time:={stop_time}', '-p', 'start_paused:=true']
    if disturbance is not None:
        plant_args += ['-p', f"disturbance.enabled:={'true' if disturbance else 'false'}"]
    plant = processes.start('plant_node', '--ros-args', *plant_args)
    return recorder, plant, processes.start(f'{controller}_node')


class Graph:
    """The test's view of the run: sim time from /clock, the nodes' reports and the recorder's
    latched status, and the rig start on them (:class:`rosutil.RigReadiness`)."""

    def __init__(self, ros):
        self.watch = rosutil.DiagnosticsWatch(ros, 'lockstep_driver')
        self.sim_ns = 0
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.watch.node.create_subscription(Clock, '/clock', self._on_clock, latest)

    @property
    def status(self):
        """The recorder's newest status (None before the first)."""
        return self.watch.readiness.recorder_status

    def _on_clock(self, msg):
        self.sim_ns = max(self.sim_ns, msg.clock.sec * 10 ** 9 + msg.clock.nanosec)


@pytest.mark.slow
@pytest.mark.parametrize(('controller', 'disturbance'), [('ismc', False), ('csmc', True)],
                         ids=['ismc-nominal', 'csmc-disturbed'])
def test_recorded_lockstep_run_is_the_offline_simulation(processes, ros_context, tmp_path, capsys,
                                                         controller, disturbance):
    graph = Graph(ros_context)
    path = tmp_path / 'lockstep.mcap'
    recorder, plant, control = _start_recorded_rig(processes, path, STOP_TIME, controller,
                                                   disturbance)
    # Resumed once the recorder holds every snapshot and every node has matched every reader
    # (the launcher's rule): the graph alone showed the plant's publishers before the
    # recorder's readers had matched them (its first ~80 ms of samples were lost so).
    graph.watch.start_rig(rig(controller), [recorder, plant, control])
    _finish(ros_context, graph, STOP_TIME, [control, plant, recorder])

    record = analyze_bag(path)
    result = simulate(controller, {'duration': STOP_TIME, 'disturbance.enabled': disturbance})
    assert record.complete and record.controller == controller
    assert record.disturbance is disturbance and record.settings['mode'] == 'lockstep'
    assert (record.missing_samples, record.incomplete_samples) == (0, 0)
    assert record.counters['watchdog_trips'] == 0
    np.testing.assert_allclose(record.time, result.time, rtol=0, atol=1e-12)
    np.testing.assert_allclose(record.states, result.states, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(record.voltage, result.voltage, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(record.final_state, result.final_state, rtol=1e-9, atol=1e-12)
    for name in METRIC_NAMES:
        np.testing.assert_allclose(record.metrics[name], result.metrics[name], rtol=1e-9,
                                   err_msg=name)
    # Exactly: the plant's and the controller's arithmetic is the offline loop's; the reference
    # and sliding variable come from the controller's topics or, without them (publish_internals
    # off), from the law replayed over the bag, which must then match every command.
    for name in ('states', 'voltage', 'command', 'reference', 'error', 'sliding'):
        np.testing.assert_array_equal(getattr(record, name), getattr(result, name), err_msg=name)
    assert record.replay is None or record.replay.exact, record.replay.describe()
    assert cli.main(['analyze', str(path), '--plots', str(tmp_path / 'figures')]) == 0
    out = capsys.readouterr().out
    assert f"{result.metrics['rms_error']:>12.6g}" in out
    assert len(list((tmp_path / 'figures').glob('*.png'))) == 4


def _call(ros, client, request, timeout=30.0):
    """Call a service of the rig from the test's node; the response."""
    assert client.wait_for_service(timeout_sec=timeout), client.srv_name
    future = client.call_async(request)
    ros.spin_until(future.done, timeout, lambda: f'{client.srv_name} did not answer')
    return future.result()


@pytest.mark.slow
def test_a_live_retune_and_reset_of_the_controller_are_replayed_from_the_bag(
        processes, ros_context, tmp_path):
    """A controller without publish_internals, retuned (``ros2 param set``) and reset
    (``~/reset``) while the lockstep run goes on: the bag has neither its reference nor its
    internals, and ``flm analyze`` replays its law over the answered states with the snapshot
    stamped at the change's first sample, infers the reset, and matches every command bit for bit.
    """
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import Trigger

    stop_time = 3.0
    graph = Graph(ros_context)
    path = tmp_path / 'retuned.mcap'
    recorder, plant, control = _start_recorded_rig(processes, path, stop_time, disturbance=True)
    graph.watch.start_rig(rig('ismc'), [recorder, plant, control])
    node = graph.watch.node
    ros_context.spin_until(lambda: graph.sim_ns >= 200_000_000, 120)
    request = SetParameters.Request(parameters=[ParameterMsg(
        name='switching_gain', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                    double_value=8.0))])
    answer = _call(ros_context, node.create_client(SetParameters, '/ismc_node/set_parameters'),
                   request)
    assert answer.results[0].successful, answer.results[0].reason
    changed_at = graph.sim_ns
    ros_context.spin_until(lambda: graph.sim_ns >= changed_at + 300_000_000, 120)
    assert _call(ros_context, node.create_client(Trigger, '/ismc_node/reset'),
                 Trigger.Request()).success
    reset_at = graph.sim_ns
    _finish(ros_context, graph, stop_time, [control, plant, recorder])

    record = analyze_bag(path)
    if record.internals_source == 'recorded':
        pytest.skip('this controller publishes its internals (the contract before issue 24): '
                    'nothing to recompute')
    assert (record.missing_samples, record.incomplete_samples) == (0, 0)
    report = record.replay
    assert report.exact, report.describe()
    assert (report.retunes, report.resets) == (1, 1), report.describe()
    (change,) = [c for c in record.parameter_changes if c.name == 'switching_gain']
    assert (change.old, change.new) == (5.0, 8.0) and change.stamp < reset_at
    assert record.settings['switching_gain'] == 5.0
    # The change applies from the sample its snapshot names (t_k + 1 ns: the next one), the reset
    # restarts the integral from 0 at the sample it was served before.
    first = int(np.searchsorted(np.rint(record.time * 1e9), change.stamp))
    assert change.stamp % 1_000_000 == 1 and first * 1_000_000 == change.stamp - 1 + 1_000_000
    integral = record.internals[:, 2]
    restarted = np.flatnonzero(integral[first + 1:] == 0.0) + first + 1
    assert restarted.size == 1 and record.time[restarted[0]] * 1e9 <= reset_at + 1e7
    # Until the retune the run is the offline one, bit for bit; K changes the command at once
    # (the sliding variable only from the next state on).
    result = simulate('ismc', {'duration': stop_time, 'disturbance.enabled': True})
    np.testing.assert_array_equal(record.sliding[:first + 1], result.sliding[:first + 1])
    np.testing.assert_array_equal(record.command[:first], result.command[:first])
    assert record.command[first] != result.command[first]


@pytest.mark.slow
def test_each_run_of_a_recorded_plant_reset_is_analysed_and_replayed_on_its_own(
        processes, ros_context, tmp_path):
    """The plant reset (``flm/reset``) in the middle of a recorded lockstep run: the bag holds two
    runs. ``analyze_bag(run=0)`` is the offline run up to the reset (its answered samples, law
    replayed exactly), run 1 (the default, the last) the whole offline run of a fresh plant and
    controller, and ``flm replay`` recomputes the reference of both, every sample once.
    """
    from std_srvs.srv import Trigger

    from flm_tools.replay import plan_replay

    stop_time = 1.0
    graph = Graph(ros_context)
    path = tmp_path / 'reset.mcap'
    recorder, plant, control = _start_recorded_rig(processes, path, stop_time)
    graph.watch.start_rig(rig('ismc'), [recorder, plant, control])
    ros_context.spin_until(lambda: graph.sim_ns >= 300_000_000, 120)
    assert _call(ros_context, graph.watch.node.create_client(Trigger, '/flm/reset'),
                 Trigger.Request()).success
    graph.sim_ns = 0  # /clock starts over with the plant
    stop_ns = round(stop_time * 1e9)
    ros_context.spin_until(lambda: graph.sim_ns >= stop_ns, 600,
                           lambda: f'sim time {graph.sim_ns * 1e-9:.3f} s')
    # The counts hold both runs: the bag holds the second run once every per-sample topic's
    # newest stamp written is its last sample's (each topic is written in order).
    topics = run_samples(stop_time, 1000.0, lockstep=True)
    ros_context.spin_until(
        lambda: graph.status is not None and all(
            graph.status.topic_stamps.get(topic, -1) >= stop_ns - 1_000_000 for topic in topics),
        120, lambda: f'newest stamps written: {graph.status and graph.status.topic_stamps}')
    for process in (control, plant, recorder):
        process.send_signal(signal.SIGINT)
        assert process.wait(30) == 0, process.describe()

    result = simulate('ismc', {'duration': stop_time})
    last, first, second = analyze_bag(path), analyze_bag(path, run=0), analyze_bag(path, run=1)
    assert (last.runs_in_bag, first.run_index, second.run_index) == (2, 0, 1)
    np.testing.assert_allclose(second.time, result.time, rtol=0, atol=1e-12)
    for name in ('time', 'states', 'voltage', 'command', 'reference', 'sliding'):
        if name != 'time':
            np.testing.assert_array_equal(getattr(second, name), getattr(result, name), err_msg=name)
        np.testing.assert_array_equal(getattr(last, name), getattr(second, name), err_msg=name)
    assert second.replay is None or second.replay.exact, second.replay.describe()
    # The first run: every sample it holds is the offline run's, up to where the reset came; the
    # state the plant was waiting on when it reset may be left unanswered (its command came after
    # the new run's first state), nothing else.
    n = len(first.time)
    assert 300 <= n < len(result.time) and first.incomplete_samples <= 1
    assert first.missing_samples == 0
    np.testing.assert_allclose(first.time, result.time[:n], rtol=0, atol=1e-12)
    for name in ('states', 'voltage', 'command', 'reference', 'sliding'):
        np.testing.assert_array_equal(getattr(first, name), getattr(result, name)[:n], err_msg=name)
    assert first.replay is None or first.replay.exact, first.replay.describe()
    plan = plan_replay(path, topics=['flm/voltage_command'], clock=False)
    if last.internals_source == 'recomputed':
        references = [m for m in plan.messages if m.topic == '/flm/reference']
        assert len(references) == n + len(result.time), plan.warning


def test_a_killed_plant_leaves_a_bag_of_every_batch_it_sent(processes, ros_context, tmp_path):
    """SIGKILL of a recorded rig's plant mid-run: the recorder wrote the plant's messages from
    its batches (sample_tap), so the bag ends at the last batch sent: an unbroken run of states
    from sample 0, each once, that the offline run gives bit for bit, short of the kill by at
    most one batch (TAP_BATCH samples)."""
    from flm_ros_common.sample_tap import TAP_BATCH
    from flm_tools.bag import joint_state_from_cdr, read_bag, stamp_from_cdr

    graph = Graph(ros_context)
    path = tmp_path / 'killed_plant.mcap'
    recorder, plant, control = _start_recorded_rig(processes, path, 60.0)
    graph.watch.start_rig(rig('ismc'), [recorder, plant, control])
    # Past 0.51 s: the plant sends a sample's /clock before the batch that sample closes, so
    # only the /clock of 0.51 s says the batch ending at 0.5 s went out (killed at the /clock of
    # 0.5 s, the bag held 481 states once in a fresh-clone make test).
    ros_context.spin_until(lambda: graph.sim_ns >= 510_000_000, 120,
                           lambda: f'sim time {graph.sim_ns * 1e-9:.3f} s')
    plant.send_signal(signal.SIGKILL)
    plant.wait(10)
    ros_context.spin_for(1.0)  # what was sent before the kill reaches the recorder
    killed_at = graph.sim_ns
    for process in (control, recorder):
        process.send_signal(signal.SIGINT)
        assert process.wait(30) == 0, process.describe()
    contents = read_bag(path)
    assert contents.complete
    stamps = [stamp_from_cdr(m.data) for m in contents.messages if m.topic == '/flm/joint_states']
    assert stamps == [k * 1_000_000 for k in range(len(stamps))]
    # sample 0 went out alone, then a batch every TAP_BATCH samples
    assert (len(stamps) - 1) % TAP_BATCH == 0 and len(stamps) >= 500
    assert killed_at - stamps[-1] <= (TAP_BATCH + 10) * 1_000_000  # /clock: every 10th sample
    offline = simulate('ismc', {'duration': len(stamps) * 1e-3})
    theta = [joint_state_from_cdr(m.data)[2][0] for m in contents.messages if m.topic == '/flm/joint_states']
    np.testing.assert_array_equal(theta, offline.states[:len(theta), 0])
