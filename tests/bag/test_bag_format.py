"""Layer 1: the bags we write are rosbag2's MCAP, readable by the mcap library and mcap-ros2-support."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rcl_interfaces.msg import ParameterEvent  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_ros_common.interface import stamp_from_nanoseconds, state_message  # noqa: E402
from flm_tools import bag  # noqa: E402

SEPARATOR = '=' * 80
RELIABLE_OFFER = {
    'history': 'unknown', 'depth': 0, 'reliability': 'reliable', 'durability': 'volatile',
    'deadline': {'sec': 9223372036, 'nsec': 854775807},
    'lifespan': {'sec': 9223372036, 'nsec': 854775807},
    'liveliness': 'automatic',
    'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
    'avoid_ros_namespace_conventions': False,
}
#: yaml-cpp's dump of RELIABLE_OFFER in a list, as rosbag2 (Jazzy) stores it in channel metadata.
RELIABLE_OFFER_YAML = """- history: unknown
  depth: 0
  reliability: reliable
  durability: volatile
  deadline:
    sec: 9223372036
    nsec: 854775807
  lifespan:
    sec: 9223372036
    nsec: 854775807
  liveliness: automatic
  liveliness_lease_duration:
    sec: 9223372036
    nsec: 854775807
  avoid_ros_namespace_conventions: false"""


def msg_file(package: str, name: str) -> str:
    return (Path(sys.prefix) / 'share' / package / 'msg' / f'{name}.msg').read_text()


def sample_messages():
    """(topic, type, message) covering every type the recorder writes."""
    states = [state_message(stamp_from_nanoseconds(k * 1_000_000), [0.1 * k, -0.01 * k, 1.5, -2.5])
              for k in range(5)]
    event = ParameterEvent(node='/ismc_node')
    event.new_parameters = [Parameter('switching_gain', value=5.0).to_parameter_msg(),
                            Parameter('law', value='model').to_parameter_msg(),
                            Parameter('initial_state', value=[0.1, 0.0, 0.0, 0.0]).to_parameter_msg(),
                            Parameter('anti_windup', value=True).to_parameter_msg()]
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name='plant_node: plant', message='x',
                              hardware_id='flm_sim',
                              values=[KeyValue(key='watchdog_trips', value='3')])
    out = [('/flm/joint_states', 'sensor_msgs/msg/JointState', m) for m in states]
    out.append(('/flm/node_parameters', 'rcl_interfaces/msg/ParameterEvent', event))
    out.append(('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray',
                DiagnosticArray(status=[status])))
    out.append(('/clock', 'rosgraph_msgs/msg/Clock', Clock(clock=stamp_from_nanoseconds(123))))
    return out


@pytest.fixture
def written(tmp_path):
    path = tmp_path / 'round_trip.mcap'
    messages = sample_messages()
    # Serialized once: rclpy leaves CDR padding uninitialised for some types (DiagnosticArray), so
    # two serializations of one message may differ in bytes that carry nothing.
    data = [serialize_message(m) for _, _, m in messages]
    with bag.BagWriter(path) as writer:
        channels = {}
        for topic, type_name, _ in messages:
            if topic not in channels:
                channels[topic] = writer.add_topic(topic, type_name, [RELIABLE_OFFER])
        for i, ((topic, _, _), raw) in enumerate(zip(messages, data)):
            writer.write(channels[topic], 1_000 + 10 * i, 900 + 10 * i, raw, sequence=i + 1)
    return path, messages, data


def test_definition_is_the_msg_text_then_each_dependency():
    expected = (msg_file('sensor_msgs', 'JointState')
                + f'\n{SEPARATOR}\nMSG: std_msgs/Header\n' + msg_file('std_msgs', 'Header')
                + f'\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n'
                + msg_file('builtin_interfaces', 'Time'))
    assert bag.message_definition('sensor_msgs/msg/JointState') == expected
    # A dependency used twice is written once; relative names take the package of their file.
    text = bag.message_definition('rcl_interfaces/msg/ParameterEvent')
    headers = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert headers == ['MSG: builtin_interfaces/Time', 'MSG: rcl_interfaces/Parameter',
                       'MSG: rcl_interfaces/ParameterValue']
    assert text.startswith(msg_file('rcl_interfaces', 'ParameterEvent'))


def test_unknown_type_has_no_definition():
    with pytest.raises(FileNotFoundError):
        bag.message_definition('no_such_pkg/msg/Nothing')
    with pytest.raises(ValueError):
        bag.message_definition('JointState')


def test_qos_profiles_yaml_is_rosbag2_layout():
    assert bag.qos_profiles_yaml([RELIABLE_OFFER]) == RELIABLE_OFFER_YAML
    assert bag.qos_profiles_yaml([]) == '[]'
    assert bag.parse_qos_profiles(RELIABLE_OFFER_YAML) == [RELIABLE_OFFER]
    assert bag.parse_qos_profiles('') == []
    assert bag.parse_qos_profiles(': not yaml :\n  -') == []


def test_qos_profile_dict_from_rclpy_profile():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    profile = QoSProfile(depth=7, reliability=ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    described = bag.qos_profile_dict(profile)
    assert described['history'] == 'keep_last' and described['depth'] == 7
    assert described['reliability'] == 'best_effort'
    assert described['durability'] == 'transient_local'
    assert described['liveliness'] == 'system_default'
    assert described['deadline'] == {'sec': 0, 'nsec': 0}


def test_round_trip_with_the_mcap_library(written):
    path, messages, data = written
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(messages)
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {'sensor_msgs/msg/JointState', 'rcl_interfaces/msg/ParameterEvent',
                                'diagnostic_msgs/msg/DiagnosticArray', 'rosgraph_msgs/msg/Clock'}
        for name, schema in schemas.items():
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == bag.message_definition(name)
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert channel.metadata['offered_qos_profiles'] == RELIABLE_OFFER_YAML
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
        decoded = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(decoded) == len(messages)
    for i, ((topic, type_name, original), (schema, channel, record, value)) in enumerate(
            zip(messages, decoded)):
        assert (channel.topic, schema.name) == (topic, type_name)
        assert (record.log_time, record.publish_time, record.sequence) == (1_000 + 10 * i,
                                                                           900 + 10 * i, i + 1)
        assert deserialize_message(record.data, type(original)) == original
        if type_name == 'sensor_msgs/msg/JointState':
            np.testing.assert_array_equal(value.position, original.position)
            np.testing.assert_array_equal(value.velocity, original.velocity)
            assert value.header.stamp.nanosec == original.header.stamp.nanosec
            assert list(value.name) == ['hub', 'link']
        elif type_name == 'rcl_interfaces/msg/ParameterEvent':
            assert value.node == '/ismc_node'
            assert [p.name for p in value.new_parameters] == [
                'switching_gain', 'law', 'initial_state', 'anti_windup']
            assert value.new_parameters[0].value.double_value == 5.0
            assert list(value.new_parameters[2].value.double_array_value) == [0.1, 0.0, 0.0, 0.0]
        elif type_name == 'diagnostic_msgs/msg/DiagnosticArray':
            assert value.status[0].values[0].key == 'watchdog_trips'
            assert value.status[0].level == ord(DiagnosticStatus.WARN)
        else:
            assert value.clock.nanosec == 123


def test_indexes_serve_seeking_reads_and_crcs_check_out(written):
    path, messages, data = written
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        chosen = list(reader.iter_messages(topics=['/flm/joint_states'], starting_at=1_020,
                                           ending_before=1_040))
    assert [m.log_time for _, _, m in chosen] == [1_020, 1_030]
    with open(path, 'rb') as stream:
        records = list(StreamReader(stream, validate_crcs=True).records)
    assert sum(type(r).__name__ == 'Message' for r in records) == len(messages)


def test_rosbag2_metadata_record(written):
    path, messages, data = written
    with open(path, 'rb') as stream:
        metadata = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
    info = yaml.safe_load(metadata['rosbag2']['serialized_metadata'])
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['message_count'] == len(messages)
    assert info['starting_time'] == {'nanoseconds_since_epoch': 1_000}
    assert info['duration'] == {'nanoseconds': 10 * (len(messages) - 1)}
    counts = {t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']}
    assert counts == {'/flm/joint_states': 5, '/flm/node_parameters': 1, '/diagnostics': 1, '/clock': 1}
    first = info['topics_with_message_count'][0]['topic_metadata']
    assert first['offered_qos_profiles'] == [RELIABLE_OFFER]
    assert first['serialization_format'] == 'cdr'
    assert info['files'][0]['path'] == path.name


def test_our_reader_reads_what_we_wrote(written):
    path, messages, data = written
    contents = bag.read_bag(path)
    assert contents.complete and contents.warning is None
    assert contents.profile == 'ros2'
    assert [m.channel.topic for m in contents.messages] == [t for t, _, _ in messages]
    assert [m.sequence for m in contents.messages] == list(range(1, len(messages) + 1))
    assert [m.data for m in contents.messages] == data
    for message, (_, _, original) in zip(contents.messages, messages):
        assert deserialize_message(message.data, type(original)) == original
    decoded = bag.decode(contents.messages[0])
    assert list(decoded.position) == [0.0, 0.0]
    channel = contents.messages[0].channel
    assert channel.offered_qos_profiles == [RELIABLE_OFFER]
    assert channel.is_ros2 and channel.type_name == 'sensor_msgs/msg/JointState'


def test_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / 'exists.mcap'
    path.write_bytes(b'precious')
    with pytest.raises(bag.BagError, match='already exists'):
        bag.BagWriter(path)
    assert path.read_bytes() == b'precious'


def test_unwritable_location_is_a_one_line_error(tmp_path):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    with pytest.raises(bag.BagError, match='cannot create'):
        bag.BagWriter(blocker / 'sub' / 'x.mcap')


def test_flushed_chunks_survive_a_writer_that_never_closes(tmp_path):
    """What a SIGKILL leaves: the file as it is after the last flush, without summary or footer."""
    path = tmp_path / 'killed.mcap'
    writer = bag.BagWriter(path, chunk_size=1 << 30)
    channel = writer.add_topic('/flm/joint_states', 'sensor_msgs/msg/JointState')
    for k, msg in enumerate(_states(30)):
        writer.write(channel, k, k, serialize_message(msg))
        if k in (9, 19):
            writer.flush()
    snapshot = path.read_bytes()  # messages 20..29 are still in the open chunk
    writer.close()
    killed = tmp_path / 'snapshot.mcap'
    killed.write_bytes(snapshot)
    contents = bag.read_bag(killed)
    assert not contents.complete
    assert [m.log_time for m in contents.messages] == list(range(20))
    assert 'truncated' in contents.warning and 'recovered 20 messages in 2 whole chunks' in contents.warning
    assert contents.chunks == 2


def test_chunks_close_at_chunk_size(tmp_path):
    path = tmp_path / 'chunks.mcap'
    with bag.BagWriter(path, chunk_size=2000) as writer:
        channel = writer.add_topic('/flm/joint_states', 'sensor_msgs/msg/JointState')
        for k, msg in enumerate(_states(100)):
            writer.write(channel, k, k, serialize_message(msg))
            assert writer.unflushed_messages * 130 < 2000 + 130
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert len(summary.chunk_indexes) == writer.chunks_flushed > 5
    # The first chunk also holds the schema (the JointState definition, 2 kB) and the channel.
    assert all(c.uncompressed_size < 2000 + 200 for c in summary.chunk_indexes[1:])


@pytest.mark.parametrize('compression', ['zstd', 'lz4', 'none'])
def test_compressions_read_back(tmp_path, compression):
    path = tmp_path / f'{compression}.mcap'
    with bag.BagWriter(path, compression=compression, chunk_size=3000) as writer:
        channel = writer.add_topic('/flm/joint_states', 'sensor_msgs/msg/JointState')
        for k, msg in enumerate(_states(50)):
            writer.write(channel, k, k, serialize_message(msg))
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {'' if compression == 'none' else compression}
    assert [bag.joint_state_from_cdr(m.data)[2][0] for m in bag.read_bag(path).messages] == \
        [float(k) for k in range(50)]


def test_log_time_order_reorders_within_the_window(tmp_path):
    path = tmp_path / 'order.mcap'
    order = [5, 1, 3, 2, 4, 0, 9, 7, 8, 6]
    with bag.BagWriter(path) as writer:
        channel = writer.add_topic('/flm/joint_states', 'sensor_msgs/msg/JointState')
        for k in order:
            writer.write(channel, k * 1000, 0, serialize_message(_states(1)[0]))
    reader = bag.BagReader(path)
    assert [m.log_time for m in reader.messages(log_time_order=True, window_ns=10_000)] == \
        [k * 1000 for k in range(10)]
    assert [m.log_time for m in bag.BagReader(path).messages()] == [k * 1000 for k in order]


#: Characters a ROS string carries (no NUL, which C strings end at; no lone surrogates).
_TEXT = st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00')
joint_states_strategy = st.builds(
    lambda sec, nanosec, frame, names, position, velocity, effort: _joint_state(
        sec, nanosec, frame, names, position, velocity, effort),
    st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 999_999_999),
    st.text(_TEXT, max_size=9), st.lists(st.text(_TEXT, max_size=7), max_size=4),
    *[st.lists(st.floats(allow_nan=False), max_size=5) for _ in range(3)])


def _joint_state(sec, nanosec, frame, names, position, velocity, effort):
    msg = JointState(name=names, position=position, velocity=velocity, effort=effort)
    msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id = sec, nanosec, frame
    return msg


@settings(max_examples=300, deadline=None)
@given(joint_states_strategy)
def test_fast_joint_state_decoder_agrees_with_rclpy(msg):
    data = serialize_message(msg)
    stamp, names, position, velocity, effort = bag.joint_state_from_cdr(data)
    assert stamp == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    assert names == list(msg.name)
    assert (list(position), list(velocity), list(effort)) == (
        list(msg.position), list(msg.velocity), list(msg.effort))
    assert bag.stamp_from_cdr(data) == stamp


def test_fast_decoder_refuses_short_or_foreign_bytes():
    data = serialize_message(_states(1)[0])
    assert bag.joint_state_from_cdr(b'\x00\x00' + data[2:]) is None  # big endian: not ours
    assert bag.stamp_from_cdr(b'\x00\x01\x00') is None
    # The last 4 bytes are padding; every shorter cut loses data.
    for cut in (len(data) - 5, len(data) - 9, 30, 13, 5):
        with pytest.raises(ValueError):
            bag.joint_state_from_cdr(data[:cut])


def test_decode_errors_are_bag_errors(tmp_path):
    channel = bag.Channel(1, '/flm/joint_states', 'cdr', {}, 1, 'sensor_msgs/msg/JointState',
                          'ros2msg', bag.message_definition('sensor_msgs/msg/JointState').encode())
    message = bag.BagMessage(channel, 0, 0, 0, b'\x00\x01\x00\x00\xff\xff\xff')
    with pytest.raises(bag.BagError, match='does not decode'):
        bag.decode(message)
    json_channel = bag.Channel(2, '/x', 'json', {}, 0, '', '', b'')
    with pytest.raises(bag.BagError, match='cannot decode'):
        bag.decode(bag.BagMessage(json_channel, 0, 0, 0, b'{}'))


def test_many_messages_read_fast_enough_to_matter(tmp_path):
    """Not a timing assertion: the counts of a 30 s, 8-topic recording survive a round trip."""
    path = tmp_path / 'big.mcap'
    data = serialize_message(_states(1)[0])
    with bag.BagWriter(path) as writer:
        channels = [writer.add_topic(f'/flm/t{i}', 'sensor_msgs/msg/JointState') for i in range(8)]
        for k in range(30_000):
            for channel in channels:
                writer.write(channel, k * 1_000_000, k, data)
            if k % 1000 == 999:
                writer.flush()
    contents = bag.read_bag(path)
    assert len(contents.messages) == 240_000 and contents.chunks == 30
    assert os.path.getsize(path) < 240_000 * len(data) / 5  # zstd at work


def _states(count):
    return [state_message(stamp_from_nanoseconds(k * 1_000_000), [float(k), 0.0, math.pi, -1.0])
            for k in range(count)]


def test_decoders_of_two_bags_with_the_same_schema_ids_do_not_mix(tmp_path):
    """Schema id 1 is JointState in one bag and Clock in the other: each decodes as its own."""
    from rosgraph_msgs.msg import Clock

    first, second = tmp_path / 'states.mcap', tmp_path / 'clock.mcap'
    with bag.BagWriter(first) as writer:
        writer.write_message('/flm/joint_states', JointState(name=['hub'], position=[1.5]), 1)
    clock = Clock()
    clock.clock.nanosec = 77
    with bag.BagWriter(second) as writer:
        writer.write_message('/clock', clock, 1)
    (state,) = bag.read_bag(first).messages
    (tick,) = bag.read_bag(second).messages
    assert state.channel.schema_id == tick.channel.schema_id == 1
    assert list(bag.decode(state).position) == [1.5]
    assert bag.decode(tick).clock.nanosec == 77


def test_writer_tracks_the_log_time_span_in_any_order(tmp_path):
    writer = bag.BagWriter(tmp_path / 'span.mcap')
    assert (writer.first_log_time, writer.last_log_time) == (None, None)
    channel = writer.add_topic('/clock', 'rosgraph_msgs/msg/Clock')
    for log_time in (50, 70, 20, 90, 60):
        writer.write(channel, log_time, log_time, b'\x00\x01\x00\x00' + bytes(8))
    assert (writer.first_log_time, writer.last_log_time) == (20, 90)
    assert writer.message_count == 5 and writer.unflushed_messages == 5
    with pytest.raises(ValueError, match='not registered'):
        writer.write(channel + 1, 1, 1, b'')
    writer.close()
    info = yaml.safe_load(dict(bag.read_bag(tmp_path / 'span.mcap').metadata)['rosbag2'][
        'serialized_metadata'])
    assert info['starting_time'] == {'nanoseconds_since_epoch': 20}
    assert info['duration'] == {'nanoseconds': 70} and info['message_count'] == 5
