"""live_view as a process, spoken to by a real Foxglove-protocol WebSocket client (issue 16).

One lockstep run (recorder, plant_node, ismc_node) with ``live_view`` beside it and a client
(``websockets``, subprotocol ``foxglove.sdk.v1``) that subscribes to the joint states and the scene:

* every flm topic is advertised with its type as schema name, encoding ``cdr`` and the ``ros2msg``
  definition rosbag2 would store; nothing is subscribed on the ROS side before a client asks;
* the joint states the client receives are the bytes the bag of the same run holds, and decode
  (rclpy.serialization) to the same values;
* the scene's transform hub_link -> link_chord turns by the alpha of the joint state of its stamp;
* a parameter set through the protocol changes the node's value (read back with rclpy's parameter
  client); an out-of-range value and an integer for a double are refused with the node's own reason
  (the one ``ros2 param set`` gets), and the value stays.

Faults through the real executable: a port already in use and a bad ``--port`` end it with one line
and exit code 2; served on every address it warns once that anyone can set parameters, unless
``--read-only``, which refuses a client's set with a reason while a writable view applies it; a
burst of malformed client frames is logged as one line and then a count.
"""

from __future__ import annotations

import base64
import itertools
import json
import math
import re
import socket
import struct
import time

import numpy as np
import pytest
import rosutil
from faultkit import start_controller, start_plant
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray
from websockets.sync.client import connect

from flm_bringup import system
from flm_ros_common.live import live_topic
from flm_tools import live_view
from flm_tools.bag import BagReader, message_definition
from flm_tools.live_picture import render
from flm_tools.live_view import SCENE_TOPIC, TRANSFORMS_TOPIC, served_topics
from flm_tools.recorder_status import RecorderStatus

pytestmark = [pytest.mark.multiprocess, pytest.mark.slow]

SUBPROTOCOL = 'foxglove.sdk.v1'
STOP_TIME = 2.0
STATES = '/flm/joint_states'
#: Where live_view reads the states from: the plant's live copy (flm_ros_common.live).
LIVE_STATES = live_topic(STATES)
#: The copy's samples: the first of each 50 ms of sim time (live_rate 20, config/plant_node.yaml).
LIVE_PERIOD_NS = 50_000_000
_NODE_IDS = itertools.count()


def _start_live_view(processes, *args, host: str = '127.0.0.1'):
    live = processes.start('live_view', '--port', '0', '--host', host, *args)
    match = live.wait_for_output(rf'Foxglove server on ws://{re.escape(host)}:(\d+)', timeout=60)
    return live, int(match.group(1))


class Client:
    """A minimal Foxglove WebSocket protocol client: JSON ops and binary message data."""

    def __init__(self, port: int) -> None:
        self._connection = connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL], open_timeout=30)
        self.ws = self._connection.__enter__()
        assert self.ws.subprotocol == SUBPROTOCOL
        self.data: dict[int, list[tuple[int, bytes]]] = {}
        self.ops: list[dict] = []
        self.info = self.next_op('serverInfo')
        self.channels = {c['topic']: c for c in self.next_op('advertise')['channels']}

    def close(self) -> None:
        self._connection.__exit__(None, None, None)

    def _take(self, message) -> dict | None:
        if isinstance(message, bytes):
            assert message[0] == 0x01, f'unexpected binary opcode {message[0]}'
            subscription, log_time = struct.unpack_from('<IQ', message, 1)
            self.data.setdefault(subscription, []).append((log_time, message[13:]))
            return None
        op = json.loads(message)
        self.ops.append(op)
        return op

    def next_op(self, name: str, timeout: float = 30.0, **match) -> dict:
        for op in self.ops:
            if op['op'] == name and all(op.get(k) == v for k, v in match.items()):
                self.ops.remove(op)
                return op
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                op = self._take(self.ws.recv(timeout=remaining))
            except TimeoutError:
                break
            if op is not None and op['op'] == name and all(op.get(k) == v for k, v in match.items()):
                self.ops.remove(op)
                return op
        raise AssertionError(f'no {name} {match} within {timeout} s; other ops: {self.ops[-5:]}')

    def pump(self, until, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not until():
            remaining = deadline - time.monotonic()
            assert remaining > 0, 'timed out waiting for data from the live view'
            try:
                self._take(self.ws.recv(timeout=min(remaining, 1.0)))
            except TimeoutError:
                pass

    def pump_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (remaining := deadline - time.monotonic()) > 0:
            try:
                self._take(self.ws.recv(timeout=remaining))
            except TimeoutError:
                return

    def send(self, **op) -> None:
        self.ws.send(json.dumps(op))

    def send_raw(self, text: str) -> None:
        self.ws.send(text)


def _protobuf_class(channel: dict):
    assert channel['encoding'] == 'protobuf' and channel['schemaEncoding'] == 'protobuf'
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel['schemaName']))


