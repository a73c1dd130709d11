"""The recorder's drawing of a beam: each drawing on the shape of its own stamp, whichever topic the
recorder drained first (no graph: the scene object with serialized messages)."""

from __future__ import annotations

import logging
import random
import struct

import pytest

pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from flm_ros_common.interface import JOINT_NAMES, named_values_message, stamp_from_nanoseconds, state_message  # noqa: E402
from flm_tools.live_scene import RobotDescription, description_path  # noqa: E402
from flm_tools.recorder.scene import RecorderScene  # noqa: E402
from flm_tools.scene_markers import RigMarkerEncoder, rig_markers  # noqa: E402

MS = 1_000_000
STAMPS = [k * 50 * MS for k in range(12)]  # the display grid at 20 a sim second


class _Logger:
    def __init__(self):
        self.warnings = []

    def warning(self, text, **_):
        self.warnings.append(text)


def _shape(k: int) -> list[float]:
    return [0.01 * (k + 1) / i for i in range(1, 6)]


def _state(stamp: int) -> bytes:
    alpha = sum(_shape(stamp // (50 * MS)))
    return serialize_message(state_message(stamp_from_nanoseconds(stamp), [0.1, alpha, 0, 0]))


def _shape_msg(stamp: int) -> bytes:
    k = stamp // (50 * MS)
    names = [f'q_{i}' for i in range(1, 6)]
    return serialize_message(named_values_message(stamp_from_nanoseconds(stamp), names, _shape(k)))


def _expected(description, stamp: int) -> MarkerArray:
    k = stamp // (50 * MS)
    positions = {'hub': 0.1, 'link': sum(_shape(k))}
    return rig_markers(description, positions, stamp_from_nanoseconds(stamp), _shape(k))


#: 5 s of sim: one topic 100 drawings ahead of the other (the shapes ran more than 32 ahead of a
#: lagging state queue in a fresh clone's run, and the 32 kept then were all newer than the state).
LONG_STAMPS = [k * 50 * MS for k in range(100)]


@pytest.mark.parametrize('order, stamps', [
    ('states_first', STAMPS), ('shapes_first', STAMPS), ('interleaved', STAMPS),
    ('states_first', LONG_STAMPS), ('shapes_first', LONG_STAMPS),
    ('shapes_a_second_ahead', LONG_STAMPS)], ids=[
    'states_first', 'shapes_first', 'interleaved', 'states_5s_ahead', 'shapes_5s_ahead',
    'shapes_1s_ahead'])
def test_every_drawing_takes_the_shape_of_its_own_stamp(order, stamps):
    description = RobotDescription.from_file(description_path())
    logger = _Logger()
    scene = RecorderScene(description, 20.0, '/flm/live/link_shape', lambda: True, logger)
    drawings = []
    if order == 'states_first':  # the state topic drained all its intervals ahead of the shapes
        for stamp in stamps:
            drawings += scene.on_state(stamp, _state(stamp), stamp, stamp)
        for stamp in stamps:
            drawings += scene.on_shape(_shape_msg(stamp))
    elif order == 'shapes_first':
        for stamp in stamps:
            drawings += scene.on_shape(_shape_msg(stamp))
        for stamp in stamps:
            drawings += scene.on_state(stamp, _state(stamp), stamp, stamp)
    elif order == 'shapes_a_second_ahead':  # 20 shapes ahead all along: the scene keeps few
        for k, stamp in enumerate(stamps):
            drawings += scene.on_shape(_shape_msg(stamp))
            if k >= 20:
                drawings += scene.on_state(stamps[k - 20], _state(stamps[k - 20]), stamps[k - 20],
                                           stamps[k - 20])
                assert len(scene._shapes) <= 21
        for stamp in stamps[-20:]:
            drawings += scene.on_state(stamp, _state(stamp), stamp, stamp)
    else:
        for stamp in stamps:
            drawings += scene.on_state(stamp, _state(stamp), stamp, stamp)
            drawings += scene.on_shape(_shape_msg(stamp))
    drawings += scene.finish()
    assert not logger.warnings
    drawn = {log_time: deserialize_message(data, MarkerArray) for log_time, _, data in drawings}
    assert sorted(drawn) == stamps
    for stamp, markers in drawn.items():
        expected = _expected(description, stamp)
        assert [(m.ns, m.pose.orientation.z, m.pose.orientation.w) for m in markers.markers] == \
            [(m.ns, m.pose.orientation.z, m.pose.orientation.w) for m in expected.markers], stamp


def test_drawings_whose_shapes_never_come_are_drawn_with_the_newest_before_them():
    description = RobotDescription.from_file(description_path())
    scene = RecorderScene(description, 20.0, '/flm/live/link_shape', lambda: True, logging.getLogger('t'))
    drawings = scene.on_shape(_shape_msg(0))
    for stamp in STAMPS:
        drawings += scene.on_state(stamp, _state(stamp), stamp, stamp)
    assert len(drawings) == 1  # sample 0, on its own shape; the rest wait
    drawings += scene.finish()
    assert [log_time for log_time, _, _ in drawings] == STAMPS
    assert scene.finish() == []


def _round_trip(markers: MarkerArray) -> MarkerArray:
    """What a bag holds of a MarkerArray: its float32 fields at float32 precision."""
    return deserialize_message(serialize_message(markers), MarkerArray)


def _pose_bits(markers: MarkerArray) -> list[bytes]:
    return [struct.pack('<7d', m.pose.position.x, m.pose.position.y, m.pose.position.z,
                        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                        m.pose.orientation.w) for m in markers.markers]


def test_the_encoders_bytes_are_rig_markers_to_the_bit():
    description = RobotDescription.from_file(description_path())
    encode = RigMarkerEncoder(description)
    rest = _pose_bits(deserialize_message(encode(dict.fromkeys(JOINT_NAMES, 0.0), 0, 0), MarkerArray))
    rng = random.Random(7)
    for k in range(60):
        positions = dict(zip(JOINT_NAMES, (rng.uniform(-4.0, 4.0), rng.uniform(-0.2, 0.2))))
        sec, nanosec = rng.randrange(2 ** 31), rng.randrange(10 ** 9)
        shape = None if k % 3 == 0 else [rng.uniform(-0.02, 0.02) for _ in range(rng.randint(1, 8))]
        expected = _round_trip(rig_markers(description, positions, Time(sec=sec, nanosec=nanosec), shape))
        got = deserialize_message(encode(positions, sec, nanosec, shape), MarkerArray)
        assert got == expected
        # == takes -0.0 for 0.0: the poses to the bit as well
        assert _pose_bits(got) == _pose_bits(expected)
        assert sum(a != b for a, b in zip(_pose_bits(got), rest)) >= len(rest) - 1  # all but the base moved
        assert [m.header.stamp for m in got.markers] == [Time(sec=sec, nanosec=nanosec)] * len(got.markers)


def test_the_recorders_drawing_is_the_states_rig_markers():
    description = RobotDescription.from_file(description_path())
    scene = RecorderScene(description, 20.0, '/flm/live/link_shape', lambda: False, _Logger())
    stamp = 150 * MS
    state = state_message(stamp_from_nanoseconds(stamp), [0.7, -0.03, 0.0, 0.0])
    (drawing,) = scene.on_state(stamp, serialize_message(state), 11, 12)
    assert drawing[:2] == (11, 12)
    positions = dict(zip(state.name, state.position))
    expected = _round_trip(rig_markers(description, positions, state.header.stamp))
    got = deserialize_message(drawing[2], MarkerArray)
    assert got == expected and _pose_bits(got) == _pose_bits(expected)
