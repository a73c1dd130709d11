"""Layer 3: the ``recorder`` executable as a process, fed by a publisher process, stopped by signals.

SIGINT and SIGTERM must leave a complete file with every message; SIGKILL a readable file that lost
at most the documented bound: the messages received in the last ``chunk_interval`` before the kill
(plus what the middleware held but the recorder had not taken). The bound is checked on receive
times with a slack for a machine too busy to run the recorder's timers on time.
"""

from __future__ import annotations

import io
import math
import os
import re
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rosutil

pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

from flm_tools import cli  # noqa: E402
from flm_tools.bag import joint_state_from_cdr, read_bag, stamp_from_cdr  # noqa: E402

PUBLISHER = Path(__file__).with_name('publisher.py')
#: The publisher's topics without --topics.
BASIC_TOPICS = ['/flm/joint_states', '/flm/applied_voltage', '/flm/reference']
EXTRA_TOPICS = ('/flm/measured_joint_states', '/flm/voltage_command', '/flm/controller_state',
                '/flm/observer/joint_states')
CHUNK_INTERVAL = 0.5
#: Slack on the SIGKILL bound (s): timers and callbacks late on a loaded CI machine.
SLACK = 2.0


class RecorderWatch:
    """Follows the recorder's /diagnostics reports: messages written per topic, and distinct
    samples per flm topic."""

    def __init__(self, ros):
        self.per_topic = {}
        self.samples = {}
        node = ros.node('recorder_watch')
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_report, 50)
        self.ros = ros

    def _on_report(self, msg):
        for status in msg.status:
            if status.name.startswith('recorder'):
                values = {kv.key: kv.value for kv in status.values}
                self.per_topic = {k[len('messages '):]: int(v) for k, v in values.items()
                                  if k.startswith('messages /')}
                self.samples = {k[len('samples '):]: int(v) for k, v in values.items()
                                if k.startswith('samples /')}

    def wait_for_samples(self, topics, count, timeout):
        """Wait until the recorder holds the stamps ``0 .. count - 1`` on each of ``topics``
        (the warm-up samples are stamped 0 like sample 0: one distinct stamp).

        Per topic, not a total: /rosout, /diagnostics and the warm-ups are counted there too, and
        a total reached with a topic's last samples still due let the test stop the recorder early.
        """
        def short():
            return {t: self.samples.get(t, 0) for t in topics if self.samples.get(t, 0) < count}

        self.ros.spin_until(lambda: not short(), timeout,
                            lambda: f'the recorder reports {short()} of {count} samples')


def start_recorder(processes, path, *params):
    return processes.start('recorder', '--ros-args', '-p', f'bag:={path}',
                           '-p', f'chunk_interval:={CHUNK_INTERVAL}', *params)


def start_publisher(processes, watch, tmp_path, *args):
    """Start the publisher; let it go once the recorder has a warm-up sample of every topic."""
    go = tmp_path / 'go'
    publisher = processes.start(sys.executable, str(PUBLISHER), *args, '--go', str(go),
                                name='publisher')
    count = int(args[args.index('--topics') + 1]) if '--topics' in args else 3
    new = '--contract' in args and args[args.index('--contract') + 1] == 'new'
    basic = [t for t in BASIC_TOPICS if not (new and t == '/flm/applied_voltage')]
    topics = [*basic, *EXTRA_TOPICS[:count - 3]] + (['/clock'] if '--clock' in args else [])
    watch.ros.spin_until(lambda: all(watch.per_topic.get(t, 0) > 0 for t in topics), 90,
                         lambda: f'warm-up seen on {sorted(watch.per_topic)}; '
                                 f'publisher: {publisher.describe()}')
    go.touch()
    publisher.wait_for_output('ready', 60)
    return publisher


def numbered(contents, topic='/flm/joint_states'):
    """The sample numbers recorded on a state-like topic, without the warm-up samples."""
    numbers = [joint_state_from_cdr(m.data)[2][0] for m in contents.messages if m.topic == topic]
    return [n for n in numbers if n >= 0]


def samples(contents, topic):
    """Messages of ``topic`` that are not warm-up samples."""
    out = []
    for message in contents.messages:
        if message.topic != topic:
            continue
        position = joint_state_from_cdr(message.data)[2] if topic != '/clock' else ()
        if position[:1] != (-1.0,):
            out.append(message)
    return out