def _subscribers(node, topic: str) -> set[str]:
    return {info.node_name for info in node.get_subscriptions_info_by_topic(topic)}


def _set_directly(ros_context, node_name: str, value) -> tuple[bool, str]:
    """What `ros2 param set` gets: the node's own answer through its parameter service."""
    node = ros_context.node(f'param_probe_{next(_NODE_IDS)}')
    client = AsyncParameterClient(node, node_name)
    ros_context.spin_until(lambda: client.services_are_ready(), 30, 'parameter services of ismc_node')
    future = client.set_parameters([Parameter('switching_gain', value=value)])
    ros_context.spin_until(future.done, 30, 'no answer from ismc_node')
    result = future.result().results[0]
    return result.successful, result.reason


def _get_directly(ros_context, node_name: str) -> float:
    node = ros_context.node(f'param_reader_{next(_NODE_IDS)}')
    client = AsyncParameterClient(node, node_name)
    ros_context.spin_until(lambda: client.services_are_ready(), 30, 'parameter services of ismc_node')
    future = client.get_parameters(['switching_gain'])
    ros_context.spin_until(future.done, 30, 'no answer from ismc_node')
    return future.result().values[0].double_value


def test_live_view_serves_a_lockstep_run(processes, ros_context, tmp_path):
    probe = ros_context.node('live_probe')
    live, port = _start_live_view(processes)
    client = Client(port)
    try:
        # Advertised: every flm topic, schema name = type, ros2msg = the bag's definition text.
        assert set(client.info['capabilities']) >= {'parameters'}
        for topic, type_name in served_topics('/').items():
            channel = client.channels[topic]
            assert (channel['encoding'], channel['schemaName'], channel['schemaEncoding']) == \
                ('cdr', type_name, 'ros2msg'), topic
            assert channel['schema'] == message_definition(type_name), topic
        assert client.channels['/' + SCENE_TOPIC]['schemaName'] == 'foxglove.SceneUpdate'
        transforms_class = _protobuf_class(client.channels['/' + TRANSFORMS_TOPIC])
        # No client subscribed yet: no ROS subscription either.
        ros_context.spin_for(1.0)
        assert 'live_view' not in _subscribers(probe, LIVE_STATES)

        bag = tmp_path / 'run.mcap'
        recorder = processes.start('recorder', '--ros-args', '-p', f'bag:={bag}', '-p', 'sample_tap:=true')
        plant = start_plant(processes, sample_tap=True, start_paused=True, stop_time=STOP_TIME)
        controller = start_controller(processes, 'ismc')
        subscriptions = {1: STATES, 2: '/' + TRANSFORMS_TOPIC, 3: '/' + SCENE_TOPIC}
        client.send(op='subscribe', subscriptions=[{'id': sid, 'channelId': client.channels[t]['id']}
                                                   for sid, t in subscriptions.items()])
        seen = []
        reader = probe.create_subscription(JointState, STATES, lambda m: seen.append(
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), 100)
        # The live view is no node of the rig's definition: its reader of the live copy is
        # waited for here, the rig (recorder, plant, controller, the probe's reader) by the
        # launcher's rule below.
        ros_context.spin_until(
            lambda: 'live_view' in _subscribers(probe, LIVE_STATES), 60,
            lambda: f'subscribers of {LIVE_STATES}: {_subscribers(probe, LIVE_STATES)}')
        # The 1 kHz topic itself keeps the loop's and the recorder's readers only.
        assert 'live_view' not in _subscribers(probe, STATES)
        watch = rosutil.DiagnosticsWatch(ros_context, listeners={'probe': reader})
        watch.start_rig(system.rig('ismc'), [recorder, plant, controller, live])
        # Until the plant's last sample is out (seen on a reliable probe: the live view's own
        # subscription is best effort and may drop one), then what is still in flight.
        final_ns = round(STOP_TIME * 1e9)
        deadline = time.monotonic() + 120
        while not (seen and max(seen) >= final_ns):
            assert time.monotonic() < deadline, f'the run did not reach {STOP_TIME} s: {seen[-1:]}'
            ros_context.spin_for(0.05)
            client.pump_for(0.05)
        client.pump_for(1.0)
        assert client.data.get(2) and client.data.get(3), 'no scene transforms or visuals'
        stamps = {}
        for _, data in client.data.get(1, []):
            msg = deserialize_message(data, JointState)
            stamps[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (data, msg)

        # The controller's parameters are exposed once live_view has found the node (1 s discovery).
        deadline = time.monotonic() + 30
        while True:
            client.send(op='getParameters', parameterNames=['/ismc_node.switching_gain'], id='get')
            exposed = client.next_op('parameterValues', id='get')['parameters']
            if exposed:
                break
            assert time.monotonic() < deadline, 'live_view never exposed /ismc_node.switching_gain'
            client.pump_for(0.2)
        assert exposed == [{'name': '/ismc_node.switching_gain', 'type': 'float64',
                            'value': _get_directly(ros_context, 'ismc_node')}]
        # A parameter set through the protocol is the node's set.
        client.send(op='setParameters', id='ok',
                    parameters=[{'name': '/ismc_node.switching_gain', 'value': 7.25, 'type': 'float64'}])
        reply = client.next_op('parameterValues', id='ok')
        assert reply['parameters'] == [{'name': '/ismc_node.switching_gain', 'type': 'float64',
                                        'value': 7.25}]
        assert _get_directly(ros_context, 'ismc_node') == 7.25
        # Refusals carry the node's own reason, and the value stays.
        for request_id, value, wire in (('range', 1e9, {'type': 'float64'}), ('type', 5, {})):
            client.send(op='setParameters', id=request_id,
                        parameters=[{'name': '/ismc_node.switching_gain', 'value': value, **wire}])
            status = client.next_op('status', id=request_id)
            reply = client.next_op('parameterValues', id=request_id)
            assert reply['parameters'][0]['value'] == 7.25
            successful, reason = _set_directly(ros_context, 'ismc_node', value)
            assert not successful and reason
            assert status['level'] == 2
            assert status['message'] == f'/ismc_node: switching_gain: {reason}'
        assert _get_directly(ros_context, 'ismc_node') == 7.25
        client.send(op='unsubscribe', subscriptionIds=[1, 2, 3])
        ros_context.spin_until(lambda: 'live_view' not in _subscribers(probe, LIVE_STATES), 30,
                               'live_view kept its subscription after the client left')
    finally:
        client.close()
    # The recorder holds every sample of the run before it is stopped, as flm run waits for
    # (ci-m: 147 states lost on the way were due back at the writer's next heartbeat, seconds
    # later, after the recorder had been stopped).
    expected = system.run_samples(STOP_TIME, 1000.0, lockstep=True)

    def lacking():
        return system.recorder_shortfall(RecorderStatus.from_values(watch.reports.get('recorder: bag', {})),
                                         expected)

    ros_context.spin_until(lambda: not lacking(), 60, lambda: 'the recorder holds ' + ', '.join(lacking()))
    assert recorder.stop() == 0
    assert live.stop() == 0

    # The joint states forwarded are the bag's bytes and values, sample for sample.
    recorded = {}
    for message in BagReader(bag).messages([STATES]):
        msg = deserialize_message(message.data, JointState)
        recorded[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = (message.data, msg)
    common = sorted(set(stamps) & set(recorded))
    # The live copy: the samples that open each 50 ms of sim time, every one of them in the bag.
    assert set(stamps) <= set(recorded)
    assert all(stamp % LIVE_PERIOD_NS == 0 for stamp in stamps), sorted(stamps)[:10]
    # Best effort on the live side: a loaded machine may drop a few, never most.
    assert len(common) >= 0.5 * STOP_TIME * 1e9 / LIVE_PERIOD_NS, (len(stamps), len(recorded))
    for stamp in common:
        (live_bytes, live_msg), (bag_bytes, bag_msg) = stamps[stamp], recorded[stamp]
        assert live_bytes == bag_bytes
        assert list(live_msg.name) == ['hub', 'link']
        assert list(live_msg.position) == list(bag_msg.position)
        assert list(live_msg.velocity) == list(bag_msg.velocity)
    assert any(abs(recorded[s][1].position[1]) > 1e-4 for s in common), 'the link never deflected'

    # The scene: the link's transform turns by the alpha of the joint state with its stamp.
    checked = 0
    for _, data in client.data[2]:
        transforms = transforms_class.FromString(data).transforms
        chord = [t for t in transforms if (t.parent_frame_id, t.child_frame_id) == ('hub_link', 'link_chord')]
        hub = [t for t in transforms if (t.parent_frame_id, t.child_frame_id) == ('base_link', 'hub_link')]
        assert len(chord) == 1 and len(hub) == 1
        stamp = chord[0].timestamp.seconds * 10**9 + chord[0].timestamp.nanos
        if stamp not in recorded:
            continue
        theta, alpha = recorded[stamp][1].position
        rotation = chord[0].rotation
        assert (rotation.x, rotation.y) == (0.0, 0.0)
        assert 2.0 * math.atan2(rotation.z, rotation.w) == pytest.approx(alpha, abs=1e-12)
        assert 2.0 * math.atan2(hub[0].rotation.z, hub[0].rotation.w) == pytest.approx(theta, abs=1e-12)
        checked += 1
    assert checked >= 10, f'only {checked} scene transforms matched a recorded stamp'


def _bend_turns(transforms) -> dict[str, float]:
    """``{bend joint child: turn (rad)}`` of one FrameTransforms message (turns about z)."""
    return {t.child_frame_id: 2.0 * math.atan2(t.rotation.z, t.rotation.w) for t in transforms
            if t.child_frame_id.startswith('link_segment_')}


def test_a_beam_run_is_drawn_on_its_deflected_shape_live_and_in_the_bag(processes, ros_context, tmp_path):
    """link_model beam: flm/live/link_shape at the live rate, and both drawings (the live view's
    transforms, the bag's flm/rig_markers) bend the link's segments on it, not by alpha's ratios."""
    from flm_tools.live_scene import RobotDescription, beam_bend_angles, description_path

    probe = ros_context.node('beam_probe')
    live, port = _start_live_view(processes)
    client = Client(port)
    # Long enough that most of the live view's drawings come after its best-effort shape
    # subscription has been matched by the plant's writer: a 1 s run took 0.5 s of wall time once
    # the loop got faster, and the view drew only 2 shapes of it.
    duration = 3.0
    try:
        transforms_class = _protobuf_class(client.channels['/' + TRANSFORMS_TOPIC])
        bag = tmp_path / 'beam.mcap'
        recorder = processes.start('recorder', '--ros-args', '-p', f'bag:={bag}', '-p', 'sample_tap:=true')
        plant = start_plant(processes, sample_tap=True, start_paused=True, stop_time=duration,
                            link_model='beam',
                            link_modes=5)
        controller = start_controller(processes, 'ismc')
        client.send(op='subscribe', subscriptions=[
            {'id': 2, 'channelId': client.channels['/' + TRANSFORMS_TOPIC]['id']}])
        seen = []
        reader = probe.create_subscription(JointState, STATES, lambda m: seen.append(
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), 100)
        # The live-rate shape is no per-sample topic of the rig's definition: its readers (the
        # recorder, the live view) are waited for here, the rig by the launcher's rule below.
        ros_context.spin_until(
            lambda: {'recorder', 'live_view'} <= _subscribers(probe, '/flm/live/link_shape'),
            60, lambda: f'subscribers of /flm/live/link_shape: {_subscribers(probe, "/flm/live/link_shape")}')
        watch = rosutil.DiagnosticsWatch(ros_context, listeners={'probe': reader})
        watch.start_rig(system.rig('ismc'), [recorder, plant, controller, live])
        final_ns = round(duration * 1e9)
        deadline = time.monotonic() + 120
        while not (seen and max(seen) >= final_ns):
            assert time.monotonic() < deadline, f'the run did not reach {duration} s: {seen[-1:]}'
            ros_context.spin_for(0.05)
            client.pump_for(0.05)
        client.pump_for(1.0)
    finally:
        client.close()
    expected = system.run_samples(duration, 1000.0, lockstep=True)

    def lacking():
        return system.recorder_shortfall(RecorderStatus.from_values(watch.reports.get('recorder: bag', {})),
                                         expected)

    ros_context.spin_until(lambda: not lacking(), 60, lambda: 'the recorder holds ' + ', '.join(lacking()))
    assert recorder.stop() == 0
    assert live.stop() == 0

    reader = BagReader(bag)
    shapes = {}
    for message in reader.messages(['/flm/live/link_shape']):
        msg = deserialize_message(message.data, JointState)
        shapes[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = list(msg.position)
    states = {}
    for message in reader.messages([STATES]):
        msg = deserialize_message(message.data, JointState)
        states[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = list(msg.position)
    # The live rate (20 a sim second), not one per sample: the first of each 50 ms, alpha = sum q.
    assert len(states) == round(duration * 1000) + 1
    assert set(shapes) <= set(range(0, final_ns + 1, LIVE_PERIOD_NS)) and len(shapes) >= 15, sorted(shapes)
    for stamp, q in shapes.items():
        assert len(q) == 5 and sum(q) == pytest.approx(states[stamp][1], rel=1e-12, abs=1e-15)
    assert max(abs(v) for q in shapes.values() for v in q) > 1e-4, 'the link never deflected'

    ours = RobotDescription.from_file(description_path())
    expected_turns = {stamp: beam_bend_angles(ours, q) for stamp, q in shapes.items()}

    def drawn_from_a_shape(stamp, turns):
        # the newest shape at or before the drawing (a live one may still be in flight: an older one)
        return any(all(turns[f'link_segment_{k}'] == pytest.approx(angles[f'link_bend_{k}'], abs=1e-12)
                       for k in range(1, 5))
                   for shape_stamp, angles in expected_turns.items() if shape_stamp <= stamp)

    # The bag's drawings: segments posed by the shape of their own stamp (the recorder waits for it).
    drawings = 0
    for message in reader.messages(['/flm/rig_markers']):
        markers = deserialize_message(message.data, MarkerArray).markers
        stamp = markers[0].header.stamp.sec * 10**9 + markers[0].header.stamp.nanosec
        if stamp not in shapes:
            continue
        yaw = {m.ns: 2.0 * math.atan2(m.pose.orientation.z, m.pose.orientation.w) for m in markers}
        theta = states[stamp][0]
        absolute = [(yaw[f'link_segment_{k}'] - theta + math.pi) % (2 * math.pi) - math.pi
                    for k in range(1, 5)]
        turns = np.diff(absolute, prepend=0.0)
        angles = expected_turns[stamp]
        np.testing.assert_allclose(turns, [angles[f'link_bend_{k}'] for k in range(1, 5)], atol=1e-9)
        drawings += 1
    assert drawings >= 15
    # The live view's transforms: the bend joints turn by a shape's angles, not alpha's ratios;
    # before its first shape arrives (best effort: it may be lost) the view draws the lumped bend.
    # The shapes are best effort for the recorder too: on a loaded machine it lost 6 of 61 (a
    # fresh clone's make test, 2026-12-24), which the view may hold and draw with.
    lost = [s for s in range(0, final_ns + 1, LIVE_PERIOD_NS) if s not in shapes]

    def maybe_a_shape_the_bag_lost(stamp):
        newest = max((s for s in shapes if s <= stamp), default=-1)
        return any(newest < s <= stamp for s in lost)

    kinds = []
    for _, data in client.data.get(2, []):
        transforms = transforms_class.FromString(data).transforms
        chord = [t for t in transforms if t.child_frame_id == 'link_chord'][0]
        stamp = chord.timestamp.seconds * 10**9 + chord.timestamp.nanos
        if stamp not in states:
            continue
        turns = _bend_turns(transforms)
        alpha = states[stamp][1]
        if drawn_from_a_shape(stamp, turns):
            kinds.append('beam')
            if abs(alpha) > 1e-4:
                ratios = [turns[f'link_segment_{k}'] / alpha for k in range(1, 5)]
                assert not np.allclose(ratios, [0.34375, 0.5625, 0.375, 0.1875], atol=1e-3), ratios
        elif maybe_a_shape_the_bag_lost(stamp):
            kinds.append('unknown')  # which shape bent it, the bag cannot say
        else:
            lumped = [0.34375 * alpha, 0.5625 * alpha, 0.375 * alpha, 0.1875 * alpha]
            np.testing.assert_allclose([turns[f'link_segment_{k}'] for k in range(1, 5)], lumped,
                                       atol=1e-12)
            kinds.append('lumped')
    assert 'lumped' not in kinds[kinds.index('beam'):] if 'beam' in kinds else False, kinds
    checked = kinds.count('beam')
    assert checked >= 5, f'only {checked} scene transforms of the beam run checked'


def test_a_foreign_link_shape_is_not_drawn_live_and_said_once(processes, ros_context):
    """A writer on flm/live/link_shape that is no beam (nine values, NaN): live_view draws the
    lumped bend and warns once (throttled); a beam's shape then bends the link on it."""
    from flm_ros_common.interface import named_values_message, stamp_from_nanoseconds, state_message
    from flm_ros_common.live import LIVE_QOS
    from flm_tools.live_scene import RobotDescription, beam_bend_angles, description_path

    live, port = _start_live_view(processes, '--scene-rate', '1000')
    client = Client(port)
    node = ros_context.node('foreign_writer')
    states = node.create_publisher(JointState, LIVE_STATES, LIVE_QOS)
    shapes = node.create_publisher(JointState, '/flm/live/link_shape', LIVE_QOS)
    try:
        transforms_class = _protobuf_class(client.channels['/' + TRANSFORMS_TOPIC])
        client.send(op='subscribe', subscriptions=[
            {'id': 2, 'channelId': client.channels['/' + TRANSFORMS_TOPIC]['id']}])
        ros_context.spin_until(lambda: 'live_view' in _subscribers(node, '/flm/live/link_shape')
                               and 'live_view' in _subscribers(node, LIVE_STATES), 60,
                               'live_view did not subscribe the state and the shape')
        good = [0.0, 0.01]
        # each shape, then states until a drawing of them arrives (best effort: sent again)
        for k, q in enumerate(([0.001] * 9, [0.0, math.nan], good)):
            alpha = 0.004 if k < 2 else sum(good)
            shape = named_values_message(stamp_from_nanoseconds(k * 50_000_000),
                                         [f'q_{i}' for i in range(1, len(q) + 1)], q)
            deadline = time.monotonic() + 60
            while True:
                shapes.publish(shape)
                ros_context.spin_for(0.05)
                states.publish(state_message(stamp_from_nanoseconds(k * 50_000_000), [0.1, alpha, 0.0, 0.0]))
                client.pump_for(0.2)
                drawn = [transforms_class.FromString(d).transforms for _, d in client.data.get(2, [])]
                last = [t for t in drawn if [f for f in t if f.child_frame_id == 'link_chord'][0]
                        .timestamp.nanos == k * 50_000_000]
                if last and (k < 2 or _bend_turns(last[-1])['link_segment_1'] < 0.0):
                    break
                assert time.monotonic() < deadline, f'no drawing of shape {k}'
            turns = _bend_turns(last[-1])
            if k < 2:                      # the lumped bend: alpha in the URDF's mimic ratios
                np.testing.assert_allclose([turns[f'link_segment_{i}'] for i in range(1, 5)],
                                           0.004 * np.array([0.34375, 0.5625, 0.375, 0.1875]), atol=1e-12)
            else:
                angles = beam_bend_angles(RobotDescription.from_file(description_path()), good)
                np.testing.assert_allclose([turns[f'link_segment_{i}'] for i in range(1, 5)],
                                           [angles[f'link_bend_{i}'] for i in range(1, 5)], atol=1e-12)
    finally:
        client.close()
    assert live.stop() == 0
    assert len(re.findall('link_shape not drawn', live.output())) == 1, live.output()
    assert 'must be 1 to 8 finite modal coordinates' in live.output()


def test_port_in_use_is_one_line_and_exit_2(processes):
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        live = processes.start('live_view', '--port', str(port))
        assert live.wait(timeout=60) == 2
    err = live.stderr_path.read_text().strip().splitlines()
    assert len(err) == 1, err
    assert re.match(rf'live_view: error: cannot serve on 127\.0\.0\.1:{port}: ', err[0]), err


@pytest.mark.parametrize('port', ['70000', 'http'])
def test_bad_port_is_refused(processes, port):
    live = processes.start('live_view', '--port', port)
    assert live.wait(timeout=60) == 2
    assert '--port' in live.stderr_path.read_text()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def test_flm_run_live_serves_the_run(processes, tmp_path):
    port = _free_port()
    bag = tmp_path / 'live.mcap'
    run = processes.start('flm', 'run', '--duration', '3', '--bag', bag, '--json', '--live',
                          '--live-port', str(port))
    run.wait_for_output(rf'live view on ws://127\.0\.0\.1:{port}', timeout=120, stream='stderr')
    client = Client(port)
    try:
        client.send(op='subscribe', subscriptions=[{'id': 1, 'channelId': client.channels[STATES]['id']}])
        # 60 live samples in the run (3 s at 20 a sim second): most of them, not all (best effort)
        client.pump(lambda: len(client.data.get(1, [])) >= 20, timeout=120)
    finally:
        client.close()
    assert run.wait(timeout=300) == 0
    result = json.loads(run.stdout_path.read_text())
    assert result['samples'] == 3000  # 3 s at 1 kHz, as flm run counts them
    recorded = {m.data for m in BagReader(bag).messages([STATES])}
    assert all(data in recorded for _, data in client.data[1])
    # The README's picture is drawn from such a bag: 13 x 7.5 in at 90 dpi.
    picture = render(bag, tmp_path / 'live.png', instants=3)
    assert picture.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert struct.unpack('>II', picture.read_bytes()[16:24]) == (1170, 675)


def test_flm_run_live_on_a_taken_port_fails_before_the_run(processes, tmp_path):
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        port = taken.getsockname()[1]
        run = processes.start('flm', 'run', '--duration', '1', '--bag', tmp_path / 'x.mcap', '--live',
                              '--live-port', str(port))
        assert run.wait(timeout=180) == 2
    last = run.stderr_path.read_text().strip().splitlines()[-1]
    assert 'live_view exited with status 2' in last and f'cannot serve on 127.0.0.1:{port}' in last, last
    assert not (tmp_path / 'x.mcap').exists()


def _exposed(client: Client, name: str, timeout: float = 30.0) -> list[dict]:
    """The view's answer for ``name`` once it has found the node (its discovery runs every 1 s)."""
    deadline = time.monotonic() + timeout
    while True:
        client.send(op='getParameters', parameterNames=[name], id='get')
        exposed = client.next_op('parameterValues', id='get')['parameters']
        if exposed:
            return exposed
        assert time.monotonic() < deadline, f'live_view never exposed {name}'
        client.pump_for(0.2)


def test_a_read_only_view_refuses_sets_and_a_writable_one_applies_them(processes, ros_context):
    start_controller(processes, 'ismc')
    read_only, read_only_port = _start_live_view(processes, '--read-only')
    writable, writable_port = _start_live_view(processes)
    clients = {'read-only': Client(read_only_port), 'writable': Client(writable_port)}
    name = '/ismc_node.switching_gain'
    try:
        before = _get_directly(ros_context, 'ismc_node')
        assert before != 7.25
        for client in clients.values():
            assert _exposed(client, name) == [{'name': name, 'type': 'float64', 'value': before}]
        # Refused with the reason, nothing set: the node keeps its value.
        clients['read-only'].send(op='setParameters', id='ro',
                                  parameters=[{'name': name, 'value': 7.25, 'type': 'float64'}])
        status = clients['read-only'].next_op('status', id='ro')
        assert status['level'] == 2, status
        assert status['message'] == ('live_view is read-only (read_only: true): parameter sets are '
                                     'refused; set them with flm param set')
        reply = clients['read-only'].next_op('parameterValues', id='ro')
        assert reply['parameters'] == [{'name': name, 'type': 'float64', 'value': before}]
        assert _get_directly(ros_context, 'ismc_node') == before
        # The same set through a writable view is the node's set.
        clients['writable'].send(op='setParameters', id='rw',
                                 parameters=[{'name': name, 'value': 7.25, 'type': 'float64'}])
        reply = clients['writable'].next_op('parameterValues', id='rw')
        assert reply['parameters'] == [{'name': name, 'type': 'float64', 'value': 7.25}], \
            (reply, clients['writable'].ops[-5:])  # (a status there says why not)
        assert _get_directly(ros_context, 'ismc_node') == 7.25
    finally:
        for client in clients.values():
            client.close()
    assert (read_only.stop(), writable.stop()) == (0, 0), processes.describe()
    # On the loopback neither warns.
    assert 'anyone who reaches it' not in read_only.stderr() + writable.stderr()


def test_a_view_on_every_address_warns_once_unless_read_only(processes):
    open_view, _ = _start_live_view(processes, host='0.0.0.0')
    closed_view, _ = _start_live_view(processes, '--read-only', host='0.0.0.0')
    # (the warning is logged before the server's own line, which both have printed by now)
    warnings = [line for line in open_view.stderr().splitlines() if 'anyone who reaches it' in line]
    assert len(warnings) == 1, open_view.stderr()
    assert re.fullmatch(r"\[WARN\] \[[0-9.]+\] \[live_view\]: serving on 0\.0\.0\.0, not only this "
                        r"machine: anyone who reaches it can change the controllers' parameters; "
                        r'--read-only \(-p read_only:=true\) refuses their sets', warnings[0]), warnings[0]
    assert 'anyone who reaches it' not in closed_view.stderr()
    assert open_view.stop() == 0 and closed_view.stop() == 0


def test_a_burst_of_malformed_frames_is_one_line_then_a_count(processes):
    live, port = _start_live_view(processes)
    client = Client(port)
    frames = ['not json {', json.dumps({'op': 'nope'}),
              json.dumps({'op': 'setParameters', 'parameters': 'x'})]
    burst = 300
    try:
        for index in range(burst):
            client.send_raw(frames[index % len(frames)])
        # Each frame is still answered to its sender (the SDK's error status), so all have been
        # read once the last status is in.
        client.pump(lambda: sum(op['op'] == 'status' for op in client.ops) >= burst, timeout=60)
    finally:
        client.close()
    period = live_view.MALFORMED_REPORT_PERIOD

    def counted() -> int:
        return sum(int(m.group(1)) for m in re.finditer(
            rf'(\d+) more malformed client frame\(s\) in the last {period:g} s', live.stderr()))

    # The count comes with the view's next report (every `period` s; a timer that fired inside
    # the burst splits it over two lines).
    deadline = time.monotonic() + 6 * period
    while counted() < burst - 1:
        assert time.monotonic() < deadline, live.stderr()
        time.sleep(0.1)
    assert counted() == burst - 1
    lines = [line for line in live.stderr().splitlines() if 'Invalid message from' in line]
    assert len(lines) == 1, lines[:5]
    assert lines[0].startswith('Invalid message from 127.0.0.1:')
    assert live.stop() == 0
