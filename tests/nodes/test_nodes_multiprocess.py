"""Layer 3: the real plant_node and controller executables as processes over DDS."""

from __future__ import annotations

import json

import numpy as np
import pytest
import rosutil

pytest.importorskip('rclpy')

from sensor_msgs.msg import JointState  # noqa: E402

from flm_bringup import system  # noqa: E402
from flm_core.laws import make_controller  # noqa: E402
from flm_core.plant import FlexibleLinkPlant, PlantSettings  # noqa: E402
from flm_ros_common.interface import TOPICS, nanoseconds_from_stamp  # noqa: E402

pytestmark = [pytest.mark.slow]


class TopicProbe:
    """Last message per stamp of a JointState topic, recorded by a node of the test's context."""

    def __init__(self, ros, topic, name):
        self.by_stamp = {}
        self.subscription = ros.node(name).create_subscription(
            JointState, topic, self._on_message, 10_000)

    def _on_message(self, msg):
        self.by_stamp[nanoseconds_from_stamp(msg.header.stamp)] = msg

    def array(self, before_ns):
        keys = sorted(k for k in self.by_stamp if k < before_ns)
        return np.array(keys), np.array(
            [list(self.by_stamp[k].position) + list(self.by_stamp[k].velocity) for k in keys])


def _lockstep_run(ros, processes, duration, controller='ismc', extra=None):
    params = {'stop_time': duration, 'start_paused': True, **(extra or {})}
    run = len(processes.processes)
    probe = TopicProbe(ros, TOPICS['joint_states'], f'probe_{run}')
    watch = rosutil.DiagnosticsWatch(ros, f'watch_{run}', listeners={'states': probe.subscription})
    plant = processes.start('plant_node', *rosutil.ros_param_args(params))
    ctrl = processes.start(f'{controller}_node')
    watch.start_rig(system.rig(controller, record=False), [plant, ctrl])
    end_ns = round(duration * 1e9)
    ros.spin_until(lambda: end_ns in probe.by_stamp, timeout=240,
                   message=lambda: f'sim reached {max(probe.by_stamp, default=0) * 1e-9:.3f} s')
    ros.spin_for(0.2)
    for proc in (ctrl, plant):
        assert proc.stop() == 0, proc.describe()
    return probe.array(end_ns)


def test_lockstep_over_dds_matches_flm_sim_and_repeats_exactly(ros_context, processes, ros_domain):
    # 2 x 5000 samples: each run its own processes and discovery, every sample compared
    duration = 5.0
    stamps, states = _lockstep_run(ros_context, processes, duration)
    assert len(stamps) == 5_000
    np.testing.assert_array_equal(stamps, np.arange(5_000) * 1_000_000)
    offline = rosutil.run_script('flm', 'sim', '--controller', 'ismc', '--duration', '5',
                                 '--json', env=ros_domain, check=True)
    expected_rms = json.loads(offline.stdout)['rms_error']
    theta_d = 0.3 * np.sin(0.5 * stamps * 1e-9) + 0.2 * np.cos(0.5 * stamps * 1e-9)
    rms = float(np.sqrt(np.mean((states[:, 0] - theta_d) ** 2)))
    assert abs(rms - expected_rms) < 1e-9

    again_stamps, again = _lockstep_run(ros_context, processes, duration)
    np.testing.assert_array_equal(again_stamps, stamps)
    np.testing.assert_array_equal(again, states)


def test_composed_loop_is_the_two_process_loop_bit_for_bit(ros_context, processes):
    from flm_core.simulation import simulate

    duration = 3.0
    probe = TopicProbe(ros_context, TOPICS['joint_states'], 'composed_probe')
    composed = processes.start('composed_loop', '--controller', 'csmc', *rosutil.ros_param_args(
        {'stop_time': duration, 'disturbance.enabled': True, 'start_paused': True}))
    # Both nodes of one process find each other at once: the loop is held until the probe's
    # reader is matched on both sides (the plant reports whom its writers send to: a volatile
    # writer sends only to the readers *it* has matched, which under load came later than the
    # probe's match once, and the first samples were lost).
    watch = rosutil.DiagnosticsWatch(ros_context, listeners={'states': probe.subscription})
    watch.start_rig(system.rig('csmc', record=False), [composed])
    end_ns = round(duration * 1e9)
    ros_context.spin_until(lambda: end_ns in probe.by_stamp, timeout=240,
                           message=lambda: f'sim reached {max(probe.by_stamp, default=0) * 1e-9:.3f} s')
    ros_context.spin_for(0.2)
    assert composed.stop() == 0, composed.describe()
    stamps, states = probe.array(end_ns)
    offline = simulate('csmc', {'duration': duration, 'disturbance.enabled': True})
    np.testing.assert_array_equal(stamps, np.arange(len(offline.time)) * 1_000_000)
    np.testing.assert_array_equal(states, offline.states)


def test_composed_loop_refuses_an_unknown_controller(ros_domain):
    result = rosutil.run_script('composed_loop', '--controller', 'pid', env=ros_domain, timeout=60)
    assert result.returncode == 2
    assert "invalid choice: 'pid'" in result.stderr


def test_flm_param_set_changes_the_running_loop(ros_context, processes, ros_domain):
    ros = ros_context
    commands = TopicProbe(ros, TOPICS['voltage_command'], 'command_probe')
    watch = rosutil.DiagnosticsWatch(ros, listeners={'commands': commands.subscription})
    controller = processes.start('ismc_node')
    plant = processes.start('plant_node', *rosutil.ros_param_args({'stop_time': 1.0, 'start_paused': True}))
    watch.start_rig(system.rig('ismc', record=False), [plant, controller])
    ros.spin_until(lambda: 1_000_000_000 in commands.by_stamp, timeout=120)

    def flm_param(*args):
        return rosutil.run_script('flm', 'param', *args, env=ros_domain, timeout=60)

    refused = flm_param('set', '/ismc_node', 'switching_gain', '8')
    assert refused.returncode == 1
    assert 'expected' in refused.stdout and 'DOUBLE' in refused.stdout
    accepted = flm_param('set', '/ismc_node', 'switching_gain', '8.0')
    assert accepted.returncode == 0 and 'Set parameter successful' in accepted.stdout
    assert 'Double value is: 8.0' in flm_param('get', '/ismc_node', 'switching_gain').stdout
    assert flm_param('set', '/plant_node', 'stop_time', '2.0').returncode == 0
    ros.spin_until(lambda: 2_000_000_000 in commands.by_stamp, timeout=120)
    ros.spin_for(0.2)

    plant = FlexibleLinkPlant(PlantSettings.from_mapping({}), 1e-3)
    law = make_controller('ismc')
    expected = []
    for k in range(2000):
        if k == 1000:
            law.retune(gains=make_controller('ismc', {'switching_gain': 8.0}).gains)
        out = law.update(plant.t, plant.state)
        expected.append(out.voltage)
        plant.step(out.voltage)
    keys = sorted(k for k in commands.by_stamp if k < 2_000_000_000)
    volts = np.array([commands.by_stamp[k].effort[0] for k in keys])
    np.testing.assert_array_equal(keys, np.arange(2000) * 1_000_000)
    np.testing.assert_allclose(volts, expected, rtol=0, atol=1e-12)