def _recorded(processes, ros_context, tmp_path, count):
    """A recorder that holds ``count`` samples on each of the publisher's 3 topics, still running."""
    path = tmp_path / 'run.mcap'
    watch = RecorderWatch(ros_context)
    recorder = start_recorder(processes, path)
    publisher = start_publisher(processes, watch, tmp_path, '--rate', '1000', '--count', str(count))
    assert publisher.wait(120) == 0
    watch.wait_for_samples(BASIC_TOPICS, count, 60)
    return path, recorder


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_finishes_a_complete_bag(processes, ros_context, tmp_path, sig):
    path, recorder = _recorded(processes, ros_context, tmp_path, 2000)
    recorder.send_signal(sig)
    assert recorder.wait(30) == 0, recorder.describe()
    contents = read_bag(path)
    assert contents.complete and contents.warning is None
    for topic in ('/flm/joint_states', '/flm/applied_voltage', '/flm/reference'):
        assert len(samples(contents, topic)) == 2000, topic
    assert numbered(contents) == [float(k) for k in range(2000)]
    summary = dict(contents.metadata)['flm_recorder_summary']
    assert (summary['lost_events'], summary['stamp_gaps']) == ('0', '0')
    assert f'wrote {path}' in recorder.stderr()


@pytest.mark.slow
def test_a_storm_of_stop_signals_still_finishes_the_bag_at_once(processes, ros_context, tmp_path):
    # A second signal landing inside the first handler deadlocked the recorder for good (its
    # handler set a threading.Event, whose lock the interrupted set() held): seen once in ten
    # when SIGKILL of flm run sent the parent-death SIGTERM during another stop.
    path, recorder = _recorded(processes, ros_context, tmp_path, 500)
    for k in range(400):
        if recorder.popen.poll() is not None:
            break
        os.kill(recorder.pid, (signal.SIGINT, signal.SIGTERM)[k % 2])
        time.sleep(0.0005 * (k % 7))
    assert recorder.wait(30) == 0, recorder.describe()
    contents = read_bag(path)
    assert contents.complete and contents.warning is None
    assert numbered(contents) == [float(k) for k in range(500)]


@pytest.mark.slow
def test_sigkill_leaves_a_readable_bag_within_the_loss_bound(processes, ros_context, tmp_path,
                                                            capsys):
    path = tmp_path / 'killed.mcap'
    watch = RecorderWatch(ros_context)
    recorder = start_recorder(processes, path)
    publisher = start_publisher(processes, watch, tmp_path, '--rate', '1000', '--forever')
    watch.wait_for_samples(BASIC_TOPICS, 3000, 90)
    killed_at = time.time_ns()
    recorder.send_signal(signal.SIGKILL)
    assert recorder.wait(10) == -signal.SIGKILL
    publisher.send_signal(signal.SIGINT)
    publisher.wait(30)

    contents = read_bag(path)
    assert not contents.complete and 'truncated' in contents.warning
    states = numbered(contents)
    assert states == [float(k) for k in range(len(states))]  # a prefix: no holes
    assert len(states) > 1000
    # The bound: what was received more than chunk_interval before the kill is in the file.
    last_received = max(m.log_time for m in contents.messages)
    assert (killed_at - last_received) * 1e-9 <= CHUNK_INTERVAL + SLACK

    # An independent reader recovers the same messages and decodes them.
    decoder = DecoderFactory()
    schemas, channels, decoded = {}, {}, []
    try:
        for record in StreamReader(io.BytesIO(path.read_bytes())).records:
            kind = type(record).__name__
            if kind == 'Schema':
                schemas[record.id] = record
            elif kind == 'Channel':
                channels[record.id] = record
            elif kind == 'Message' and channels[record.channel_id].topic == '/flm/joint_states':
                channel = channels[record.channel_id]
                decode = decoder.decoder_for(channel.message_encoding, schemas[channel.schema_id])
                decoded.append(decode(record.data).position[0])
    except Exception:  # the torn chunk at the end
        pass
    assert [d for d in decoded if d >= 0] == states

    # flm analyze opens it, with the warning, and analyses every whole sample.
    assert cli.main(['analyze', str(path), '--json']) == 0
    captured = capsys.readouterr()
    assert 'flm analyze: warning:' in captured.err and 'truncated' in captured.err
    assert '"complete": false' in captured.out


@pytest.mark.slow
def test_keeps_up_with_every_flm_topic_at_1_khz(processes, ros_context, tmp_path):
    """7 flm topics and /clock at 1 kHz (8000 messages/s) for 4 s: nothing lost, nothing out of order."""
    path = tmp_path / 'load.mcap'
    watch = RecorderWatch(ros_context)
    recorder = start_recorder(processes, path)
    publisher = start_publisher(processes, watch, tmp_path, '--rate', '1000', '--count', '4000',
                                '--topics', '7', '--clock')
    assert publisher.wait(180) == 0
    flm = [*BASIC_TOPICS, *EXTRA_TOPICS]
    # (/clock has no samples count; its writer has had every tick acknowledged before it exited)
    watch.wait_for_samples(flm, 4000, 120)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(30) == 0
    contents = read_bag(path)
    for topic in flm:
        assert len(samples(contents, topic)) == 4000, topic
    clock = [stamp_from_cdr(m.data) for m in contents.messages if m.topic == '/clock']
    assert clock[-4000:] == [k * 1_000_000 for k in range(4000)]  # after the warm-up ticks
    assert numbered(contents) == [float(k) for k in range(4000)]
    summary = dict(contents.metadata)['flm_recorder_summary']
    assert (summary['lost_events'], summary['stamp_gaps']) == ('0', '0')
    print(publisher.stdout().strip())


