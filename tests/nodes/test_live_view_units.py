"""live_view's pieces without a server: topics served, parameter type mapping, the scene messages,
which hosts are this machine only, the malformed-frame filter."""

from __future__ import annotations

import logging
import math

import pytest

pytest.importorskip('rclpy')
pytest.importorskip('foxglove')

from foxglove.messages import Timestamp  # noqa: E402
from foxglove.websocket import Parameter, ParameterType  # noqa: E402
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402
from rclpy.parameter import Parameter as RosParameter  # noqa: E402

from flm_tools.live_scene import RobotDescription, description_path  # noqa: E402
from flm_tools.live_view import (  # noqa: E402
    _MESSAGE_CLASSES,
    _MalformedFrames,
    _to_foxglove,
    _to_ros,
    frame_transforms,
    is_loopback,
    scene_entities,
    served_topics,
    source_topic,
)


def test_a_live_only_topic_is_read_as_itself_and_the_others_from_their_copies():
    state = 'sensor_msgs/msg/JointState'
    assert source_topic('/rig2/flm/live/link_shape', state) == '/rig2/flm/live/link_shape'
    assert source_topic('/flm/live/link_shape', state) == '/flm/live/link_shape'
    assert source_topic('/rig2/flm/joint_states', state) == '/rig2/flm/live/joint_states'
    assert source_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray') == '/diagnostics'


def test_served_topics_follow_the_namespace():
    topics = served_topics('/rig2')
    assert topics['/rig2/flm/joint_states'] == 'sensor_msgs/msg/JointState'
    assert topics['/rig2/flm/node_parameters'] == 'rcl_interfaces/msg/ParameterEvent'
    assert topics['/diagnostics'] == 'diagnostic_msgs/msg/DiagnosticArray'
    assert topics['/clock'] == 'rosgraph_msgs/msg/Clock'
    assert topics['/rig2/flm/live/link_shape'] == 'sensor_msgs/msg/JointState'
    # Every topic of the contract a viewer reads (the recorder's status is not one).
    from flm_ros_common.interface import TOPIC_SPECS

    assert len(topics) == sum('viewer' in spec.readers for spec in TOPIC_SPECS.values()) == 11
    assert '/rig2/flm/recorder/status' not in topics
    assert '/rig2/flm/reference' in topics  # the controller's live copy, for the plots
    for type_name in set(topics.values()):
        cls = _MESSAGE_CLASSES[type_name]
        assert f'{cls.__module__.split(".")[0]}/msg/{cls.__name__}' == type_name


@pytest.mark.parametrize(('wire', 'ros_type', 'value'), [
    (Parameter('k', value=7.0, type=ParameterType.Float64), RosParameter.Type.DOUBLE, 7.0),
    (Parameter('k', value=5), RosParameter.Type.INTEGER, 5),   # refused by a double, as ros2 param set
    (Parameter('k', value=True), RosParameter.Type.BOOL, True),
    (Parameter('k', value='paper'), RosParameter.Type.STRING, 'paper'),
    (Parameter('k', value=[1.0, 2.0], type=ParameterType.Float64Array), RosParameter.Type.DOUBLE_ARRAY,
     [1.0, 2.0]),
], ids=['double', 'integer', 'bool', 'string', 'double-array'])
def test_wire_types_reach_rclpy_unchanged(wire, ros_type, value):
    ros = _to_ros('k', wire)
    assert ros.type_ == ros_type
    assert list(ros.value) == value if isinstance(value, list) else ros.value == value


def test_doubles_go_out_typed_float64():
    assert _to_foxglove('/n.k', 5.0).type == ParameterType.Float64
    assert _to_foxglove('/n.k', 5.0).get_value() == 5.0
    assert _to_foxglove('/n.k', 5).type is None
    assert _to_foxglove('/n.k', (1.0, 2.0)).type == ParameterType.Float64Array


def _decoded(message):
    """An SDK message read back with protobuf, from the schema the SDK advertises for it."""
    schema = type(message).get_schema()
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    decoder = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return decoder.FromString(message.encode())


def test_scene_has_every_visual_and_a_transform_per_joint():
    description = RobotDescription.from_file(description_path())
    stamp = Timestamp(sec=3, nsec=250)
    update = _decoded(scene_entities(description, stamp))
    entities = {e.frame_id: e for e in update.entities}
    assert set(entities) == {v.link for v in description.visuals}
    assert all(e.frame_locked for e in entities.values())
    assert len(entities['hub_link'].cylinders) == 1 and len(entities['link_segment_3'].cubes) == 1
    assert entities['link_segment_3'].cubes[0].size.x == pytest.approx(0.105)
    assert entities['hub_link'].cylinders[0].size.x == pytest.approx(0.05)
    transforms = _decoded(frame_transforms(description, {'hub': 0.4, 'link': -0.02}, stamp)).transforms
    assert all((t.timestamp.seconds, t.timestamp.nanos) == (3, 250) for t in transforms)
    assert [(t.parent_frame_id, t.child_frame_id) for t in transforms] == \
        [(j.parent, j.child) for j in description.joints]
    chord = next(t for t in transforms if t.child_frame_id == 'link_chord')
    assert 2 * math.atan2(chord.rotation.z, chord.rotation.w) == pytest.approx(-0.02, abs=1e-15)
    bend = next(t for t in transforms if t.child_frame_id == 'link_segment_2')
    assert 2 * math.atan2(bend.rotation.z, bend.rotation.w) == pytest.approx(-0.02 * 0.5625, abs=1e-15)


@pytest.mark.parametrize(('host', 'loopback'), [
    ('127.0.0.1', True), ('127.0.0.2', True), ('::1', True), ('localhost', True),
    ('0.0.0.0', False), ('::', False), ('192.168.1.10', False), ('no-such-host.invalid', False),
], ids=['v4', 'v4-other', 'v6', 'name', 'any-v4', 'any-v6', 'lan', 'unresolvable'])
def test_only_loopback_addresses_count_as_this_machine(host, loopback):
    assert is_loopback(host) is loopback


def test_malformed_frames_pass_once_then_are_counted_until_a_quiet_period():
    frames = _MalformedFrames()

    def record(message):
        return logging.LogRecord('foxglove.websocket.connected_client', logging.ERROR, __file__, 1,
                                 message, None, None)

    bad = 'Invalid message from 127.0.0.1:5000: expected value at line 1 column 1'
    assert frames.filter(record('Registered client 127.0.0.1:5000'))  # others are not touched
    assert [frames.filter(record(bad)) for _ in range(5)] == [True, False, False, False, False]
    assert frames.take() == 4
    assert not frames.filter(record(bad))   # still going on: counted, not shown
    assert frames.take() == 1
    assert frames.take() == 0               # a quiet period ...
    assert frames.filter(record(bad))       # ... and the next one is shown again
    assert frames.filter(record('Registered client 127.0.0.1:5001'))
