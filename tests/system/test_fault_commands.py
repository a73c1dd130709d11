"""Fault: a hostile or broken publisher floods the plant's command topic.

10 000 commands: NaN, +-inf, +-1e9, +-1e300, denormals, -0.0, no value at all, ordinary volts, with
stamps that answer the current sample, an old one, a future one, negative or malformed times, in no
order. Promise: the state stays finite, the applied voltage never exceeds the amplifier limit, every
command is applied or refused by the rules, and every bad one is counted (rejected_commands for
non-finite values, stale_commands for stamps that answer no sample the plant can step). The
rules are replayed on the core plant, so the test knows the exact count and the exact trajectory.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from faultkit import DATA_QOS, PERIOD_NS, PLANT_STATUS, Probe, assert_grid, core_plant, finite, start_plant
from sensor_msgs.msg import JointState

from flm_ros_common.interface import TOPICS, nanoseconds_from_stamp

pytestmark = pytest.mark.slow

VOLTAGE_LIMIT = 10.0
COMMANDS = 10_000
CHUNK = 250  # well inside the depth-1000 reliable queues, so nothing is dropped on the way
VALUES = [math.nan, -math.nan, math.inf, -math.inf, 1e9, -1e9, 1e300, -1e300, 5e-324, -2.2e-308,
          -0.0, None, 'extra']


def _random_command(rng, current_ns: int) -> JointState:
    """One random command, given the sample the plant is at (ns)."""
    msg = JointState()
    msg.name = ['hub_motor']
    pick = rng.integers(len(VALUES) + 4)
    if pick >= len(VALUES):  # a quarter ordinary, in-range or a bit beyond the limit
        msg.effort = [float(rng.uniform(-1.5, 1.5) * VOLTAGE_LIMIT)]
    elif VALUES[pick] is None:
        msg.effort = []  # no value: refused like NaN
    elif VALUES[pick] == 'extra':
        msg.effort = [float(rng.uniform(-5, 5)), math.nan, math.inf]  # effort[0] counts
    else:
        msg.effort = [VALUES[pick]]
    kind = rng.integers(8)
    if kind < 3:  # answers the current sample
        stamp = Time(sec=current_ns // 1_000_000_000, nanosec=current_ns % 1_000_000_000)
    elif kind == 3:  # an old sample
        back = int(rng.integers(1, 50)) * PERIOD_NS
        ns = max(current_ns - back, 0) if current_ns else PERIOD_NS * 7
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    elif kind == 4:  # the future
        ns = current_ns + int(rng.integers(1, 10_000)) * PERIOD_NS
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    elif kind == 5:  # before time began
        stamp = Time(sec=int(rng.integers(-2**31, 0)), nanosec=int(rng.integers(0, 10**9)))
    elif kind == 6:  # malformed: nanosec beyond a second
        stamp = Time(sec=int(rng.integers(0, 5)), nanosec=int(rng.integers(10**9, 2**32)))
    else:  # anywhere
        stamp = Time(sec=int(rng.integers(-2**31, 2**31)), nanosec=int(rng.integers(0, 2**32)))
    msg.header.stamp = stamp
    return msg


def test_command_burst_is_refused_counted_and_never_exceeds_the_limit(ros_context, processes):
    probe = Probe(ros_context, topics=('joint_states',))
    # No controller: the lockstep plant waits at t = 0 and steps only on our commands. A long
    # watchdog timeout keeps it from coasting while we pause between chunks.
    # No rig (the test is the controller): the plant's death stops every wait.
    ros_context.depend_on([start_plant(processes, command_timeout=60.0, diagnostics_period=0.1,
                                       amplifier__voltage_limit=VOLTAGE_LIMIT)])
    publisher = probe.node.create_publisher(JointState, TOPICS['voltage_command'], DATA_QOS)
    probe.wait(lambda: publisher.get_subscription_count() > 0, timeout=60)
    probe.wait(lambda: 0 in probe['joint_states'].by_stamp, timeout=60)
    probe.wait_status(PLANT_STATUS, lambda s: True, timeout=30)

    rng = np.random.default_rng(20240607)
    expected_plant = core_plant(**{'amplifier.voltage_limit': VOLTAGE_LIMIT})
    expected = {'rejected_commands': 0, 'stale_commands': 0}
    expected_applied = []
    sent = 0
    while sent < COMMANDS:
        for _ in range(min(CHUNK, COMMANDS - sent)):
            current = expected_plant.k * PERIOD_NS
            msg = _random_command(rng, current)
            # The plant's rules, replayed on the core.
            volts = float(msg.effort[0]) if msg.effort else math.nan
            if not math.isfinite(volts):
                expected['rejected_commands'] += 1
            if nanoseconds_from_stamp(msg.header.stamp) == current:
                expected_applied.append(expected_plant.step(volts))
            else:
                expected['stale_commands'] += 1
            publisher.publish(msg)
            sent += 1
        # Close the chunk with an ordinary answer to the current sample: once the plant has
        # published the sample after it, it has processed the whole chunk (one ordered stream).
        current = expected_plant.k * PERIOD_NS
        msg = JointState(name=['hub_motor'], effort=[float(rng.uniform(-VOLTAGE_LIMIT, VOLTAGE_LIMIT))])
        msg.header.stamp = Time(sec=current // 1_000_000_000, nanosec=current % 1_000_000_000)
        expected_applied.append(expected_plant.step(msg.effort[0]))
        publisher.publish(msg)
        target = expected_plant.k * PERIOD_NS
        probe.wait(lambda target=target: probe['joint_states'].newest >= target, timeout=60,
                   message=lambda target=target: f'plant at {probe["joint_states"].newest} ns, '
                                                 f'expected {target} ns')

    final = expected_plant.k * PERIOD_NS
    probe.wait(lambda: probe['joint_states'].newest >= final, timeout=30)
    status = probe.fresh_status(PLANT_STATUS, timeout=10)

    stamps, states = probe['joint_states'].states()
    assert_grid(stamps)
    assert stamps[-1] == final, 'the plant stepped other than on the commands for its sample'
    assert finite(states)
    applied_stamps, applied = probe['joint_states'].applied()
    assert_grid(applied_stamps)
    assert np.max(np.abs(applied)) <= VOLTAGE_LIMIT
    np.testing.assert_array_equal(applied, expected_applied)
    np.testing.assert_array_equal(states[-1], expected_plant.state)

    assert status['rejected_commands'] == expected['rejected_commands']
    assert status['stale_commands'] == expected['stale_commands']
    assert status['rejected_samples'] == expected_plant.rejected_commands
    assert status['saturated_samples'] == expected_plant.saturated_samples
    assert status['interlock_trips'] == expected_plant.interlock_trips
    assert status['watchdog_trips'] == 0
    assert expected['rejected_commands'] > 2000 and expected['stale_commands'] > 5000
    assert expected_plant.saturated_samples > 100