def test_existing_bag_makes_the_recorder_exit_2(processes, tmp_path):
    path = tmp_path / 'exists.mcap'
    path.write_bytes(b'keep')
    recorder = start_recorder(processes, path)
    assert recorder.wait(60) == 2
    assert 'already exists' in recorder.stderr() and 'Traceback' not in recorder.stderr()
    assert path.read_bytes() == b'keep'


@pytest.mark.slow
def test_a_foreign_link_shape_is_recorded_not_drawn_and_said_once(processes, ros_context, tmp_path):
    """A writer on flm/live/link_shape that is no beam (nine values, or NaN): the recorder keeps
    them in the bag, warns (throttled to one line), and draws the link without them: the lumped
    bend until a beam's shape comes, then that shape."""
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from flm_ros_common.interface import named_values_message, stamp_from_nanoseconds, state_message
    from flm_ros_common.live import LIVE_QOS
    from flm_tools.bag import decode
    from flm_tools.live_scene import RobotDescription, beam_bend_angles, description_path
    from flm_tools.recorder_status import RecorderStatus

    path = tmp_path / 'foreign.mcap'
    recorder = start_recorder(processes, path, '-p', 'scene_rate:=50.0')
    node = ros_context.node('foreign')
    states = node.create_publisher(JointState, 'flm/joint_states', 1000)
    shapes = node.create_publisher(JointState, 'flm/live/link_shape', LIVE_QOS)
    watch = rosutil.DiagnosticsWatch(ros_context)

    def matched():  # on the recorder's side too: a best-effort sample sent before that is lost
        status = RecorderStatus.from_values(watch.reports.get('recorder: bag', {}))
        return (states.get_subscription_count() and status.matches.get('/flm/live/link_shape', 0) >= 1
                and status.matches.get('/flm/joint_states', 0) >= 1)

    ros_context.spin_until(matched, 60, lambda: f'the recorder reports {watch.reports.get("recorder: bag")}')
    bad = {0: [0.001] * 9, 20: [0.0, math.nan]}
    good = {40: [0.0, 0.01]}
    for k in range(60):
        alpha = sum(good[40]) if k >= 40 else 0.004
        states.publish(state_message(stamp_from_nanoseconds(k * 1_000_000), [0.1, alpha, 0.0, 0.0]))
        if k in bad or k in good:
            ros_context.spin_for(0.05)
            shapes.publish(named_values_message(stamp_from_nanoseconds(k * 1_000_000),
                                                [f'q_{i}' for i in range(1, len((bad | good)[k]) + 1)],
                                                (bad | good)[k]))
            ros_context.spin_for(0.05)
    recorder.wait_for_output(r'flm/live/link_shape at stamp 0 ns not drawn: q = .* must be 1 to 8', 60)
    ros_context.spin_for(1.0)
    assert recorder.stop() == 0, recorder.describe()
    assert len(re.findall('not drawn', recorder.output())) == 1    # throttled: one line for both
    contents = read_bag(path)
    recorded = [list(decode(m).position) for m in contents.messages if m.topic == '/flm/live/link_shape']
    assert len(recorded) == 3 and recorded[0] == bad[0] and recorded[2] == good[40]
    ours = RobotDescription.from_file(description_path())
    turns = {}
    for message in contents.messages:
        if message.topic == '/flm/rig_markers':
            markers = deserialize_message(message.data, MarkerArray).markers
            stamp = markers[0].header.stamp.nanosec
            yaw = [2 * math.atan2(m.pose.orientation.z, m.pose.orientation.w) - 0.1 for m in markers
                   if m.ns.startswith('link_segment')]
            turns[stamp] = np.diff(yaw, prepend=0.0)
    assert sorted(turns) == [0, 20_000_000, 40_000_000]
    for stamp in (0, 20_000_000):          # the lumped bend: alpha in the URDF's mimic ratios
        np.testing.assert_allclose(turns[stamp], 0.004 * np.array([0.34375, 0.5625, 0.375, 0.1875]),
                                   atol=1e-12)
    angles = beam_bend_angles(ours, good[40])
    np.testing.assert_allclose(turns[40_000_000], [angles[f'link_bend_{i}'] for i in range(1, 5)], atol=1e-12)


