"""live_view: the rig on a Foxglove WebSocket server, with the controllers' parameters.

    ros2 run flm_bringup live_view                      # ws://127.0.0.1:8765
    ros2 run flm_bringup live_view --host 0.0.0.0 --port 9000
    flm run --live                                      # the same, next to a run

Built on the official Foxglove SDK (``foxglove-sdk``); a Foxglove app opens ``ws://localhost:8765``.

* Every topic of the interface contract (:data:`flm_ros_common.interface.TOPICS`, plus
  ``/diagnostics`` and ``/clock``) is advertised from the start as a channel with encoding ``cdr``
  and its ``ros2msg`` schema (the definition text a rosbag2 MCAP holds), under the topic's own
  name, so the shipped layout works live and on a bag alike. A ROS topic is subscribed, with
  ``raw=True`` and best effort, only while some client subscribes to its channel, and the CDR
  bytes are forwarded as they came: nothing is decoded or re-encoded on the way. A per-sample
  topic is read from its live copy ``flm/live/<name>`` (:mod:`flm_ros_common.live`: the nodes'
  samples at ``live_rate``, 20 per sim second by default, same bytes and stamps), never from the
  1 kHz topic itself, whose every extra reader the loop would pay for. The executor never wakes
  up for these subscriptions: a timer takes what has queued every ``--batch`` seconds (20 ms).
* ``flm/live/transforms`` (``foxglove.FrameTransforms``) and ``flm/live/scene``
  (``foxglove.SceneUpdate``) draw the rig from ``share/flm_description/urdf/flm.urdf``: one transform
  per URDF joint from the live ``flm/joint_states`` (the link bent through its mimic joints; for a
  beam link, ``link_model`` beam, on the deflected shape of the newest ``flm/live/link_shape``
  modal coordinates, :func:`flm_tools.live_scene.beam_bend_angles`), at most ``--scene-rate``
  times a second; the visuals are re-sent each second so a late client gets them.
  Only these messages are decoded, and only while a client subscribes to one of the two.
* The parameters capability exposes the parameters of the controller nodes on the graph (names
  ``/ismc_node.switching_gain``). A set goes through rclpy's parameter service client, as
  ``ros2 param set`` does: the node validates it, a refusal is sent back as an error status with the
  node's reason and the value stays; values changed elsewhere reach the clients through
  ``/parameter_events``. With ``--read-only`` (``-p read_only:=true``) every client's set is
  refused with that reason and the panel only shows the values; served on an address other than
  the loopback without it, live_view warns once that anyone who reaches it can change the gains.
* A client's malformed frames are answered by the SDK with an error status each, and logged
  once: the first, then a count per :data:`MALFORMED_REPORT_PERIOD` while they go on.

Bad options and a port already taken end the executable with one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import collections
import ipaddress
import logging
import os
import socket
import sys
import threading
import time
from functools import partial

import foxglove
from diagnostic_msgs.msg import DiagnosticArray
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from foxglove.websocket import Capability, Parameter, ParameterType, StatusLevel
from rcl_interfaces.msg import ParameterDescriptor, ParameterEvent
from rcl_interfaces.msg import ParameterType as RosParameterType
from rclpy.callback_groups import CallbackGroup
from rclpy.node import Node
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter import parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from flm_core.errors import FlmError, FlmUsageError
from flm_core.laws import CONTROLLER_KINDS
from flm_ros_common.executor import hot_path_subscription, run_nodes
from flm_ros_common.interface import LIVE_ONLY_TOPICS, TOPIC_SPECS, TOPICS, QosSpec, nanoseconds_from_stamp
from flm_ros_common.live import live_topic
from flm_ros_common.qos import qos_profile
from flm_tools.bag import message_definition
from flm_tools.live_scene import (
    RobotDescription,
    ShapeHistory,
    beam_bend_angles,
    description_path,
    quaternion_from_rpy,
)

__all__ = ['LiveView', 'CONTROLLER_NODES', 'MALFORMED_REPORT_PERIOD', 'PARAMETERS', 'SCENE_TOPIC',
           'TRANSFORMS_TOPIC', 'is_loopback', 'served_topics', 'source_topic', 'main']

#: Nodes whose parameters the Parameters panel shows (the controller executables' node names).
CONTROLLER_NODES = tuple(f'{kind}_node' for kind in CONTROLLER_KINDS)
SCENE_TOPIC = 'flm/live/scene'
TRANSFORMS_TOPIC = 'flm/live/transforms'
DEFAULT_PORT = 8765
DEFAULT_HOST = '127.0.0.1'

_ABSOLUTE_TOPICS = {spec.name: spec.type for spec in TOPIC_SPECS.values()
                    if spec.name.startswith('/') and 'viewer' in spec.readers}
_SCENE_RESEND = 1.0  # s (wall) between two copies of the visuals
_SET_TIMEOUT = 5.0  # s a parameter set may take before it is reported as failed
_ASK_AGAIN = 5.0  # s without an answer before a node's parameters are asked for again
_DEPTH = 1000  # messages a forwarding subscription holds between two batches (1 s at 1 kHz)

#: live_view's own parameters: ``{name: (default, descriptor)}`` (the reference tables read it).
PARAMETERS = {
    'read_only': (False, ParameterDescriptor(
        type=RosParameterType.PARAMETER_BOOL, read_only=True,
        description="refuse the clients' parameter sets (the Parameters panel shows the values "
                    'only); --read-only sets it')),
}

#: Seconds (wall) between two counts of a client's malformed frames while they go on.
MALFORMED_REPORT_PERIOD = 10.0
#: The SDK's logger and message for a frame it could not parse (one record per frame).
_MALFORMED_LOGGER = 'foxglove.websocket.connected_client'
_MALFORMED_PREFIX = 'Invalid message from '


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or a name) is this machine only: every address it resolves to
    is a loopback one. An unresolvable name counts as not (the warning errs on the safe side).
    """
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        addresses = {info[4][0] for info in socket.getaddrinfo(host, None)}
    except OSError:
        return False
    return bool(addresses) and all(ipaddress.ip_address(a.split('%')[0]).is_loopback for a in addresses)


