"""The benchmark's synthetic bag (bench/synthetic_bag.py) is a faithful bag of the run it holds.

Figures 6 and 7 time and size ``flm analyze`` on it, so it must be a bag analysis reads exactly as
a recorded run: rclpy-valid CDR for every patched message, the simulated samples and metrics back,
and :func:`returned_array_bytes` equal to what ``analyze_bag`` really returns.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root: bench.*

from rclpy.serialization import deserialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from bench.synthetic_bag import (  # noqa: E402
    PER_SAMPLE_TOPICS,
    default_clock_decimation,
    per_sample_messages,
    returned_array_bytes,
    run_result,
    write_synthetic_bag,
)
from flm_ros_common.interface import JOINT_NAMES, MOTOR_NAMES  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402

SECONDS = 0.4


@pytest.fixture(scope='module')
def result():
    return run_result(SECONDS)


def test_patched_messages_deserialize_with_rclpy_to_the_run(result):
    n = len(result.time)
    decimation = default_clock_decimation()
    assert decimation == 10
    topics = [topic for topic, _ in PER_SAMPLE_TOPICS]
    assert topics == ['/flm/joint_states', '/flm/measured_joint_states', '/clock', '/flm/voltage_command']
    state, measured, clock_index, command = range(4)
    decoded = {i: [] for i in range(len(PER_SAMPLE_TOPICS))}
    for index, _, data, seq in per_sample_messages(result):
        msg_type = Clock if index == clock_index else JointState
        decoded[index].append((seq, deserialize_message(data, msg_type)))
    grid = [k * 1_000_000 for k in range(n + 1)]
    clock_grid = grid[::decimation] + ([grid[-1]] if n % decimation else [])
    assert [len(decoded[i]) for i in range(4)] == [n + 1, n + 1, len(clock_grid), n]
    states = np.vstack([result.states, result.final_state])
    got = np.array([list(m.position) + list(m.velocity) for _, m in decoded[state]])
    np.testing.assert_array_equal(got[:, [0, 1, 2, 3]], states)
    assert all(list(m.name) == JOINT_NAMES for _, m in decoded[state])
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in decoded[state]]
    assert stamps == grid
    clock = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in decoded[clock_index]]
    assert clock == clock_grid
    np.testing.assert_array_equal([m.effort[0] for _, m in decoded[command]], result.command)
    assert all(list(m.name) == MOTOR_NAMES and not m.position for _, m in decoded[command])
    # the applied voltage rides in the state's and the sensors' effort: the step that ended there
    applied = [0.0, *result.voltage]
    for index in (state, measured):
        np.testing.assert_array_equal([m.effort[0] for _, m in decoded[index]], applied)
        np.testing.assert_array_equal([m.effort[1] for _, m in decoded[index]], 0.0)
    np.testing.assert_array_equal([m.position[0] for _, m in decoded[measured]], states[:, 0])


def test_flm_analyze_of_the_bag_gives_the_simulated_run(tmp_path, result):
    path = tmp_path / 'synthetic.mcap'
    info = write_synthetic_bag(path, SECONDS)
    n = len(result.time)
    assert info['samples'] == n
    assert info['topics']['/flm/joint_states'] == n + 1
    clocks = n // 10 + 1 + (1 if n % 10 else 0)
    assert info['topics']['/clock'] == clocks
    assert info['messages'] == sum(info['topics'].values()) == 3 * n + 2 + clocks + 2
    record = analyze_bag(path)
    # ns / 1e9 (analysis) against ns * 1e-9 (simulate): the same grid to the last bit or one ulp.
    np.testing.assert_allclose(record.time, result.time, rtol=3e-16, atol=0)
    np.testing.assert_array_equal(record.states, result.states)
    np.testing.assert_array_equal(record.voltage, result.voltage)
    np.testing.assert_array_equal(record.final_state, result.final_state)
    for name, value in info['metrics'].items():
        np.testing.assert_allclose(record.metrics[name], value, rtol=0, atol=0)
    assert record.controller == 'ismc' and record.disturbance
    # no internals in the bag (publish_internals off): recomputed, exactly the controller's
    np.testing.assert_array_equal(record.command, result.command)
    np.testing.assert_array_equal(record.reference, result.reference)
    np.testing.assert_array_equal(record.error, result.error)
    np.testing.assert_array_equal(record.sliding, result.sliding)
    assert record.missing_samples == record.incomplete_samples == record.duplicate_samples == 0
    arrays = (record.time, record.states, record.voltage, record.command, record.reference,
              record.error, record.sliding)
    assert returned_array_bytes(n) == sum(a.nbytes for a in arrays)
