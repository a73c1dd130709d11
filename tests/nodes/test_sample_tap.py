"""Layer 1: the sample tap's batches (flm_ros_common.sample_tap) against rclpy's own CDR."""

from __future__ import annotations

import struct

import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import UInt8MultiArray  # noqa: E402

from flm_ros_common.interface import TOPIC_SPECS, stamp_from_nanoseconds, state_message  # noqa: E402
from flm_ros_common.sample_tap import TAP_ROLES, TapBatch, tap_records  # noqa: E402


def _messages():
    state = serialize_message(state_message(stamp_from_nanoseconds(1_000_000), [0.1, -0.2, 0.3, 0.4]))
    return [(0, 1_700_000_000_000_000_001, state), (1, 1_700_000_000_000_000_002, state[:-3]),
            (2, 1_700_000_000_000_000_900, b''), (0, -5, b'\x01' * 1001)]


def test_a_batch_is_the_uint8_multi_array_rclpy_reads_and_gives_back_every_record_in_order():
    batch = TapBatch()
    for record in _messages():
        batch.add(*record)
    assert batch.records == 4
    data = batch.take()
    assert batch.records == 0 and batch.take() is None  # emptied
    message = deserialize_message(data, UInt8MultiArray)
    assert message.layout.dim == [] and message.layout.data_offset == 0
    # rclpy's own serialization of the same array is the same bytes
    assert serialize_message(message) == data
    assert list(tap_records(data)) == _messages()
    assert list(tap_records(serialize_message(message))) == _messages()


def test_the_tap_carries_the_plant_s_loop_topics_and_is_not_itself_recorded():
    assert TAP_ROLES == ('joint_states', 'measured', 'voltage_command')
    spec = TOPIC_SPECS['sample_tap']
    assert spec.type == 'std_msgs/msg/UInt8MultiArray' and spec.publishers == ('plant',)
    assert not spec.recorded and all(TOPIC_SPECS[role].recorded for role in TAP_ROLES)
    assert spec.name.split('/')[-1].startswith('_')  # hidden from `ros2 topic list`


@pytest.mark.parametrize('damage, message', [
    (lambda d: d[:10], 'not a sample-tap batch'),
    (lambda d: b'\x01\x01' + d[2:], 'not a sample-tap batch'),  # big endian
    (lambda d: d[:4] + struct.pack('<I', 1) + d[8:], 'not a sample-tap batch'),  # a layout
    (lambda d: d[:-1], 'cut short'),
    (lambda d: d[:12] + struct.pack('<I', 10) + d[16:26], 'inside a record header'),
    (lambda d: d[:16] + b'\x07' + d[17:], 'does not fit'),  # no such topic index
])
def test_a_damaged_batch_is_refused_with_what_is_wrong(damage, message):
    batch = TapBatch()
    for record in _messages():
        batch.add(*record)
    with pytest.raises(ValueError, match=message):
        list(tap_records(damage(batch.take())))


def test_records_before_the_damage_come_out_first():
    batch = TapBatch()
    batch.add(0, 1, b'abc')
    batch.add(1, 2, b'defg')
    data = batch.take()
    cut = data[:12] + struct.pack('<I', len(data) - 16 + 5) + data[16:] + b'\x02' * 5
    records = tap_records(cut)
    assert next(records) == (0, 1, b'abc') and next(records) == (1, 2, b'defg')
    with pytest.raises(ValueError, match='inside a record header'):
        next(records)