class _MalformedFrames(logging.Filter):
    """Lets the SDK's line for the first malformed client frame through and counts the rest.

    The SDK logs one ERROR record per frame it cannot parse, from its own threads: a client
    sending garbage in a loop filled the log. :meth:`take` (the node's timer) hands over the
    count since the last call; the filter lets a frame through again once a period passed
    without any.
    """

    def __init__(self) -> None:
        super().__init__()
        self._lock = threading.Lock()
        self._quiet = False  # a line was let through and the frames since are counted
        self._count = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.getMessage().startswith(_MALFORMED_PREFIX):
            return True
        with self._lock:
            if not self._quiet:
                self._quiet = True
                return True
            self._count += 1
            return False

    def take(self) -> int:
        """Frames counted since the last call; a period without any lets the next one through."""
        with self._lock:
            count, self._count = self._count, 0
            if count == 0:
                self._quiet = False
            return count


def source_topic(topic: str, type_name: str) -> str:
    """The ROS topic a served channel is fed from: the live copy (:mod:`flm_ros_common.live`)
    for a per-sample JointState topic, the topic itself for the others (``flm/live/link_shape``,
    a live topic with no per-sample original, among them).
    """
    if type_name != 'sensor_msgs/msg/JointState' or any(topic.endswith('/' + t) or topic == t
                                                         for t in LIVE_ONLY_TOPICS):
        return topic
    return live_topic(topic)


def served_topics(namespace: str = '/') -> dict[str, str]:
    """``{absolute topic: type}`` of every channel the live view serves under a ROS topic's name."""
    prefix = namespace.rstrip('/') + '/'
    topics = {prefix + TOPICS[role]: spec.type for role, spec in TOPIC_SPECS.items()
              if role in TOPICS and 'viewer' in spec.readers}
    topics.update(_ABSOLUTE_TOPICS)
    return topics


