"""The hand CDR of JointState against rclpy's serialization and deserialization."""

from __future__ import annotations

import math

import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_ros_common.interface import stamp_from_nanoseconds  # noqa: E402
from flm_ros_common.joint_state_cdr import (  # noqa: E402
    JointStateDecoder,
    JointStateEncoder,
    header_stamp_from_cdr,
    joint_state_from_cdr,
    stamp_from_cdr,
)

CASES = [
    (['hub', 'link'], (0.1, -0.2), (3.0, 4.5), (1.25, 0.0)),   # the plant's state
    (['hub', 'link'], (0.1, 1e-9), (), (-7.5, 0.0)),          # the sensors
    (['hub_motor'], (), (), (math.pi,)),                       # a command
    (['a', 'bc', 'def', 'ghij', 'klmno'], (1.0,) * 5, (), ()),  # names of every length mod 4
    ([], (), (), ()),
]


@pytest.mark.parametrize('case', range(len(CASES)))
@pytest.mark.parametrize('stamp_ns', [0, 1_000_000, 1_700_000_123_456_789])
def test_encoder_bytes_equal_rclpy_serialization(case, stamp_ns):
    names, position, velocity, effort = CASES[case]
    msg = JointState()
    msg.header.stamp = stamp_from_nanoseconds(stamp_ns)
    msg.name = names
    msg.position, msg.velocity, msg.effort = list(position), list(velocity), list(effort)
    encode = JointStateEncoder(names, len(position), len(velocity), len(effort))
    data = encode(stamp_ns, position, velocity, effort)
    reference = serialize_message(msg)
    # The padding bytes are unspecified (Fast CDR leaves what its buffer held), and rclpy's
    # serialized message runs on past the last field: rclpy reads ours back as the message.
    assert len(data) <= len(reference)
    assert deserialize_message(data, JointState) == msg
    assert JointStateDecoder()(data) == JointStateDecoder()(reference) == (
        stamp_ns, tuple(names), position, velocity, effort)
    assert joint_state_from_cdr(data)[0] == stamp_ns


def test_one_encoder_packs_many_samples_and_the_decoder_reads_each():
    encode = JointStateEncoder(['hub', 'link'], 2, 2, 2)
    decode = JointStateDecoder()
    for k in range(50):
        values = (k * 0.1, -k * 0.01)
        data = encode(k * 1_000_000, values, values, (float(k), 0.0))
        stamp, names, position, velocity, effort = decode(data)
        assert (stamp, names, position, effort) == (k * 1_000_000, ('hub', 'link'), values, (float(k), 0.0))


def test_the_header_stamp_is_read_as_the_message_holds_it():
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 3, 999_999_999
    data = serialize_message(msg)
    assert header_stamp_from_cdr(data) == (3, 999_999_999)
    assert stamp_from_cdr(data) == 3_999_999_999
    assert header_stamp_from_cdr(data[:11]) is None and stamp_from_cdr(data[:11]) is None
    big_endian = b'\x00\x00' + data[2:]
    assert header_stamp_from_cdr(big_endian) is None and stamp_from_cdr(big_endian) is None