@pytest.mark.slow
def test_a_recorded_new_contract_run_analyses_its_applied_voltage_from_the_states(
        processes, ros_context, tmp_path):
    """The three-message contract through the recorder executable: no flm/applied_voltage, the
    state's effort carries the step's voltage and /clock goes out every 10th sample; flm analyze
    reads sample k's applied voltage (k here) from state k+1 and needs no /clock.
    """
    from flm_tools.analysis import analyze_bag

    count = 500
    path = tmp_path / 'new.mcap'
    watch = RecorderWatch(ros_context)
    recorder = start_recorder(processes, path)
    publisher = start_publisher(processes, watch, tmp_path, '--rate', '1000', '--count',
                                str(count), '--clock', '--contract', 'new')
    assert publisher.wait(120) == 0, publisher.describe()
    watch.wait_for_samples(['/flm/joint_states', '/flm/reference'], count, 60)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(30) == 0, recorder.describe()
    contents = read_bag(path)
    assert '/flm/applied_voltage' not in contents.topics
    clock = [stamp_from_cdr(m.data) for m in samples(contents, '/clock')]
    assert sorted(set(clock) - {0}) == [k * 1_000_000 for k in range(10, count, 10)]
    record = analyze_bag(path)
    assert record.applied_source == 'effort' and record.internals_source == 'recorded'
    # The last state carries the voltage of no recorded sample's step: count - 1 samples.
    np.testing.assert_array_equal(record.voltage, np.arange(count - 1, dtype=float))
    np.testing.assert_array_equal(record.states[:, 0], np.arange(count - 1, dtype=float))
    assert record.incomplete_samples == 1 and record.missing_samples == 0


def test_a_damaged_tap_batch_is_counted_lost_and_the_batches_around_it_are_written(
        processes, ros_context, tmp_path):
    """The recorder executable with ``sample_tap:=true`` fed batches on flm/_sample_tap: a good
    batch, a cut one and a flood of foreign bytes, then a good one; it writes every message of
    the good ones on its own topic, reports the others as lost (WARN), says so in one line and
    finishes a complete bag."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt8MultiArray

    from flm_ros_common.interface import stamp_from_nanoseconds, state_message
    from flm_ros_common.qos import topic_qos
    from flm_ros_common.sample_tap import TapBatch
    from flm_tools.recorder_status import RecorderStatus

    path = tmp_path / 'tapped.mcap'
    recorder = start_recorder(processes, path, '-p', 'sample_tap:=true')
    node = ros_context.node('plant_stand_in')
    tap = node.create_publisher(UInt8MultiArray, 'flm/_sample_tap', topic_qos('sample_tap'))
    watch = rosutil.DiagnosticsWatch(ros_context)

    def status():
        return RecorderStatus.from_values(watch.reports.get('recorder: bag', {}))

    ros_context.spin_until(lambda: tap.get_subscription_count()
                           and status().matches.get('/flm/joint_states', 0) >= 1, 60,
                           lambda: f'the recorder reports {watch.reports.get("recorder: bag")}')

    def batch(first, count):
        out = TapBatch()
        for k in range(first, first + count):
            out.add(0, 1_000 + k, serialize_message(state_message(stamp_from_nanoseconds(k * 1_000_000),
                                                                  [float(k), 0.0, 0.0, 0.0])))
        return out.take()

    tap.publish(batch(0, 20))
    tap.publish(batch(20, 20)[:-7])             # cut short
    for _ in range(50):
        tap.publish(b'\x00\x01\x00\x00' + os.urandom(40))  # not a batch (no empty layout)
    tap.publish(batch(40, 20))
    ros_context.spin_until(lambda: status().topic_samples.get('/flm/joint_states', 0) >= 40
                           and 'lost_events' in watch.reports.get('recorder: bag', {})
                           and int(watch.reports['recorder: bag']['lost_events']) >= 51, 60,
                           lambda: f'the recorder reports {watch.reports.get("recorder: bag")}')
    assert recorder.stop() == 0, recorder.describe()
    assert len(re.findall(r'flm/_sample_tap: .*the rest of the batch is lost', recorder.output())) == 1
    contents = read_bag(path)
    assert contents.complete
    assert numbered(contents) == [float(k) for k in range(20)] + [float(k) for k in range(40, 60)]
    assert [m.log_time for m in contents.messages if m.topic == '/flm/joint_states'] == (
        list(range(1_000, 1_020)) + list(range(1_040, 1_060)))
    assert not any(m.topic == '/flm/_sample_tap' for m in contents.messages)
    summary = dict(contents.metadata)['flm_recorder_summary']
    assert int(summary['lost_events']) == 51