def _subscription_qos(type_name: str) -> QoSProfile:
    # Best effort: the live view must never hold a reliable writer back; a client that falls
    # behind loses samples (the SDK drops the oldest), the run does not slow down.
    if type_name == 'rcl_interfaces/msg/ParameterEvent':  # the latched snapshot of each node
        return qos_profile(QosSpec(10, transient_local=True))
    return qos_profile(QosSpec(_DEPTH, reliable=False))


class _TakenByTimer(CallbackGroup):
    """Subscriptions the executor never waits on: the live view's batch timer takes their messages."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


def _never_called(message) -> None:  # the batch timer takes these subscriptions' messages
    raise AssertionError('a forwarding subscription was served by the executor')


#: The message classes of the served topics' types.
_MESSAGE_CLASSES = {
    'sensor_msgs/msg/JointState': JointState,
    'rcl_interfaces/msg/ParameterEvent': ParameterEvent,
    'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray,
    'rosgraph_msgs/msg/Clock': Clock,
}


def _vector(xyz) -> Vector3:
    return Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _quaternion(xyzw) -> Quaternion:
    return Quaternion(x=float(xyzw[0]), y=float(xyzw[1]), z=float(xyzw[2]), w=float(xyzw[3]))


def scene_entities(description: RobotDescription, stamp: Timestamp) -> SceneUpdate:
    """One frame-locked entity per link with visuals, in the link's own frame."""
    by_link = collections.defaultdict(lambda: {'cubes': [], 'cylinders': []})
    for visual in description.visuals:
        pose = Pose(position=_vector(visual.xyz),
                    orientation=_quaternion(quaternion_from_rpy(visual.rpy)))
        color = Color(r=visual.rgba[0], g=visual.rgba[1], b=visual.rgba[2], a=visual.rgba[3])
        if visual.shape == 'box':
            by_link[visual.link]['cubes'].append(CubePrimitive(pose=pose, size=_vector(visual.size),
                                                               color=color))
        else:
            radius, length = visual.size
            by_link[visual.link]['cylinders'].append(CylinderPrimitive(
                pose=pose, size=Vector3(x=2 * radius, y=2 * radius, z=length), bottom_scale=1.0,
                top_scale=1.0, color=color))
    return SceneUpdate(entities=[
        SceneEntity(timestamp=stamp, frame_id=link, id=link, frame_locked=True, **primitives)
        for link, primitives in by_link.items()])


def frame_transforms(description: RobotDescription, positions: dict[str, float],
                     stamp: Timestamp, link_shape=None) -> FrameTransforms:
    """One transform per URDF joint (child frame in parent frame) for the joint positions.

    ``link_shape``: a beam link's modal coordinates, which bend the link's segments on its
    deflected shape (:meth:`RobotDescription.joint_transforms`); ``None`` bends them by alpha.
    """
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=stamp, parent_frame_id=joint.parent, child_frame_id=joint.child,
                       translation=_vector(xyz), rotation=_quaternion(xyzw))
        for joint, xyz, xyzw in description.joint_transforms(positions, link_shape)])


def _to_foxglove(name: str, value) -> Parameter:
    if isinstance(value, float):
        return Parameter(name, value=value, type=ParameterType.Float64)
    if isinstance(value, (list, tuple)) and value and all(isinstance(v, float) for v in value):
        return Parameter(name, value=list(value), type=ParameterType.Float64Array)
    if isinstance(value, tuple):
        value = list(value)
    return Parameter(name, value=value)


def _to_ros(name: str, parameter: Parameter) -> RosParameter:
    value = parameter.get_value()
    # The wire type decides, as the typed value of `ros2 param set` does: an integer sent for a
    # double parameter is refused by the node, not converted here.
    if parameter.type == ParameterType.Float64:
        value = float(value)
    elif parameter.type == ParameterType.Float64Array:
        value = [float(v) for v in value]
    return RosParameter(name, value=value)


