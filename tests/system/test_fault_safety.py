"""Safe defaults and what /diagnostics says about them.

* The amplifier limit: whatever the controller asks, the plant applies at most
  ``amplifier.voltage_limit`` and reports the time spent saturated (samples and seconds).
* The deflection interlock: once ``|alpha|`` passes ``deflection_limit`` the plant applies 0 V,
  latched until ``flm/reset``, and says so (WARN).
* Every node's /diagnostics status carries its counters; the controller refuses and counts states
  it cannot use.
* Discovery stays on this machine unless asked otherwise: ``flm run`` forces
  ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and drops static peers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from faultkit import (
    DATA_QOS,
    ISMC_STATUS,
    PERIOD_NS,
    PLANT_STATUS,
    Probe,
    assert_grid,
    offline_loop,
    start_controller,
    start_plant,
)
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from flm_bringup import system
from flm_ros_common.interface import TOPICS, stamp_from_nanoseconds, state_message, voltage_message

pytestmark = pytest.mark.slow

VOLTAGE_LIMIT = 0.25    # V: the paper's I-SMC asks up to 0.41 V at the start
DEFLECTION_LIMIT = 0.01  # rad: it deflects the link to 0.0157 rad in the first 0.3 s
DURATION = 0.3
SAMPLES = round(DURATION * 1000)

PLANT_KEYS = {'sim_time', 'loop_rate', 'late_commands', 'missing_commands', 'stale_commands',
              'watchdog_trips', 'watchdog_active', 'watchdog_samples', 'saturated_samples',
              'saturation_time', 'rejected_commands', 'rejected_samples', 'rejected_parameters',
              'interlock_trips', 'interlock_latched'}
CONTROLLER_KEYS = {'loop_rate', 'samples', 'resets', 'bad_states', 'rejected_parameters'}


def _run(probe, stop_ns):
    probe.wait(lambda: probe['joint_states'].newest >= stop_ns, timeout=120,
               message=lambda: f"states reached {probe['joint_states'].newest} ns")
    stamps, applied = probe['joint_states'].applied(hi=stop_ns)
    return stamps, applied, probe['joint_states'].states(hi=stop_ns)[1]


def test_voltage_limit_and_deflection_interlock_hold_and_are_reported(ros_context, processes):
    probe = Probe(ros_context)
    plant = start_plant(processes, stop_time=DURATION, diagnostics_period=0.1, start_paused=True,
                        amplifier__voltage_limit=VOLTAGE_LIMIT, deflection_limit=DEFLECTION_LIMIT)
    controller = start_controller(processes, 'ismc', diagnostics_period=0.1)
    probe.start_rig(system.rig('ismc', record=False), [plant, controller], timeout=60)
    stop_ns = round(DURATION * 1e9)
    stamps, applied, states = _run(probe, stop_ns)
    expected = offline_loop('ismc', SAMPLES, plant={'amplifier.voltage_limit': VOLTAGE_LIMIT,
                                                    'deflection_limit': DEFLECTION_LIMIT})
    assert_grid(stamps)
    np.testing.assert_array_equal(applied, expected['applied'])
    np.testing.assert_array_equal(states, expected['states'])

    # The limit: never more than the amplifier gives, whatever was asked.
    _, commands = probe['voltage_command'].series('effort', hi=stop_ns)
    assert np.max(np.abs(commands)) > VOLTAGE_LIMIT == np.max(np.abs(applied))
    # The interlock: from the first sample after |alpha| passed the limit, 0 V to the end.
    tripped = int(np.argmax(np.abs(states[:, 1]) > DEFLECTION_LIMIT))
    assert 0 < tripped < SAMPLES - 100
    np.testing.assert_array_equal(applied[tripped:], 0.0)
    assert np.all(applied[:tripped] != 0.0)
    saturated = int(np.sum(np.abs(commands[:tripped]) > VOLTAGE_LIMIT))
    np.testing.assert_array_equal(applied[:tripped],
                                  np.clip(commands[:tripped], -VOLTAGE_LIMIT, VOLTAGE_LIMIT))

    status = probe.fresh_status(PLANT_STATUS, timeout=10)
    assert PLANT_KEYS <= status.keys()
    assert status['saturated_samples'] == saturated > 0
    np.testing.assert_allclose(status['saturation_time'], saturated * 1e-3, rtol=1e-12)
    assert status['interlock_latched'] and status['interlock_trips'] == 1
    assert status['level'] == 1 and 'interlock' in status['message']
    assert status['watchdog_trips'] == 0 and status['rejected_commands'] == 0
    assert any(h[4]['loop_rate'] > 0 for h in probe.status_history if h[1] == PLANT_STATUS)
    controller = probe.fresh_status(ISMC_STATUS, timeout=10)
    assert CONTROLLER_KEYS <= controller.keys()
    assert controller['samples'] >= SAMPLES and controller['bad_states'] == 0 and controller['level'] == 0

    # Latched until reset: the reset clears it, and the run repeats exactly, tripping again.
    for log in probe.logs.values():
        log.clear()
    response = probe.call(probe.node.create_client(Trigger, 'flm/reset'), Trigger.Request())
    assert response.success
    probe.wait_status(PLANT_STATUS, lambda s: s['sim_time'] < DURATION, timeout=10)
    _, again, _ = _run(probe, stop_ns)
    np.testing.assert_array_equal(again, expected['applied'])
    status = probe.fresh_status(PLANT_STATUS, timeout=10)
    assert status['interlock_trips'] == 2, 'counted since start-up, across the reset'
    assert status['saturated_samples'] == 2 * saturated


def test_controller_refuses_and_counts_states_it_cannot_use(ros_context, processes):
    probe = Probe(ros_context, topics=('voltage_command',))
    # No rig (the test is the plant): the controller's death stops every wait.
    ros_context.depend_on([start_controller(processes, 'ismc', diagnostics_period=0.1)])
    rogue = probe.node.create_publisher(JointState, TOPICS['joint_states'], DATA_QOS)
    probe.wait(lambda: rogue.get_subscription_count() > 0, timeout=60)
    probe.wait_publishers('flm/voltage_command', 1, timeout=60)
    # The rogue sends to the controller; the controller must also have matched the rogue, or it
    # drops the first bad state.
    probe.wait_matched_all([ISMC_STATUS], timeout=60)
    bad = [state_message(stamp_from_nanoseconds(k * PERIOD_NS), [math.nan, 0.0, 0.0, 0.0]) for k in range(3)]
    bad.append(state_message(stamp_from_nanoseconds(3 * PERIOD_NS), [0.1, math.inf, 0.0, 0.0]))
    short = JointState(name=['hub'], position=[0.1])
    short.header.stamp = stamp_from_nanoseconds(4 * PERIOD_NS)
    bad.append(short)
    good = state_message(stamp_from_nanoseconds(5 * PERIOD_NS), [0.1, 0.0, 0.0, 0.0])
    # One at a time: a controller answers only the newest of the states queued when it wakes, so
    # a burst would have it look at the last one only (counted as skipped_states).
    for count, msg in enumerate(bad, start=1):
        rogue.publish(msg)
        probe.wait_status(ISMC_STATUS, lambda s, count=count: s['bad_states'] == count, timeout=10)
    rogue.publish(good)
    probe.wait(lambda: 5 * PERIOD_NS in probe['voltage_command'].by_stamp, timeout=30)
    status = probe.wait_status(ISMC_STATUS, lambda s: s['samples'] == 1, timeout=10)
    assert status['bad_states'] == len(bad) and status['skipped_states'] == 0
    assert status['level'] == 1 and 'without a command' in status['message']
    assert set(probe['voltage_command'].by_stamp) == {5 * PERIOD_NS}, 'no command for a bad state'
    assert math.isfinite(probe['voltage_command'].by_stamp[5 * PERIOD_NS].effort[0])


def test_flm_run_keeps_discovery_on_this_machine():
    from flm_bringup.processes import run_environ

    env = run_environ(42, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_STATIC_PEERS': '192.0.2.7',
                           'ROS_LOCALHOST_ONLY': '0', 'PATH': '/usr/bin'})
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 'ROS_STATIC_PEERS' not in env and 'ROS_LOCALHOST_ONLY' not in env
    assert env['ROS_DOMAIN_ID'] == '42' and env['PATH'] == '/usr/bin'


@pytest.mark.parametrize('mode', ['realtime', 'lockstep'])
def test_plant_with_use_sim_time_on_still_steps_and_guards(ros_context, processes, mode):
    """A blanket ``use_sim_time: true`` (common in launch files) must not stop the plant's own timers.

    The plant's clock would then be its own /clock, which stands still exactly when the realtime loop
    must start and when the lockstep watchdog must fire. No controller here: realtime steps at 0 V
    counting missing commands, then trips the watchdog; lockstep waits, and trips once armed.
    """
    probe = Probe(ros_context, topics=('joint_states',))
    # No rig (no controller): its death stops every wait.
    ros_context.depend_on([start_plant(processes, mode=mode, use_sim_time=True, stop_time=5.0,
                                       command_timeout=0.2, diagnostics_period=0.1)])
    if mode == 'lockstep':  # arm the watchdog with one valid answer, then fall silent
        publisher = probe.node.create_publisher(JointState, TOPICS['voltage_command'], DATA_QOS)
        probe.wait(lambda: publisher.get_subscription_count() > 0 and 0 in probe['joint_states'].by_stamp,
                   timeout=60)
        publisher.publish(voltage_message(stamp_from_nanoseconds(0), 0.1))
    status = probe.wait_status(PLANT_STATUS, lambda s: s['watchdog_trips'] == 1, timeout=60)
    assert status['watchdog_active']
    probe.wait_sim_time(0.1, timeout=60)  # and it coasts on at 0 V, real-time paced
    _, applied = probe['joint_states'].applied()
    assert np.count_nonzero(applied) == (1 if mode == 'lockstep' else 0)
