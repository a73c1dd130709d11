"""Layer 3: a lockstep run of the real nodes, recorded and analysed, is the offline simulation.

recorder, plant_node (paused at t = 0) and a controller run as processes; once the recorder reports
(flm/recorder/status) every publisher matched and every parameter snapshot held, the plant is
resumed through its ``flm/pause`` service, stops stepping at ``stop_time``, and the bag's analysis
must give the offline simulator's samples and metrics.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('flm_plant.plant_node', reason="the lead's plant_node is not importable yet")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from flm_bringup.system import (  # noqa: E402
    STATUS_TOPIC,
    recorder_problems,
    recorder_shortfall,
    rig,
    run_samples,
)
from flm_core.metrics import METRIC_NAMES  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_tools import cli  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402
from flm_tools.recorder_status import RecorderStatus  # noqa: E402

STOP_TIME = 1.0


class Graph:
    """The test's view of the run: sim time from /clock, the recorder's latched status."""

    def __init__(self, ros):
        self.ros = ros
        self.node = ros.node('lockstep_driver')
        self.sim_ns = 0
        latest = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(Clock, '/clock', self._on_clock, latest)
        self.pause = self.node.create_client(SetBool, '/flm/pause')
        self.status = None
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(DiagnosticStatus, STATUS_TOPIC, self._on_status, latched)

    def _on_status(self, msg):
        self.status = RecorderStatus.from_values((kv.key, kv.value) for kv in msg.values)

    def recorder_ready(self, controller):
        """The recorder's own word that it matched every per-sample publisher and holds each snapshot."""
        return not recorder_problems(rig(controller), self.status)

    def _on_clock(self, msg):
        self.sim_ns = max(self.sim_ns, msg.clock.sec * 10 ** 9 + msg.clock.nanosec)

    def subscribed(self, node, topic):
        return any(i.node_name == node for i in self.node.get_subscriptions_info_by_topic(topic))

    def publishes(self, node, topic):
        return any(i.node_name == node for i in self.node.get_publishers_info_by_topic(topic))

    def resume(self):
        assert self.pause.wait_for_service(timeout_sec=60), 'no flm/pause service'
        future = self.pause.call_async(SetBool.Request(data=False))
        self.ros.spin_until(future.done, 60, 'flm/pause did not answer')
        assert future.result().success


def alive(*processes):
    """True; fails the test at once, with the process's output, if one of them has exited."""
    for process in processes:
        assert process.running, process.describe()
    return True


@pytest.mark.slow
@pytest.mark.parametrize(('controller', 'disturbance'), [('ismc', False), ('csmc', True)],
                         ids=['ismc-nominal', 'csmc-disturbed'])
def test_recorded_lockstep_run_is_the_offline_simulation(processes, ros_context, tmp_path, capsys,
                                                         controller, disturbance):
    graph = Graph(ros_context)
    path = tmp_path / 'lockstep.mcap'
    recorder = processes.start('recorder', '--ros-args', '-p', f'bag:={path}')
    ros_context.spin_until(lambda: alive(recorder)
                           and graph.subscribed('recorder', '/flm/joint_states')
                           and graph.subscribed('recorder', '/flm/voltage_command'), 60,
                           'the recorder did not subscribe')
    plant = processes.start('plant_node', '--ros-args', '-p', f'stop_time:={STOP_TIME}',
                            '-p', 'start_paused:=true',
                            '-p', f"disturbance.enabled:={'true' if disturbance else 'false'}")
    node = f'{controller}_node'
    control = processes.start(node)
    ros_context.spin_until(
        lambda: alive(recorder, plant, control)
        and graph.publishes('plant_node', '/flm/joint_states')
        and graph.subscribed(node, '/flm/joint_states')
        and graph.publishes(node, '/flm/voltage_command')
        and graph.publishes(node, '/flm/reference'), 60, 'the nodes did not come up')
    # Our graph view shows the plant's publishers before the recorder's readers have matched them
    # (its first ~80 ms of samples were lost so): the recorder's latched status says when it has.
    ros_context.spin_until(lambda: alive(recorder, plant, control) and graph.recorder_ready(controller),
                           60, lambda: f'not ready: {recorder_problems(rig(controller), graph.status)}')
    graph.resume()
    ros_context.spin_until(lambda: alive(recorder, plant, control)
                           and graph.sim_ns >= round(STOP_TIME * 1e9), 600,
                           lambda: f'sim time {graph.sim_ns * 1e-9:.3f} s')
    # Every message of the run in the bag before the nodes stop (their history goes with them):
    # its silence alone is not enough, a recorder starved of CPU sends no report either (under
    # load a sample went missing that way).
    expected = run_samples(STOP_TIME, 1000.0, lockstep=True)
    ros_context.spin_until(
        lambda: not recorder_shortfall(graph.status, expected), 120,
        lambda: 'the recorder holds ' + ', '.join(recorder_shortfall(graph.status, expected)))
    for process in (control, plant):
        process.send_signal(signal.SIGINT)
        assert process.wait(30) == 0, process.describe()
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(30) == 0, recorder.describe()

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
    assert cli.main(['analyze', str(path), '--plots', str(tmp_path / 'figures')]) == 0
    out = capsys.readouterr().out
    assert f"{result.metrics['rms_error']:>12.6g}" in out
    assert len(list((tmp_path / 'figures').glob('*.png'))) == 4