class LiveView(Node):
    """The Foxglove server, the forwarding subscriptions, the scene and the parameter bridge.

    Parameters
    ----------
    host, port : str, int
        Where the WebSocket server listens (port 0: any free port, see :attr:`port`).
    description : RobotDescription, optional
        The rig; by default the installed ``flm_description`` URDF.
    parameter_nodes : sequence of str
        Node names whose parameters are exposed.
    scene_rate : float
        Most transforms per wall second.
    read_only : bool
        Default of the parameter ``read_only`` (:data:`PARAMETERS`): refuse the clients' sets.
    node_name : str
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 description: RobotDescription | None = None,
                 parameter_nodes=CONTROLLER_NODES, scene_rate: float = 30.0, batch: float = 0.02,
                 read_only: bool = False, node_name: str = 'live_view') -> None:
        super().__init__(node_name)
        _, descriptor = PARAMETERS['read_only']
        self.read_only = bool(self.declare_parameter('read_only', bool(read_only),
                                                     descriptor).value)
        if not scene_rate > 0.0:
            raise FlmUsageError(f'--scene-rate must be > 0, not {scene_rate!r}')
        if not 0.0 < batch <= 1.0:
            raise FlmUsageError(f'--batch must be within (0, 1] s, not {batch!r}')
        if description is None:
            try:
                description = RobotDescription.from_file(description_path())
            except (LookupError, OSError, ValueError) as error:  # not installed, or unreadable
                raise FlmUsageError(f'cannot read the flm_description URDF: {error}') from None
        self.description = description
        self._scene_period = 1.0 / scene_rate
        self._parameter_nodes = tuple(parameter_nodes)
        self._foxglove = foxglove.Context()
        self._topics = served_topics(self.get_namespace())
        self._channels = {
            topic: foxglove.Channel(topic, message_encoding='cdr', context=self._foxglove,
                                    schema=foxglove.Schema(name=type_name, encoding='ros2msg',
                                                           data=message_definition(type_name).encode()))
            for topic, type_name in self._topics.items()}
        self._state_topic = self.resolve_topic_name(TOPICS['joint_states'])
        self._shape_topic = self.resolve_topic_name(TOPICS['link_shape'])
        # A beam run's recent flm/live/link_shape: at the live rate (20 a sim second) 64 cover 3 sim
        # s of one topic running ahead of the other.
        self._link_shapes = ShapeHistory(kept=64)
        self._scene_channel = SceneUpdateChannel(self.resolve_topic_name(SCENE_TOPIC), context=self._foxglove)
        self._transforms_channel = FrameTransformsChannel(self.resolve_topic_name(TRANSFORMS_TOPIC),
                                                          context=self._foxglove)
        self._scene_ids = {self._scene_channel.id(), self._transforms_channel.id()}
        self._topic_of_channel = {channel.id(): topic for topic, channel in self._channels.items()}
        # Written by the server's threads, read by the executor's: guarded by _lock.
        self._lock = threading.Lock()
        self._watchers = collections.Counter()  # channel id -> clients subscribed
        self._forwarding = {}  # ROS topic -> rclpy subscription
        self._scene_wanted = False
        self._last_scene = -float('inf')
        self._last_visuals = -float('inf')
        self.forwarded = collections.Counter()  # ROS topic -> messages forwarded
        self._update = self.create_guard_condition(self._sync_subscriptions)
        self._taken_by_timer = _TakenByTimer()
        self.create_timer(batch, self._take_batch)
        # Parameters: one client per exposed node, values cached from its snapshot and its events.
        self._parameter_clients: dict[str, AsyncParameterClient] = {}
        self._present: set[str] = set()
        self._asked: dict[str, float] = {}  # node -> when its parameters were last asked for
        self._values: dict[str, dict[str, object]] = {}
        self.create_subscription(ParameterEvent, '/parameter_events', self._on_parameter_event,
                                 qos_profile(QosSpec(100)))
        self.create_timer(1.0, self._discover_nodes)
        self._malformed = _MalformedFrames()
        logging.getLogger(_MALFORMED_LOGGER).addFilter(self._malformed)
        self.create_timer(MALFORMED_REPORT_PERIOD, self._report_malformed)
        try:
            self._server = foxglove.start_server(
                name='flm live_view', host=host, port=port, capabilities=[Capability.Parameters],
                server_listener=self, context=self._foxglove)
        except Exception as error:  # the SDK raises a bare RuntimeError for a port in use
            raise FlmUsageError(f'cannot serve on {host}:{port}: {error}') from None
        if not self.read_only and not is_loopback(host):
            self.get_logger().warning(
                f'serving on {host}, not only this machine: anyone who reaches it can change the '
                "controllers' parameters; --read-only (-p read_only:=true) refuses their sets")
        self.get_logger().info(f'Foxglove server on ws://{host}:{self._server.port} '
                               f'({len(self._channels)} ROS topics, scene {SCENE_TOPIC})')

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    def destroy_node(self) -> None:
        """Stop the server, then the node."""
        self._server.stop()
        logging.getLogger(_MALFORMED_LOGGER).removeFilter(self._malformed)
        self._report_malformed()
        super().destroy_node()

    def _report_malformed(self) -> None:
        count = self._malformed.take()
        if count:
            self.get_logger().warning(f'{count} more malformed client frame(s) in the last '
                                      f'{MALFORMED_REPORT_PERIOD:g} s (each answered with an error '
                                      'status; not logged one by one)')

    # -- subscriptions follow the clients (server threads -> executor thread)

    def on_subscribe(self, client, channel) -> None:
        """A client subscribed to ``channel``: subscribe its topic (from the executor thread)."""
        with self._lock:
            self._watchers[channel.id] += 1
        self._update.trigger()

    def on_unsubscribe(self, client, channel) -> None:
        """A client left ``channel``: drop the topic once nobody watches it."""
        with self._lock:
            self._watchers[channel.id] -= 1
        self._update.trigger()

    def _sync_subscriptions(self) -> None:
        with self._lock:
            watched = {cid for cid, count in self._watchers.items() if count > 0}
        self._scene_wanted = bool(watched & self._scene_ids)
        wanted = {self._topic_of_channel[cid] for cid in watched if cid in self._topic_of_channel}
        if self._scene_wanted:
            wanted.update((self._state_topic, self._shape_topic))
            self._last_visuals = -float('inf')
        for topic in set(self._forwarding) - wanted:
            self.destroy_subscription(self._forwarding.pop(topic))
        for topic in wanted - set(self._forwarding):
            type_name = self._topics[topic]
            self._forwarding[topic] = self.create_subscription(
                _MESSAGE_CLASSES[type_name], source_topic(topic, type_name), _never_called,
                _subscription_qos(type_name), raw=True, callback_group=self._taken_by_timer,
                **hot_path_subscription())

    @property
    def subscribed_topics(self) -> set[str]:
        """The ROS topics subscribed now (the live copies for the per-sample topics)."""
        return {subscription.topic_name for subscription in self._forwarding.values()}

    def _take_batch(self) -> None:
        state = None
        for topic, subscription in self._forwarding.items():
            log = self._channels[topic].log
            newest = None
            count = 0
            with subscription.handle:
                while (taken := subscription.handle.take_message(subscription.msg_type, True)) is not None:
                    log(taken[0])
                    newest = taken[0]
                    count += 1
            self.forwarded[topic] += count
            if newest is not None and topic == self._state_topic:
                state = newest
            elif newest is not None and topic == self._shape_topic:
                self._take_shape(deserialize_message(newest, JointState))
        # after every topic of the batch: the shape taken with the state is drawn with it
        if state is not None and self._scene_wanted:
            now = time.monotonic()
            if now - self._last_scene >= self._scene_period:
                self._last_scene = now
                self._publish_scene(deserialize_message(state, JointState), now)

    def _take_shape(self, msg: JointState) -> None:
        q = list(msg.position)
        try:
            beam_bend_angles(self.description, q)
        except ValueError as error:  # not a beam's shape (a foreign writer): the scene goes without
            self.get_logger().warning(f'{self._shape_topic} not drawn: {error}', throttle_duration_sec=10.0)
            return
        self._link_shapes.add(nanoseconds_from_stamp(msg.header.stamp), q)

    def _publish_scene(self, msg: JointState, now: float) -> None:
        stamp = Timestamp(sec=msg.header.stamp.sec, nsec=msg.header.stamp.nanosec)
        if now - self._last_visuals >= _SCENE_RESEND:
            self._last_visuals = now
            self._scene_channel.log(scene_entities(self.description, stamp))
        shape = self._link_shapes.at_or_before(nanoseconds_from_stamp(msg.header.stamp))
        self._transforms_channel.log(frame_transforms(self.description, dict(zip(msg.name, msg.position)),
                                                      stamp, None if shape is None else shape[1]))

    # -- parameters

    def _discover_nodes(self) -> None:
        present = set()
        for name, namespace in self.get_node_names_and_namespaces():
            if name in self._parameter_nodes:
                present.add(namespace.rstrip('/') + '/' + name)
        now = time.monotonic()
        for node in present:
            if node not in self._parameter_clients:
                self._parameter_clients[node] = AsyncParameterClient(self, node)
            client = self._parameter_clients[node]
            with self._lock:
                known = node in self._values
            # A node is on the graph before its parameter services are matched, and a request
            # sent then is lost (under load the view never showed a node that came up after it):
            # ask once they are, and again while no answer has come.
            if (not known and client.services_are_ready()
                    and now - self._asked.get(node, -float('inf')) >= _ASK_AGAIN):
                self._asked[node] = now
                client.list_parameters(callback=partial(self._on_list, node))
        for node in self._present - present:
            self._asked.pop(node, None)
            with self._lock:  # a node that comes back is read again (its client is kept)
                self._values.pop(node, None)
        self._present = present

    def _on_list(self, node: str, future) -> None:
        result = future.result()
        client = self._parameter_clients.get(node)
        if result is None or client is None:
            return
        names = list(result.result.names)
        client.get_parameters(names, callback=partial(self._on_get, node, names))

    def _on_get(self, node: str, names: list[str], future) -> None:
        result = future.result()
        if result is None:
            return
        values = {name: parameter_value_to_python(value) for name, value in zip(names, result.values)}
        with self._lock:
            self._values.setdefault(node, {}).update(values)
        self._server.publish_parameter_values([_to_foxglove(f'{node}.{k}', v) for k, v in values.items()])

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        node = event.node
        with self._lock:
            if node not in self._values:
                return
            changed = {p.name: parameter_value_to_python(p.value)
                       for p in (*event.new_parameters, *event.changed_parameters)}
            self._values[node].update(changed)
            for p in event.deleted_parameters:
                self._values[node].pop(p.name, None)
        if changed:
            self._server.publish_parameter_values([_to_foxglove(f'{node}.{k}', v)
                                                   for k, v in changed.items()])

    def _split(self, name: str) -> tuple[str, str]:
        node, _, parameter = name.partition('.')
        return node, parameter

    def on_get_parameters(self, client, param_names, request_id=None) -> list[Parameter]:
        """The cached values of ``param_names`` (all exposed ones if empty)."""
        with self._lock:
            values = {f'{node}.{name}': value for node, table in self._values.items()
                      for name, value in table.items()}
        names = param_names or sorted(values)
        return [_to_foxglove(name, values[name]) for name in names if name in values]

    def on_set_parameters(self, client, parameters, request_id=None) -> list[Parameter]:
        """Set through each node's parameter service; refusals go back as error statuses.

        Read-only (:data:`PARAMETERS`): nothing is set, the refusal says why, the values stay.
        """
        if self.read_only:
            self._server.publish_status('live_view is read-only (read_only: true): parameter sets '
                                        'are refused; set them with flm param set',
                                        StatusLevel.Error, id=request_id)
            return self.on_get_parameters(client, [p.name for p in parameters])
        by_node = collections.defaultdict(list)
        for parameter in parameters:
            node, name = self._split(parameter.name)
            by_node[node].append((name, parameter))
        for node, items in by_node.items():
            ros_client = self._parameter_clients.get(node) if node in self._present else None
            if ros_client is None:
                self._server.publish_status(f'{node}: no such node among {sorted(self._present)}',
                                            StatusLevel.Error, id=request_id)
                continue
            try:
                ros_parameters = [_to_ros(name, parameter) for name, parameter in items]
            except (TypeError, ValueError) as error:
                self._server.publish_status(f'{node}: {error}', StatusLevel.Error, id=request_id)
                continue
            done = threading.Event()
            future = ros_client.set_parameters(ros_parameters, callback=lambda _future, done=done: done.set())
            if not done.wait(_SET_TIMEOUT) or future.result() is None:
                self._server.publish_status(f'{node}: no answer to the parameter set within '
                                            f'{_SET_TIMEOUT:g} s', StatusLevel.Error, id=request_id)
                continue
            for (name, _), ros_parameter, result in zip(items, ros_parameters, future.result().results):
                if result.successful:
                    with self._lock:
                        self._values.setdefault(node, {})[name] = ros_parameter.value
                else:
                    self._server.publish_status(f'{node}: {name}: {result.reason}', StatusLevel.Error,
                                                id=request_id)
        with self._lock:
            current = {f'{node}.{name}': value for node, table in self._values.items()
                       for name, value in table.items()}
        return [_to_foxglove(p.name, current[p.name]) for p in parameters if p.name in current]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='live_view', description=__doc__.splitlines()[0])
    parser.add_argument('--host', default=DEFAULT_HOST,
                        help=f'address to listen on (default {DEFAULT_HOST}: this machine only)')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT,
                        help=f'TCP port (default {DEFAULT_PORT}; 0: any free port)')
    parser.add_argument('--scene-rate', type=float, default=30.0, metavar='HZ',
                        help='most scene transforms per wall second (default 30)')
    parser.add_argument('--batch', type=float, default=0.02, metavar='S',
                        help='seconds between two takes of the queued messages (default 0.02)')
    parser.add_argument('--nice', type=int, default=19, metavar='N',
                        help='scheduling niceness added to this process (default 19, the lowest '
                             'priority: on a loaded machine the run gets the cores first, the view '
                             'drops samples); 0 keeps it')
    parser.add_argument('--read-only', action='store_true',
                        help="refuse the clients' parameter sets (the values are still shown); "
                             'the parameter read_only')
    parser.add_argument('--parameter-node', action='append', default=None, metavar='NAME',
                        help='node whose parameters are exposed (repeatable; default the controllers: '
                             + ', '.join(CONTROLLER_NODES) + ')')
    return parser


def main(args=None) -> int:
    """Entry point of ``ros2 run flm_bringup live_view``."""
    argv = list(sys.argv if args is None else args)
    parser = _parser()
    options = parser.parse_args(remove_ros_args(argv)[1:])
    if not 0 <= options.port <= 65535:
        parser.error(f'--port must be within 0-65535, not {options.port}')
    if not 0 <= options.nice <= 19:
        parser.error(f'--nice must be within 0-19, not {options.nice}')
    # Before rclpy and the server start their threads, which inherit it.
    os.nice(options.nice)
    try:
        factory = partial(LiveView, host=options.host, port=options.port, scene_rate=options.scene_rate,
                          batch=options.batch, read_only=options.read_only,
                          parameter_nodes=tuple(options.parameter_node or CONTROLLER_NODES))
        run_nodes([factory], argv, 'live_view')
    except FlmError as error:
        print(f'live_view: error: {error}', file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
