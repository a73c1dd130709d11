"""Layer 2: the Recorder node in a private context, fed by publishers in the same process over DDS."""

from __future__ import annotations

from datetime import datetime

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

import bagkit  # noqa: E402
from rcl_interfaces.msg import ParameterEvent  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import UInt8MultiArray  # noqa: E402

from flm_core.errors import BagError  # noqa: E402
from flm_ros_common.interface import DATA_QOS_DEPTH, stamp_from_nanoseconds, state_message  # noqa: E402
from flm_ros_common.qos import topic_qos  # noqa: E402
from flm_ros_common.sample_tap import TapBatch  # noqa: E402
from flm_tools.bag import decode, joint_state_from_cdr, read_bag, stamp_from_cdr  # noqa: E402
from flm_tools.recorder import (  # noqa: E402
    Recorder,
    RecorderConfigError,
    default_bag_path,
    split_path,
)

DATA_QOS = QoSProfile(depth=DATA_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def make_recorder(ros, path, **settings):
    settings.setdefault('chunk_interval', 0.2)
    settings.setdefault('discovery_period', 0.1)
    return ros.add(Recorder(bag=str(path), context=ros.context, **settings))


def wait_matched(ros, *publishers, count=1):
    ros.spin_until(lambda: all(p.get_subscription_count() >= count for p in publishers), 20,
                   'the recorder did not subscribe')


def numbers(contents, topic):
    return [joint_state_from_cdr(m.data)[2][0] for m in contents.messages if m.topic == topic]


def test_records_published_messages_and_the_latched_configuration(ros_context, tmp_path):
    ros = ros_context
    source = ros.node('source')
    # Published before the recorder exists: only transient local durability brings it in.
    configuration = source.create_publisher(ParameterEvent, 'flm/node_parameters', LATCHED)
    configuration.publish(bagkit.snapshot('/plant_node', {'rate': 1000.0,
                                                          'disturbance.enabled': True}))
    path = tmp_path / 'run.mcap'
    recorder = make_recorder(ros, path)
    states = source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    reference = source.create_publisher(JointState, 'flm/reference', DATA_QOS)
    wait_matched(ros, states, reference, configuration)
    published = bagkit.joint_states(300, skip={50, 51, 52})
    duplicate = bagkit.joint_states(1, start=100)[0]
    duplicate.position = [100.0, 1.0]
    for msg in published:
        states.publish(msg)
        reference.publish(msg)
        if msg.position[0] == 100.0:
            states.publish(duplicate)
        if msg.position[0] == 200.0:
            # a re-send, as a lockstep plant's and the answers to it: the same bytes again
            states.publish(msg)
            reference.publish(msg)
    # Counted per topic: the recorder also records /rosout, /diagnostics and /parameter_events
    # (its own log lines and reports among them, as many as discovery timing gives), so a total
    # could be reached before the last state arrived; that closed the bag early now and then.
    expected = {'/flm/joint_states': len(published) + 1,  # + the duplicate, not the re-send
                '/flm/reference': len(published),
                '/flm/node_parameters': 2}  # the source's configuration and the recorder's own
    ros.spin_until(lambda: all(recorder.topics_recorded(t) >= n for t, n in expected.items())
                   and recorder.stats.resent == 2, 30,
                   lambda: f'recorded {({t: recorder.topics_recorded(t) for t in expected})} of '
                           f'{expected}, {recorder.stats.resent} of 2 re-sends')
    status = recorder.diagnostic_status()
    recorder.close()

    contents = read_bag(path)
    assert contents.complete
    state_numbers = numbers(contents, '/flm/joint_states')
    expected_numbers = [m.position[0] for m in published]
    expected_numbers.insert(expected_numbers.index(100.0) + 1, 100.0)
    assert state_numbers == expected_numbers
    assert numbers(contents, '/flm/reference') == [m.position[0] for m in published]
    events = {e.node: e for e in (decode(m) for m in contents.messages
                                  if m.topic == '/flm/node_parameters')}
    assert set(events) == {'/plant_node', '/recorder'}  # the recorder's own configuration too
    assert {p.name for p in events['/plant_node'].new_parameters} == {'rate', 'disturbance.enabled'}
    recorder_values = {p.name: p.value for p in events['/recorder'].new_parameters}
    assert recorder_values['bag'].string_value == str(path)
    assert recorder_values['chunk_interval'].double_value == 0.2
    channels = {c.topic: c for c in contents.channels.values()}
    offers = channels['/flm/node_parameters'].offered_qos_profiles
    assert len(offers) == 2  # the source's and the recorder's own publisher
    assert {(o['reliability'], o['durability']) for o in offers} == {('reliable', 'transient_local')}
    (offer,) = channels['/flm/joint_states'].offered_qos_profiles
    assert (offer['reliability'], offer['durability']) == ('reliable', 'volatile')
    # The type hash is the one the graph reports for the publisher, as rosbag2 records it.
    graph_hash = str(source.get_publishers_info_by_topic('/flm/joint_states')[0].topic_type_hash)
    assert graph_hash.startswith('RIHS01_')
    assert channels['/flm/joint_states'].metadata['topic_type_hash'] == graph_hash
    for topic in ('/flm/joint_states', '/flm/reference'):
        messages = [m for m in contents.messages if m.topic == topic]
        assert all(m.publish_time <= m.log_time for m in messages)
        assert [m.publish_time for m in messages] == sorted(m.publish_time for m in messages)
        # the DDS publication sequence numbers, all but the re-send's (the one after sample 200)
        sequences = [m.sequence for m in messages]
        (resent_after,) = [m.sequence for m in messages if joint_state_from_cdr(m.data)[2][0] == 200.0]
        assert sequences == sorted(sequences)
        assert set(range(1, sequences[-1] + 1)) - set(sequences) == {resent_after + 1}
    assert (recorder.stats.stamp_gaps, recorder.stats.duplicate_stamps, recorder.stats.resent) == (3, 1, 2)
    values = {kv.key: kv.value for kv in status.values}
    assert (values['stamp_gaps'], values['duplicate_stamps'], values['resent']) == ('3', '1', '2')
    # the duplicate is a message of its topic, not a sample (the missing three are neither); the
    # re-sends are neither: counted, not written
    assert (values['messages /flm/joint_states'], values['samples /flm/joint_states']) == ('298', '297')
    assert (values['messages /flm/reference'], values['samples /flm/reference']) == ('297', '297')
    assert values['resent /flm/joint_states'] == values['resent /flm/reference'] == '1'
    assert numbers(contents, '/flm/reference').count(200.0) == 1
    assert status.level == status.WARN
    summary = dict(contents.metadata)['flm_recorder_summary']
    assert (summary['stamp_gaps'], summary['lost_events']) == ('3', '0')
    assert int(summary['messages']) == recorder.stats.messages


def test_diagnostics_of_the_recorder_land_in_its_bag(ros_context, tmp_path):
    ros = ros_context
    path = tmp_path / 'diag.mcap'
    recorder = make_recorder(ros, path)
    ros.spin_until(lambda: recorder.topics_recorded('/diagnostics') >= 1, 20)
    recorder.close()
    reports = [decode(m) for m in read_bag(path).messages if m.topic == '/diagnostics']
    assert reports and reports[0].status[0].name == 'recorder: bag'
    assert {kv.key for kv in reports[0].status[0].values} >= {'messages', 'lost_events',
                                                              'stamp_gaps', 'file'}


def test_topics_parameter_narrows_the_recording(ros_context, tmp_path):
    ros = ros_context
    source = ros.node('source')
    path = tmp_path / 'narrow.mcap'
    recorder = make_recorder(ros, path, topics=['flm/joint_states'])
    states = source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    other = source.create_publisher(JointState, 'flm/reference', DATA_QOS)
    wait_matched(ros, states)
    ros.spin_for(0.5)  # discovery would have found flm/reference by now
    assert other.get_subscription_count() == 0
    for msg in bagkit.joint_states(20):
        states.publish(msg)
        other.publish(msg)
    ros.spin_until(lambda: recorder.stats.messages >= 20, 20)
    recorder.close()
    topics = {m.topic for m in read_bag(path).messages}
    assert '/flm/joint_states' in topics and '/flm/reference' not in topics


def test_split_by_size_gives_self_contained_files(ros_context, tmp_path):
    ros = ros_context
    source = ros.node('source')
    configuration = source.create_publisher(ParameterEvent, 'flm/node_parameters', LATCHED)
    configuration.publish(bagkit.snapshot('/ismc_node', {'switching_gain': 5.0, 'lambda': 2.0}))
    path = tmp_path / 'split.mcap'
    recorder = make_recorder(ros, path, max_size=12_000, chunk_size=4_000)
    states = source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    wait_matched(ros, states, configuration)
    ros.spin_until(lambda: recorder.stats.messages >= 1, 20)  # the configuration
    published = bagkit.joint_states(600)
    for msg in published:
        states.publish(msg)
    ros.spin_until(lambda: recorder.stats.messages >= 601, 30)
    recorder.close()
    assert not path.exists()
    files = recorder.bag_paths
    assert files[0] == split_path(path, 0) and len(files) >= 3
    recorded = []
    for file in files:
        contents = read_bag(file)
        assert contents.complete
        assert any(m.topic == '/flm/node_parameters' for m in contents.messages), file
        recorded += numbers(contents, '/flm/joint_states')
    assert recorded == [m.position[0] for m in published]


def test_log_time_is_sim_time_under_use_sim_time(ros_context, tmp_path):
    ros = ros_context
    source = ros.node('source')
    clock = source.create_publisher(Clock, '/clock', 10)
    path = tmp_path / 'sim.mcap'
    recorder = make_recorder(ros, path, parameter_overrides=[Parameter('use_sim_time', value=True)])
    states = source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    wait_matched(ros, states)
    for seconds in (5, 6):
        # the recorder's sim-time clock and, once discovered, its recording of /clock
        ros.spin_until(lambda: clock.get_subscription_count() >= 2, 20)
        clock.publish(Clock(clock=stamp_from_nanoseconds(seconds * 10 ** 9)))
        ros.spin_until(lambda s=seconds: recorder.get_clock().now().nanoseconds == s * 10 ** 9, 20)
        states.publish(bagkit.joint_states(1, start=seconds)[0])
        ros.spin_until(lambda s=seconds: recorder.topics_recorded('/flm/joint_states') >= s - 4, 20)
    # /clock goes out again with a re-sent sample: the copy is not written either
    ros.spin_until(lambda: recorder.topics_recorded('/clock') == 2, 20)
    clock.publish(Clock(clock=stamp_from_nanoseconds(6 * 10 ** 9)))
    ros.spin_until(lambda: recorder.stats.resent == 1, 20,
                   lambda: f'{recorder.stats.resent} re-sends, {recorder.topics_recorded("/clock")} clocks')
    recorder.close()
    contents = read_bag(path)
    log_times = [m.log_time for m in contents.messages if m.topic == '/flm/joint_states']
    assert log_times == [5 * 10 ** 9, 6 * 10 ** 9]
    assert [stamp_from_cdr(m.data) for m in contents.messages if m.topic == '/clock'] == log_times


def test_existing_bag_is_never_overwritten(ros_context, tmp_path):
    path = tmp_path / 'exists.mcap'
    path.write_bytes(b'keep me')
    with pytest.raises(BagError, match='already exists'):
        Recorder(bag=str(path), context=ros_context.context)
    assert path.read_bytes() == b'keep me'


def test_bad_parameters_are_refused(ros_context, tmp_path):
    with pytest.raises(RecorderConfigError, match='compression'):
        Recorder(bag=str(tmp_path / 'x.mcap'), compression='gzip', context=ros_context.context)
    with pytest.raises(RecorderConfigError, match='invalid topic name'):
        Recorder(bag=str(tmp_path / 'x.mcap'), topics=['bad name'], context=ros_context.context)
    assert not (tmp_path / 'x.mcap').exists()


def test_default_bag_names_never_collide(tmp_path):
    now = datetime(2025, 1, 2, 3, 4, 5)
    first = default_bag_path(tmp_path, now)
    assert first == tmp_path / 'flm_20250102-030405.mcap'
    first.write_bytes(b'')
    second = default_bag_path(tmp_path, now)
    assert second == tmp_path / 'flm_20250102-030405_1.mcap'


def test_default_bag_goes_to_bags_and_suffix_is_added(ros_context, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    recorder = Recorder(context=ros_context.context)
    try:
        assert (tmp_path / recorder.bag_path).parent == tmp_path / 'bags'
        assert recorder.bag_path.name.startswith('flm_')
    finally:
        recorder.destroy_node()
    recorder = Recorder(bag='named', context=ros_context.context)
    try:
        assert recorder.bag_path.name == 'named.mcap'
    finally:
        recorder.destroy_node()
    assert read_bag(tmp_path / 'named.mcap').complete


def test_serialized_bytes_are_recorded_unchanged(ros_context, tmp_path):
    ros = ros_context
    source = ros.node('source')
    path = tmp_path / 'bytes.mcap'
    recorder = make_recorder(ros, path)
    states = source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    wait_matched(ros, states)
    msg = bagkit.joint_states(1)[0]
    msg.name = ['hub', 'link']
    msg.header.frame_id = 'base'
    states.publish(msg)
    ros.spin_until(lambda: recorder.stats.messages >= 1, 20)
    recorder.close()
    (recorded,) = [m for m in read_bag(path).messages if m.topic == '/flm/joint_states']
    # The wire bytes, decoded by rclpy, are what was sent (serialize_message pads differently).
    assert deserialize_message(recorded.data, JointState) == msg
    assert recorded.channel.schema_name == 'sensor_msgs/msg/JointState'
    assert recorded.channel.schema_encoding == 'ros2msg'


def _recording_states(ros, path, **settings):
    """A recorder on ``path`` and a matched flm/joint_states publisher."""
    recorder = make_recorder(ros, path, **settings)
    states = ros.node('source').create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    wait_matched(ros, states)
    return recorder, states


def test_the_bag_draws_the_rig_for_the_3d_view(ros_context, tmp_path):
    """flm/rig_markers: every URDF visual, posed by the samples that open each 1/scene_rate of sim
    time, decoded by Foxglove's own reader and checked against yourdfpy's kinematics."""
    yourdfpy = pytest.importorskip('yourdfpy')
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from flm_tools.live_scene import description_path

    ros = ros_context
    path = tmp_path / 'scene.mcap'
    recorder, states = _recording_states(ros, path, scene_rate=50.0)
    # 1 kHz, the hub turning and the link bending more and more
    positions = {k: (0.01 * k, 0.004 * k) for k in range(100)}
    for k, (theta, alpha) in positions.items():
        states.publish(state_message(stamp_from_nanoseconds(k * bagkit.PERIOD_NS),
                                            [theta, alpha, 0.0, 0.0]))
        if k == 40:  # a lockstep re-send of a drawn sample: neither written nor drawn again
            states.publish(state_message(stamp_from_nanoseconds(k * bagkit.PERIOD_NS),
                                                [theta, alpha, 0.0, 0.0]))
        if k == 60:  # the same stamp with other content (not a copy): written, drawn once
            states.publish(state_message(stamp_from_nanoseconds(k * bagkit.PERIOD_NS),
                                                [theta, -alpha, 0.0, 0.0]))
    ros.spin_until(lambda: recorder.topics_recorded('/flm/joint_states') >= 101
                   and recorder.stats.resent == 1, 30,
                   lambda: f'recorded {recorder.topics_recorded("/flm/joint_states")} of 101 states, '
                           f'{recorder.stats.resent} of 1 re-send')
    recorder.close()

    log_times = {}  # of each stamp's first joint state (a second one is not drawn again)
    written = []
    for m in read_bag(path).messages:
        if m.topic == '/flm/joint_states':
            written.append(stamp_from_cdr(m.data))
            log_times.setdefault(written[-1], m.log_time)
    assert written == sorted([k * bagkit.PERIOD_NS for k in positions] + [60 * bagkit.PERIOD_NS])
    with open(path, 'rb') as stream:
        drawings = [(message.log_time, decoded) for _, _, message, decoded in
                    make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                        topics=['/flm/rig_markers'])]
    stamps = [d.markers[0].header.stamp.sec * 10**9 + d.markers[0].header.stamp.nanosec for _, d in drawings]
    assert stamps == [0, 20_000_000, 40_000_000, 60_000_000, 80_000_000]
    assert [log_time for log_time, _ in drawings] == [log_times[s] for s in stamps]
    robot = yourdfpy.URDF.load(str(description_path()), load_meshes=False, build_collision_scene_graph=False)
    visuals = [(name, visual) for name, link in robot.link_map.items() for visual in link.visuals]
    for stamp, (_, drawing) in zip(stamps, drawings):
        theta, alpha = positions[stamp // bagkit.PERIOD_NS]
        robot.update_cfg({'hub': theta, 'link': alpha})
        assert len(drawing.markers) == len(visuals)
        assert {m.header.frame_id for m in drawing.markers} == {'base_link'}
        for marker in drawing.markers:
            expected = [robot.get_transform(name, 'base_link') @ (visual.origin if visual.origin is not None
                                                                  else np.eye(4))
                        for name, visual in visuals if name == marker.ns]
            position = [marker.pose.position.x, marker.pose.position.y, marker.pose.position.z]
            q = marker.pose.orientation
            rotation = _rotation(q.x, q.y, q.z, q.w)
            assert any(np.allclose(position, pose[:3, 3], atol=1e-12)
                       and np.allclose(rotation, pose[:3, :3], atol=1e-12) for pose in expected), (
                marker.ns, stamp, position, rotation, expected)
    # The link is drawn bent: its tip segment turns alpha further than the hub, each time.
    tip = [m for m in drawings[-1][1].markers if m.ns == 'link_segment_4'][0]
    root = [m for m in drawings[-1][1].markers if m.ns == 'link_segment_1'][0]
    assert tip.pose.orientation != root.pose.orientation


def _rotation(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_a_beam_run_is_drawn_from_the_newest_modal_coordinates(ros_context, tmp_path):
    """flm/rig_markers of a beam run: the link's segments on the deflected shape of the newest
    flm/live/link_shape at or before each drawing (recorded too), even when it comes after the
    joint state it belongs to; the chord and hub from the joint state as for the lumped link."""
    from flm_ros_common.interface import TOPICS, named_values_message
    from flm_ros_common.live import LIVE_QOS
    from flm_tools.live_scene import RobotDescription, description_path

    ros = ros_context
    path = tmp_path / 'beam.mcap'
    recorder, states = _recording_states(ros, path, scene_rate=50.0)
    shapes = ros.node('plant').create_publisher(JointState, TOPICS['link_shape'], LIVE_QOS)
    wait_matched(ros, shapes)
    # and on the recorder's side: a best-effort sample sent before it matched the writer is lost
    ros.spin_until(lambda: recorder._entries['/flm/live/link_shape'].matches >= 1, 20, 'no match')
    # mode 2 growing (an S-shaped link), the shape at 25 a second, after its sample's state
    q_of = {k: [0.0, 0.0002 * k] for k in range(0, 100, 40)}
    for k in range(100):
        theta = 0.01 * k
        alpha = 0.0002 * (k - k % 40)
        states.publish(state_message(stamp_from_nanoseconds(k * bagkit.PERIOD_NS), [theta, alpha, 0.0, 0.0]))
        if k in q_of:
            ros.spin_for(0.05)  # the state first: the drawing waits for the shape of its stamp
            msg = named_values_message(stamp_from_nanoseconds(k * bagkit.PERIOD_NS), ['q_1', 'q_2'], q_of[k])
            msg.velocity = [0.0, 0.2]
            shapes.publish(msg)
            ros.spin_for(0.05)
    ros.spin_until(lambda: recorder.topics_recorded('/flm/joint_states') >= 100
                   and recorder.topics_recorded('/flm/live/link_shape') >= 3, 30,
                   lambda: f'recorded {recorder.topics_recorded("/flm/joint_states")} of 100 states, '
                           f'{recorder.topics_recorded("/flm/live/link_shape")} of 3 shapes')
    recorder.close()

    contents = read_bag(path)
    recorded = [decode(m) for m in contents.messages if m.topic == '/flm/live/link_shape']
    assert [list(m.position) for m in recorded] == list(q_of.values())
    assert [list(m.velocity) for m in recorded] == [[0.0, 0.2]] * 3
    drawings = [decode(m) for m in contents.messages if m.topic == '/flm/rig_markers']
    stamps = [d.markers[0].header.stamp.sec * 10**9 + d.markers[0].header.stamp.nanosec for d in drawings]
    assert stamps == [0, 20_000_000, 40_000_000, 60_000_000, 80_000_000]
    ours = RobotDescription.from_file(description_path())
    for stamp, drawing in zip(stamps, drawings):
        k = stamp // bagkit.PERIOD_NS
        shape = q_of[k - k % 40]           # 20 ms is drawn with the shape of 0, 60 ms with 40 ms'
        poses = ours.link_poses({'hub': 0.01 * k, 'link': sum(shape)}, shape)
        segments = {m.ns: m for m in drawing.markers if m.ns.startswith('link_segment')}
        assert len(segments) == 4
        for name, marker in segments.items():
            centre = poses[name] @ np.array([0.0525, 0.0, 0.0, 1.0])
            position = [marker.pose.position.x, marker.pose.position.y, marker.pose.position.z]
            np.testing.assert_allclose(position, centre[:3], atol=1e-12)
            o = marker.pose.orientation
            np.testing.assert_allclose(_rotation(o.x, o.y, o.z, o.w), poses[name][:3, :3], atol=1e-12)
    # The last drawing is S-shaped: the segments turn one way near the hub and back further out,
    # unlike the lumped link's one-way bend; the tip is L alpha across the hub's line.
    last = {m.ns: m for m in drawings[-1].markers}
    orientations = [last[f'link_segment_{i}'].pose.orientation for i in range(1, 5)]
    yaw = [2 * np.arctan2(o.z, o.w) for o in orientations]
    turns = np.diff(yaw, prepend=0.8)
    assert turns[0] < 0.0 < turns[-1]
    end = last['link_segment_4']
    tip = np.array([end.pose.position.x, end.pose.position.y]) + 0.0525 * np.array([np.cos(yaw[-1]),
                                                                                    np.sin(yaw[-1])])
    hub = np.array([np.cos(0.8), np.sin(0.8)])
    across = hub[0] * tip[1] - hub[1] * tip[0]
    assert across == pytest.approx(0.42 * sum(q_of[80]), abs=1e-12)


def test_scene_rate_zero_writes_no_drawing(ros_context, tmp_path):
    ros = ros_context
    path = tmp_path / 'plain.mcap'
    recorder, states = _recording_states(ros, path, scene_rate=0.0)
    for msg in bagkit.joint_states(30):
        states.publish(msg)
    ros.spin_until(lambda: recorder.topics_recorded('/flm/joint_states') >= 30, 30)
    recorder.close()
    topics = {m.topic for m in read_bag(path).messages}
    assert '/flm/joint_states' in topics and '/flm/rig_markers' not in topics


def test_with_the_sample_tap_the_recorder_writes_the_plants_batches_and_reads_none_of_the_topics(
        ros_context, tmp_path):
    """A recorded rig's recorder (``sample_tap: true``) writes flm/joint_states,
    flm/measured_joint_states and flm/voltage_command from the plant's batches on
    flm/_sample_tap, each message at the time the plant published or took it, a re-send once,
    and subscribes to none of the three; a damaged batch is counted lost, the batches after it
    are written.
    """
    ros = ros_context
    source = ros.node('source')
    path = tmp_path / 'tap.mcap'
    recorder = make_recorder(ros, path, sample_tap=True)
    tap = source.create_publisher(UInt8MultiArray, 'flm/_sample_tap', topic_qos('sample_tap'))
    # the loop's own publishers: the recorder must not read them
    loop = [source.create_publisher(JointState, name, DATA_QOS)
            for name in ('flm/joint_states', 'flm/measured_joint_states', 'flm/voltage_command')]
    observer = source.create_publisher(JointState, 'flm/observer/joint_states', DATA_QOS)
    wait_matched(ros, tap, observer)
    published = bagkit.joint_states(100)
    batch = TapBatch()
    sent = []
    for k, msg in enumerate(published):
        data = serialize_message(msg)
        sent.append(data)
        batch.add(0, 10_000 + k, data)
        batch.add(1, 10_000 + k, data[:-8])
        if k == 50:
            batch.add(0, 10_000 + k, data)  # a re-send: the same bytes again
        if k < 99:
            batch.add(2, 20_000 + k, data)
        observer.publish(msg)
        if k % 20 == 19:
            tap.publish(batch.take())
        if k == 39:
            tap.publish(b'\x00\x01\x00\x00' + bytes(8) + b'\xff\x00\x00\x00')  # cut short
    expected = {'/flm/joint_states': 100, '/flm/measured_joint_states': 100,
                '/flm/voltage_command': 99, '/flm/observer/joint_states': 100}
    ros.spin_until(lambda: all(recorder.topics_recorded(t) >= n for t, n in expected.items()), 30,
                   lambda: f'recorded {({t: recorder.topics_recorded(t) for t in expected})} of {expected}')
    status = recorder.status()
    assert [p.get_subscription_count() for p in loop] == [0, 0, 0]
    assert status.publishers['/flm/_sample_tap'] == 1
    # the tapped topics' publisher is the tap's
    assert {t: status.publishers[t] for t in expected} == dict.fromkeys(expected, 1)
    assert status.topic_samples['/flm/joint_states'] == 100
    assert recorder.stats.resent == 1 and recorder.stats.lost_events == 1
    recorder.close()

    contents = read_bag(path)
    assert contents.complete
    assert not any(m.topic == '/flm/_sample_tap' for m in contents.messages)
    for topic, start, count in (('/flm/joint_states', 10_000, 100),
                                ('/flm/measured_joint_states', 10_000, 100),
                                ('/flm/voltage_command', 20_000, 99)):
        messages = [m for m in contents.messages if m.topic == topic]
        assert [m.log_time for m in messages] == list(range(start, start + count)), topic
        assert all(m.publish_time == m.log_time for m in messages)
    states = [m for m in contents.messages if m.topic == '/flm/joint_states']
    assert [m.data for m in states] == sent  # the same bytes
    # numbered as the plant sent them, the re-send (the 52nd) included
    assert [m.sequence for m in states] == list(range(1, 52)) + list(range(53, 102))
    assert numbers(contents, '/flm/voltage_command') == [float(k) for k in range(99)]
    channels = {c.topic: c for c in contents.channels.values()}
    assert channels['/flm/measured_joint_states'].metadata['topic_type_hash'].startswith('RIHS01_')
