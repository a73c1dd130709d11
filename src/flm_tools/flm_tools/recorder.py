"""The ``recorder`` node: every flm topic, the configuration and the clock into an MCAP bag.

What it records
    Every topic under the node's ``flm/`` namespace found on the graph (checked every
    ``discovery_period``; the ``topics`` parameter narrows this set), plus the configuration and
    health topics analysis needs: ``flm/node_parameters`` (transient local, so the latched
    configuration of nodes started earlier arrives too), ``/parameter_events``, ``/rosout``,
    ``/diagnostics`` and ``/clock``. The data topics of the interface contract are subscribed at
    start-up, before their publishers exist, so a plant started after the recorder loses nothing.
    Other topics are subscribed when discovered, with rosbag2's QoS adaptation (reliable and
    transient local only if every publisher offers it).

How it writes
    Raw (serialized) subscriptions, written as received: ``log_time`` = the middleware's receive
    time (the node's ROS clock under ``use_sim_time``), ``publish_time`` = the publisher's source
    timestamp, the DDS publication sequence number as the MCAP sequence. Each callback drains its
    subscription's queue, so the executor's per-callback cost is paid once per burst.

Each sample once
    A lockstep plant re-sends the sample it waits on (``resend_period``; also once when ``flm run``
    resumes it, so every bag of a run had sample 0 twice on ``flm/joint_states`` and
    ``flm/measured_joint_states``), with its ``/clock``, and a controller or observer answers each
    copy alike. On a per-sample topic (``sensor_msgs/JointState``) and on ``/clock`` a message
    with the stamp and the bytes of the message just written on it is such a copy: it is counted
    (``resent``) and not written, so a foreign tool reads each sample once. A message with a
    new stamp is always written, and so is one that repeats the stamp with other content (not a
    copy: a second writer on the topic, say; counted in ``duplicate_stamps`` on
    ``flm/joint_states``). Bags written before this hold the copies; ``flm analyze`` still takes
    one row per stamp.

What a kill can lose
    The open chunk is closed (compressed and handed to the operating system) once its oldest
    message is ``0.75 * chunk_interval`` old, checked on every write and by a timer every
    ``chunk_interval / 4``: at any moment at most ``chunk_interval`` seconds (default 1 s) of
    received messages, one chunk, are held only in memory. SIGKILL loses those, plus what the
    middleware had received but the node had not yet taken; the file stays readable (see
    :class:`flm_tools.bag.BagReader`). SIGINT and SIGTERM finish the file (summary, footer).

Status
    A latched ``diagnostic_msgs/DiagnosticStatus`` on ``flm/recorder/status``
    (:mod:`flm_tools.recorder_status`): the bag's files, the nodes whose parameter snapshot it
    holds, per topic the publishers matched now and the messages written (and, per per-sample
    topic, the distinct samples and the stamp of the last). Published at
    once when a publisher is matched or lost or a snapshot arrives, every 0.2 s while the counts
    change, and when the bag is closed; ``flm run`` waits on it (never on the file) before it
    resumes the plant and before it stops the rig. It is not recorded.

The rig's 3D view
    Besides ``flm/joint_states`` it writes ``flm/rig_markers`` (``visualization_msgs/MarkerArray``,
    :mod:`flm_tools.scene_markers`): the rig drawn from the URDF at the samples that open each
    ``1 / scene_rate`` of sim time, with their stamps and log times, so that Foxglove's 3D panel
    (the shipped layout) and RViz show a bag as ``live_view`` shows the live rig. Not a topic of
    the graph: derived from the recorded joint states; ``scene_rate`` 0 leaves it out. For a
    beam link the plant's ``flm/live/link_shape`` (its modal coordinates at the live rate, the
    one live topic recorded: it has no per-sample original) bends the drawn link on the beam's
    deflected shape: while that topic has a writer, each drawing takes the newest modal
    coordinates stamped at or before it, waiting for those of its own stamp (another topic,
    drained in turn) until they, a later drawing or the bag's end come. A shape that is no beam's
    (more than 8 values, not finite) is recorded, not drawn, and said in a throttled warning.

Drops
    Lost-message events of the middleware and gaps in the header stamps of ``flm/joint_states``
    (a stamp step larger than 1.5 times the smallest step seen counts the missing samples) are
    counted, published at 1 Hz on ``/diagnostics`` (so the bag records them) and written in the
    ``flm_recorder_summary`` metadata record when the bag is closed.
"""

from __future__ import annotations

import importlib
import os
import select
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterEvent,
    ParameterType,
)
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from flm_core.errors import BagError, FlmError, FlmUsageError
from flm_ros_common.interface import DIAGNOSTICS_QOS_DEPTH, NAMESPACE, TOPICS, nanoseconds_from_stamp
from flm_ros_common.live import DisplayGrid
from flm_ros_common.ros_parameters import NODE_PARAMETERS_QOS, node_options
from flm_ros_common.startup import init_ros, stop_signals
from flm_tools.bag import RECORDER_METADATA, BagWriter, qos_profile_dict, stamp_from_cdr
from flm_tools.live_scene import RobotDescription, beam_bend_angles, description_path
from flm_tools.recorder_status import STATUS_TOPIC, RecorderStatus, split_path
from flm_tools.scene_markers import SCENE_TOPIC, SCENE_TYPE, rig_markers

__all__ = ['Recorder', 'RecorderStats', 'default_bag_path', 'split_path', 'publish_configuration',
           'main']

#: Types of the interface contract's topics (relative names), subscribed before discovery.
CONTRACT_TYPES = {name: ('rcl_interfaces/msg/ParameterEvent' if name == TOPICS['node_parameters']
                         else 'sensor_msgs/msg/JointState') for name in TOPICS.values()}
#: Absolute topics recorded whatever ``topics`` says.
EXTRA_TOPICS = ('/parameter_events', '/rosout', '/diagnostics', '/clock')
#: The type of /clock (one message per plant sample, as the per-sample topics).
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
#: Stamp gaps are counted on this topic (relative name).
GAP_TOPIC = TOPICS['joint_states']
#: One callback takes at most this many queued messages of a topic before yielding...
_DRAIN_LIMIT = 5000
#: ... this many from each topic in turn.
_DRAIN_BATCH = 100
#: Period (s, wall) of the status while its counts change.
_STATUS_PERIOD = 0.2
#: The status is latched: reliable, transient local, the newest only.
STATUS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Pause of the spin loop of ``main`` between wake-ups (s): batches ~2 ms of traffic per wake-up.
_BATCH_PERIOD = 0.002

_MESSAGE_CLASSES = {'sensor_msgs/msg/JointState': JointState,
                    'rcl_interfaces/msg/ParameterEvent': ParameterEvent}


def _message_class(type_name: str):
    cls = _MESSAGE_CLASSES.get(type_name)
    if cls is None:
        package, kind, name = type_name.split('/')
        cls = getattr(importlib.import_module(f'{package}.{kind}'), name)
        _MESSAGE_CLASSES[type_name] = cls
    return cls


def default_bag_path(directory: str | Path = 'bags', now: datetime | None = None) -> Path:
    """``<directory>/flm_<YYYYmmdd-HHMMSS>.mcap``, with ``_1``, ``_2``... if that exists."""
    stamp = (now or datetime.now()).strftime('%Y%m%d-%H%M%S')
    base = Path(directory) / f'flm_{stamp}'
    path, n = base.with_suffix('.mcap'), 0
    while path.exists() or split_path(path, 0).exists():
        n += 1
        path = Path(f'{base}_{n}.mcap')
    return path


def _graph_type_hash(publishers) -> str | None:
    """The ``RIHS01_...`` type hash the graph reports for a topic's publishers.

    None if no publisher reports a valid one (the writer then falls back to the installed type
    description, see :func:`flm_tools.bag.type_description_hash`).
    """
    for info in publishers:
        text = str(info.topic_type_hash)
        if text.startswith('RIHS'):
            return text
    return None


@dataclass
class RecorderStats:
    """Counters of one recording (all files of a split bag)."""

    messages: int = 0
    lost_events: int = 0
    stamp_gaps: int = 0
    #: Messages on flm/joint_states written with the stamp of the one before and other content.
    duplicate_stamps: int = 0
    #: Re-sent copies on the per-sample topics and /clock, received and not written.
    resent: int = 0
    files: int = 0
    chunks: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return dict(self.__dict__)


class _Entry:
    """A recorded topic: its subscription, channel and per-topic counters."""

    __slots__ = ('topic', 'type_name', 'msg_type', 'subscription', 'channel', 'count', 'matches',
                 'per_sample', 'stamped', 'samples', 'resent', 'gaps', 'last_stamp', 'last_data',
                 'min_step')

    def __init__(self, topic: str, type_name: str, msg_type, gaps: bool, live_only: bool = False) -> None:
        self.topic = topic
        self.type_name = type_name
        self.msg_type = msg_type
        self.subscription = None
        self.channel: int | None = None
        self.count = 0
        # Publishers matched since the subscription was made (the matched event's total_count):
        # unlike the current count it rises when a restarted publisher is matched even while
        # its killed predecessor still counts (until its lease runs out).
        self.matches = 0
        # A per-sample topic (a JointState per plant sample) counts its distinct samples. A message
        # that repeats the stamp and the bytes of the one just written (in order: one writer per
        # topic) is a re-send and is not written, only counted in `resent`; one with the same
        # stamp and other content is not a copy (a second writer, say) and is written.
        # A live-only topic (flm/live/link_shape) has a sample per display interval, not per plant
        # sample: its re-sends are told the same way, but it is not counted as a per-sample topic.
        self.per_sample = type_name == 'sensor_msgs/msg/JointState' and not live_only
        # /clock goes out with every sample too, re-sends included; its time is where a header's
        # stamp is (the first field), so copies are told the same way (not counted as samples).
        self.stamped = self.per_sample or live_only or type_name == CLOCK_TYPE
        self.samples = 0
        self.resent = 0
        self.gaps = gaps
        self.last_stamp: int | None = None
        self.last_data: bytes | None = None
        self.min_step: int | None = None


def _string_param(value: str, description: str) -> tuple:
    return value, ParameterDescriptor(type=ParameterType.PARAMETER_STRING, read_only=True,
                                      description=description)


def _double_param(value: float, low: float, high: float, description: str) -> tuple:
    return float(value), ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, read_only=True, description=description,
        floating_point_range=[FloatingPointRange(from_value=low, to_value=high, step=0.0)])


def _int_param(value: int, low: int, high: int, description: str) -> tuple:
    return int(value), ParameterDescriptor(
        type=ParameterType.PARAMETER_INTEGER, read_only=True, description=description,
        integer_range=[IntegerRange(from_value=low, to_value=high, step=0)])


#: name -> (default, descriptor). All read-only: they shape the file being written.
PARAMETERS = {
    'bag': _string_param('', "bag file (.mcap added if missing) or an existing directory; default "
                             "bags/flm_<timestamp>.mcap; an existing file is never overwritten"),
    'topics': (Parameter.Type.STRING_ARRAY, ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
        description='record only these topics (relative names resolve in the node namespace) '
                    'instead of every flm/ topic; flm/node_parameters, /parameter_events, '
                    '/rosout, /diagnostics and /clock are always recorded')),
    'max_duration': _double_param(0.0, 0.0, 1.0e7, 'start a new file after this much log time '
                                                    '(s); 0 = never'),
    'max_size': _int_param(0, 0, 2 ** 62, 'start a new file after this many bytes; 0 = never'),
    'chunk_interval': _double_param(1.0, 0.01, 60.0, 'longest time (s, wall) a received message '
                                                      'waits in memory before its chunk is '
                                                      'written: the loss bound on SIGKILL'),
    'chunk_size': _int_param(4 << 20, 1024, 1 << 30, 'a chunk is written once it holds this many '
                                                      'bytes (uncompressed)'),
    'compression': _string_param('zstd', 'chunk compression: zstd, lz4 or none'),
    'discovery_period': _double_param(0.5, 0.01, 60.0, 'how often the graph is searched for new '
                                                        'topics (s)'),
    'scene_rate': _double_param(20.0, 0.0, 10000.0, 'drawings of the rig per second of sim time '
                                'written to flm/rig_markers (visualization_msgs/MarkerArray, from '
                                'the URDF and flm/joint_states) for the 3D view of the bag; 0 = '
                                'none'),
    'qos_depth': _int_param(10000, 1, 1_000_000, 'history depth of the subscriptions: messages '
                                                 'the middleware holds while the node is busy'),
}


class RecorderConfigError(FlmUsageError):
    """A recorder parameter is invalid (exit code 2)."""


class Recorder(Node):
    """Records the flm graph into an MCAP bag (see the module docstring).

    Parameters
    ----------
    node_name : str
        Node name, ``recorder`` by default.
    **settings
        Any of :data:`PARAMETERS` (``bag=..., topics=[...], max_duration=...``); they become the
        parameters' values, as ``--ros-args -p`` would. Other keyword arguments go to
        :class:`rclpy.node.Node` (``context=...``, ``namespace=...``).

    Raises
    ------
    RecorderConfigError
        For an invalid parameter value.
    BagError
        If the bag cannot be created (exists, unwritable).
    """

    def __init__(self, node_name: str = 'recorder', **settings) -> None:
        super().__init__(node_name, **node_options(settings, PARAMETERS))
        values = {}
        for name, (default, descriptor) in PARAMETERS.items():
            values[name] = self.declare_parameter(name, default, descriptor).value
        self._config = self._validate(values)
        self.stats = RecorderStats()
        self._entries: dict[str, _Entry] = {}
        self._subscribed: list[_Entry] = []
        self._writer: BagWriter | None = None
        self._file_index = 0
        self._unflushed_since: float | None = None
        self._last_parameters: dict[str, tuple] = {}
        self._reported_sim_time: dict[str, float] = {}
        self._closing = False
        self._chunks_closed_files = 0
        self.bag_paths: list[Path] = []
        self._scene = self._scene_description()
        self._scene_grid = DisplayGrid(self._config['scene_rate']) if self._scene is not None else None
        self._scene_channel: int | None = None
        # A beam run's newest modal coordinates (stamp ns, q) and the one before, and a drawing
        # (stamp, joint state bytes, log time, publish time) waiting for those of its stamp.
        self._shape: tuple[int, list[float]] | None = None
        self._previous_shape: tuple[int, list[float]] | None = None
        self._held_scene: tuple | None = None
        prefix = self.get_namespace().rstrip('/') + '/'
        self._shape_topic = prefix + TOPICS['link_shape']
        self._scene_topic = prefix + SCENE_TOPIC
        self._flm_prefix = f'{prefix}{NAMESPACE}/'
        self._gap_topic = prefix + GAP_TOPIC
        self._node_parameters_topic = prefix + TOPICS['node_parameters']
        self._status_topic = prefix + STATUS_TOPIC
        self._status_pub = self.create_publisher(DiagnosticStatus, self._status_topic, STATUS_QOS)
        self._status_sent: tuple | None = None
        self._open_file()
        self._subscribe_known()
        self._discovery_timer = self.create_timer(self._config['discovery_period'], self._discover)
        self._flush_timer = self.create_timer(self._config['chunk_interval'] / 4.0,
                                              self._flush_if_due)
        self._diagnostics = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS_DEPTH)
        self._diagnostics_timer = self.create_timer(1.0, self._publish_diagnostics)
        self._status_timer = self.create_timer(_STATUS_PERIOD, self._publish_status_if_changed)
        # Like every flm node, its configuration goes out latched (and so into its own bag).
        publish_configuration(self)
        self._discover()
        self.publish_status()
        self.get_logger().info(f'recording to {self.bag_path}')

    # -- configuration

    def _validate(self, values: dict) -> dict:
        if values['compression'] not in ('zstd', 'lz4', 'none'):
            raise RecorderConfigError(f"parameter 'compression' = {values['compression']!r} must "
                                      'be zstd, lz4 or none')
        topics = values['topics'] or []
        resolved = []
        for topic in topics:
            if not topic or not all(c.isalnum() or c in '_/~' for c in topic):
                raise RecorderConfigError(f"parameter 'topics' has an invalid topic name {topic!r}")
            resolved.append(topic if topic.startswith('/') else
                            self.get_namespace().rstrip('/') + '/' + topic)
        values['topics'] = resolved
        bag = values['bag']
        if not bag:
            path = default_bag_path()
        else:
            path = Path(bag).expanduser()
            if path.is_dir():
                path = default_bag_path(path)
            elif path.suffix != '.mcap':
                path = path.with_name(path.name + '.mcap')
        values['path'] = path
        values['split'] = values['max_duration'] > 0.0 or values['max_size'] > 0
        return values

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: type}`` of the topics subscribed so far."""
        return {e.topic: e.type_name for e in self._subscribed}

    def topics_recorded(self, topic: str) -> int:
        """Messages of ``topic`` written so far (all files)."""
        entry = self._entries.get(topic)
        return entry.count if entry is not None else 0

    @property
    def bag_path(self) -> Path:
        """The file being written now."""
        return self._writer.path if self._writer is not None else self._config['path']

    # -- files

    def _open_file(self) -> None:
        config = self._config
        path = (split_path(config['path'], self._file_index) if config['split'] else config['path'])
        self._writer = BagWriter(path, chunk_size=config['chunk_size'],
                                 compression=config['compression'])
        self.bag_paths.append(path)
        self.stats.files += 1
        self._unflushed_since = None
        self._writer.add_metadata(RECORDER_METADATA, {
            'node': self.get_fully_qualified_name(),
            'started': datetime.now().astimezone().isoformat(timespec='seconds'),
            'file_index': self._file_index,
            'topics': ','.join(config['topics']) or f'{self._flm_prefix}*',
            'chunk_interval': config['chunk_interval'],
            'use_sim_time': self.get_parameter('use_sim_time').value,
        })
        for entry in self._entries.values():
            entry.channel = None
        self._scene_channel = None
        # Each file of a split bag carries the latest configuration of every node.
        entry = self._entries.get(self._node_parameters_topic)
        if entry is not None and self._last_parameters:
            now = self._now_ns()
            for data, publish_time in self._last_parameters.values():
                self._writer.write(self._channel_for(entry), now, publish_time, data)

    def _channel_for(self, entry: _Entry) -> int:
        """The topic's channel in the current file, registered at its first message.

        Registering late (not at subscription) lets the channel carry the QoS its publishers
        offer, which only exist once a message has arrived.
        """
        if entry.channel is None:
            try:
                publishers = self.get_publishers_info_by_topic(entry.topic)
            except Exception:  # graph queries fail once the context is shut down
                publishers = []
            offers = [qos_profile_dict(info.qos_profile) for info in publishers]
            entry.channel = self._writer.add_topic(entry.topic, entry.type_name, offers,
                                                   type_hash=_graph_type_hash(publishers))
        return entry.channel

    def _rotate(self) -> None:
        self._close_file()
        self._file_index += 1
        self._open_file()
        self.get_logger().info(f'split: now recording to {self.bag_path}')

    def _close_file(self) -> None:
        writer = self._writer
        if writer is None or writer.closed:
            return
        self._draw_held_scene(self._shape)
        self.stats.chunks = (self._chunks_closed_files + writer.chunks_flushed
                             + (1 if writer.unflushed_messages else 0))
        writer.add_metadata('flm_recorder_summary', {
            **self.stats.as_dict(),
            'file_messages': writer.message_count,
            'topics': ','.join(sorted(writer.topics)),
        })
        writer.close()
        self._chunks_closed_files += writer.chunks_flushed
        self.stats.chunks = self._chunks_closed_files

    def close(self, report: bool = True) -> None:
        """Finish the bag (summary and footer); idempotent, safe after the context shut down.

        Parameters
        ----------
        report : bool
            Publish the final status (the closed files) once the bag is finished. ``False`` when
            nobody is left to read it and publishing could wait on a dead peer (:func:`main`).
        """
        if self._closing:
            return
        self._closing = True
        self._close_file()
        if report:
            self.publish_status()

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()

    # -- subscriptions

    def _wanted(self, topic: str) -> bool:
        if topic in EXTRA_TOPICS or topic == self._node_parameters_topic:
            return True
        if topic == self._status_topic:
            return False  # our own report, not part of the run
        if topic == self._scene_topic and self._scene is not None:
            return False  # drawn here from the joint states (a replay publishes a bag's drawing)
        if self._config['topics']:
            return topic in self._config['topics']
        if topic == self._shape_topic:
            return True  # a live topic with no per-sample original: the beam's drawing needs it
        # not the viewers' copies (flm/live/*) of samples the bag has (flm_ros_common.live)
        return topic.startswith(self._flm_prefix) and not topic.startswith(self._flm_prefix + 'live/')

    def _subscribe_known(self) -> None:
        prefix = self.get_namespace().rstrip('/') + '/'
        for relative, type_name in CONTRACT_TYPES.items():
            topic = prefix + relative
            if self._wanted(topic):
                self._subscribe(topic, type_name, None)

    def _contract_qos(self, topic: str) -> QoSProfile:
        depth = self._config['qos_depth']
        durability = (DurabilityPolicy.TRANSIENT_LOCAL if topic == self._node_parameters_topic
                      else DurabilityPolicy.VOLATILE)
        # The live topics are best effort (a reliable reader would match no live writer).
        reliability = (ReliabilityPolicy.BEST_EFFORT if topic == self._shape_topic
                       else ReliabilityPolicy.RELIABLE)
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                          durability=durability)

    def _adapted_qos(self, offers) -> QoSProfile:
        """rosbag2's ``adapt_request_to_offers``: the strongest QoS every publisher offers."""
        reliable = all(o.qos_profile.reliability == ReliabilityPolicy.RELIABLE for o in offers)
        latched = all(o.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self._config['qos_depth'],
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    def _subscribe(self, topic: str, type_name: str, offers) -> None:
        try:
            msg_type = _message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f'not recording {topic}: type {type_name} is not installed')
            self._entries[topic] = _Entry(topic, type_name, None, False)
            return
        qos = self._contract_qos(topic) if offers is None else self._adapted_qos(offers)
        entry = _Entry(topic, type_name, msg_type, topic == self._gap_topic, topic == self._shape_topic)
        self._entries[topic] = entry

        def on_message(data, info, entry=entry):
            self._on_message(entry, data, info)

        def on_lost(status, entry=entry):
            self.stats.lost_events += status.total_count_change
            self.get_logger().warning(f'{status.total_count_change} messages lost on '
                                      f'{entry.topic} (middleware report)')

        def on_matched(status, entry=entry):
            entry.matches = status.total_count
            self.publish_status()

        entry.subscription = self.create_subscription(
            msg_type, topic, on_message, qos, raw=True,
            event_callbacks=SubscriptionEventCallbacks(message_lost=on_lost, matched=on_matched))
        self._subscribed.append(entry)
        self.get_logger().info(f'recording {topic} [{type_name}]')

    def _discover(self) -> None:
        try:
            graph = self.get_topic_names_and_types()
        except Exception:  # the context is going away
            return
        for topic, types in graph:
            if topic in self._entries or not self._wanted(topic):
                continue
            if len(types) != 1:
                self.get_logger().warning(f'not recording {topic}: it has several types {types}')
                self._entries[topic] = _Entry(topic, '', None, False)
                continue
            offers = self.get_publishers_info_by_topic(topic)
            if not offers:
                continue  # only subscribers so far: wait for a publisher to learn its QoS
            self._subscribe(topic, types[0], offers)

    # -- writing

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_message(self, entry: _Entry, data: bytes, info: dict) -> None:
        now = self._now_ns() if self.get_clock().ros_time_is_active else None
        self._write(entry, data, info, now)
        self.drain(now)

    def drain(self, now: int | None = None) -> int:
        """Take and write every message queued on any subscription; return how many.

        Called by each subscription callback: one wake-up of the executor then serves every
        topic, which is what lets a Python node keep up with thousands of messages a second.
        ``now`` is the log time to use under sim time (by default the clock's now); on the
        wall clock each message's receive time is its log time.
        """
        if now is None and self.get_clock().ros_time_is_active:
            now = self._now_ns()
        total = 0
        pending = list(self._subscribed)
        # Round robin in small batches: after a stall no topic waits behind another's backlog
        # (each topic's queue is bounded by the publisher's history, not only ours).
        for _ in range(_DRAIN_LIMIT // _DRAIN_BATCH):
            still = []
            for entry in pending:
                handle = entry.subscription.handle
                msg_type = entry.msg_type
                for _ in range(_DRAIN_BATCH):
                    with handle:
                        taken = handle.take_message(msg_type, True)
                    if taken is None:
                        break
                    self._write(entry, taken[0], taken[1], now)
                    total += 1
                else:
                    still.append(entry)
            if not still:
                break
            pending = still
        return total

    def _write(self, entry: _Entry, data: bytes, info: dict, now: int | None) -> None:
        writer = self._writer
        if writer is None or writer.closed:
            return
        stamp = previous = None
        if entry.stamped:
            stamp = stamp_from_cdr(data)
            previous = entry.last_stamp
            if stamp is not None and stamp == previous and data == entry.last_data:
                # A re-send (the lockstep plant's copy of the sample it waits on, or an answer to
                # that copy): the bag holds each sample once, so a reader needs no de-duplication.
                entry.resent += 1
                self.stats.resent += 1
                return
        channel = entry.channel if entry.channel is not None else self._channel_for(entry)
        log_time = info['received_timestamp'] if now is None else now
        writer.write(channel, log_time, info['source_timestamp'], data,
                     info.get('publication_sequence_number') or 0)
        entry.count += 1
        self.stats.messages += 1
        if entry.stamped:
            entry.last_data = data
            if stamp is not None:
                entry.last_stamp = stamp
        if entry.per_sample:
            if stamp is None or stamp != previous:
                entry.samples += 1
            if stamp is not None and entry.gaps:
                # a second message of the stamp just written is drawn once
                if self._scene is not None and stamp != previous:
                    self._draw_scene(stamp, data, log_time, info['source_timestamp'])
                self._count_gaps(entry, previous, stamp)
        if entry.topic == self._shape_topic and self._scene is not None:
            self._remember_shape(data)
        if entry.topic == self._node_parameters_topic:
            self._remember_parameters(data, info['source_timestamp'])
        elif entry.topic == '/diagnostics':
            self._remember_report(data)
        if self._unflushed_since is None:
            self._unflushed_since = time.monotonic()
        elif not writer.unflushed_messages:
            self._unflushed_since = None  # the writer closed a full chunk itself
        elif time.monotonic() - self._unflushed_since >= 0.75 * self._config['chunk_interval']:
            self._flush()
        if self._config['split'] and self._split_due(writer):
            self._rotate()

    def _scene_description(self) -> RobotDescription | None:
        if self._config['scene_rate'] == 0.0:
            return None
        try:
            return RobotDescription.from_file(description_path())
        except (LookupError, OSError, ValueError, SyntaxError) as error:  # missing or broken URDF
            self.get_logger().warning(f'no {SCENE_TOPIC} in this bag: the robot description cannot '
                                      f'be read ({error})')
            return None

    def _draw_scene(self, stamp: int, data: bytes, log_time: int, publish_time: int) -> None:
        """Write the rig drawn at this joint state (stamped ``stamp`` ns) if it opens a
        ``1 / scene_rate`` interval (:mod:`flm_tools.scene_markers`).
        """
        if not self._scene_grid.due(stamp):
            return
        self._draw_held_scene(self._shape)
        shapes = self._entries.get(self._shape_topic)
        beam = self._shape is not None or (shapes is not None and shapes.matches > 0)
        if beam and (self._shape is None or self._shape[0] < stamp):
            # A beam run: this instant's modal coordinates may still be queued on their topic.
            self._held_scene = (stamp, data, log_time, publish_time)
            return
        self._write_scene(stamp, data, log_time, publish_time, self._shape)

    def _remember_shape(self, data: bytes) -> None:
        try:
            msg = deserialize_message(data, JointState)
        except Exception as error:  # the shape is written; only the drawing goes without it
            self.get_logger().warning(f'unreadable {self._shape_topic}: {error}', throttle_duration_sec=10.0)
            return
        shape = (nanoseconds_from_stamp(msg.header.stamp), list(msg.position))
        try:
            beam_bend_angles(self._scene, shape[1])
        except ValueError as error:  # not a beam's shape (a foreign writer): drawn without it
            self.get_logger().warning(f'{self._shape_topic} at stamp {shape[0]} ns not drawn: {error}',
                                      throttle_duration_sec=10.0)
            return
        if self._shape is not None and shape[0] < self._shape[0]:
            # The plant was reset (sim time starts over): what waits is drawn with the old run's.
            self._draw_held_scene(self._shape)
            self._previous_shape = None
        else:
            self._previous_shape = self._shape
        self._shape = shape
        if self._held_scene is not None and shape[0] >= self._held_scene[0]:
            self._draw_held_scene(shape if shape[0] == self._held_scene[0] else self._previous_shape)

    def _draw_held_scene(self, shape) -> None:
        """Write the drawing that waited for its modal coordinates, with ``shape``'s."""
        if self._held_scene is not None:
            held, self._held_scene = self._held_scene, None
            self._write_scene(*held, shape)

    def _write_scene(self, stamp: int, data: bytes, log_time: int, publish_time: int, shape) -> None:
        try:
            state = deserialize_message(data, JointState)
            markers = rig_markers(self._scene, dict(zip(state.name, state.position)), state.header.stamp,
                                  None if shape is None else shape[1])
        except Exception as error:  # a drawing never costs the recording: the state is written
            self.get_logger().warning(f'no drawing of the rig at stamp {stamp} ns: {error}',
                                      throttle_duration_sec=10.0)
            return
        if self._scene_channel is None:
            self._scene_channel = self._writer.add_topic(self._scene_topic, SCENE_TYPE)
        self._writer.write(self._scene_channel, log_time, publish_time, serialize_message(markers))
        self.stats.messages += 1

    def _split_due(self, writer: BagWriter) -> bool:
        config = self._config
        if config['max_size'] and writer.size >= config['max_size']:
            return True
        if config['max_duration'] and writer.first_log_time is not None:
            return writer.last_log_time - writer.first_log_time >= config['max_duration'] * 1e9
        return False

    def _count_gaps(self, entry: _Entry, last: int | None, stamp: int) -> None:
        if last is None:
            return
        step = stamp - last
        if step < 0:
            return  # the plant was reset: time starts again
        if step == 0:
            self.stats.duplicate_stamps += 1
            return
        if entry.min_step is None or step < entry.min_step:
            entry.min_step = step
        if step > 1.5 * entry.min_step:
            self.stats.stamp_gaps += round(step / entry.min_step) - 1

    def _remember_parameters(self, data: bytes, publish_time: int) -> None:
        # The node name is the second field of ParameterEvent, after the stamp (8 bytes).
        try:
            length = int.from_bytes(data[12:16], 'little')
            node = data[16:16 + length].rstrip(b'\0').decode('utf-8')
        except UnicodeDecodeError:
            return
        new = node not in self._last_parameters
        self._last_parameters[node] = (bytes(data), publish_time)
        if new:
            self.publish_status()

    def _remember_report(self, data: bytes) -> None:
        # A few reports a second: decoding them costs nothing beside the per-sample topics.
        for status in deserialize_message(data, DiagnosticArray).status:
            for value in status.values:
                if value.key == 'sim_time':
                    try:
                        sim_time = float(value.value)
                    except ValueError:
                        break
                    if sim_time > self._reported_sim_time.get(status.name, -1.0):
                        self._reported_sim_time[status.name] = sim_time
                    break

    def _flush(self) -> None:
        writer = self._writer
        if writer is None or writer.closed:
            return
        writer.flush()
        self._unflushed_since = None

    def _flush_if_due(self) -> None:
        if (self._unflushed_since is not None
                and time.monotonic() - self._unflushed_since >= 0.75 * self._config['chunk_interval']):
            self._flush()

    # -- health

    def diagnostic_status(self) -> DiagnosticStatus:
        """The recorder's counters as a ``DiagnosticStatus`` (WARN once anything was lost)."""
        stats = self.stats
        if self._writer is not None and not self._writer.closed:
            stats.chunks = self._chunks_closed_files + self._writer.chunks_flushed
        lost = stats.lost_events + stats.stamp_gaps
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
            name=f'{self.get_name()}: bag', hardware_id=str(self.bag_path),
            message=f'{lost} messages lost' if lost else 'recording')
        values = {**stats.as_dict(), 'topics': len(self._subscribed),
                  'file': str(self.bag_path),
                  'bytes': self._writer.size if self._writer is not None else 0}
        values.update({f'messages {e.topic}': e.count for e in self._subscribed})
        values.update({f'samples {e.topic}': e.samples for e in self._subscribed if e.per_sample})
        values.update({f'resent {e.topic}': e.resent for e in self._subscribed if e.resent})
        values.update({f'stamp {e.topic}': e.last_stamp for e in self._subscribed
                       if e.per_sample and e.last_stamp is not None})
        values.update({f'matches {e.topic}': e.matches for e in self._subscribed})
        values.update({f'sim_time {name}': t for name, t in self._reported_sim_time.items()})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return status

    def status(self) -> RecorderStatus:
        """What the recorder holds now (:mod:`flm_tools.recorder_status`)."""
        publishers = {}
        for entry in self._subscribed:
            try:
                publishers[entry.topic] = entry.subscription.get_publisher_count()
            except Exception:  # the context is going away
                publishers[entry.topic] = 0
        closed = self._writer is None or self._writer.closed
        return RecorderStatus(
            state='closed' if closed else 'recording', bag=str(self.bag_path),
            files=list(self.bag_paths), parameters=frozenset(self._last_parameters),
            messages=self.stats.messages, publishers=publishers,
            matches={e.topic: e.matches for e in self._subscribed},
            topic_messages={e.topic: e.count for e in self._subscribed},
            topic_samples={e.topic: e.samples for e in self._subscribed if e.per_sample},
            topic_stamps={e.topic: e.last_stamp for e in self._subscribed
                          if e.per_sample and e.last_stamp is not None},
            reported_sim_time=dict(self._reported_sim_time))

    def publish_status(self) -> None:
        """Publish :meth:`status` on ``flm/recorder/status`` (latched)."""
        status = self.status()
        values = status.to_values()
        self._status_sent = tuple(values)
        message = DiagnosticStatus(
            level=DiagnosticStatus.OK, name=self.get_fully_qualified_name(),
            hardware_id=status.bag, message=status.state,
            values=[KeyValue(key=k, value=v) for k, v in values])
        try:
            self._status_pub.publish(message)
        except Exception:  # the context is shut down: nobody to tell
            pass

    def _publish_status_if_changed(self) -> None:
        if tuple(self.status().to_values()) != self._status_sent:
            self.publish_status()

    def _publish_diagnostics(self) -> None:
        array = DiagnosticArray(status=[self.diagnostic_status()])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)


def publish_configuration(node: Node) -> None:
    """Publish every parameter of ``node`` on ``flm/node_parameters`` (latched), as flm nodes do."""
    publisher = node.create_publisher(ParameterEvent, TOPICS['node_parameters'],
                                      NODE_PARAMETERS_QOS)
    event = ParameterEvent(node=node.get_fully_qualified_name())
    event.stamp = node.get_clock().now().to_msg()
    for name in sorted(node.list_parameters([], 0).names):
        try:
            event.new_parameters.append(node.get_parameter(name).to_parameter_msg())
        except ParameterUninitializedException:
            pass  # a string list left unset (``topics``): nothing to report
    publisher.publish(event)


def main(args=None) -> int:
    """Entry point of ``ros2 run flm_bringup recorder``.

    As in every flm executable (:func:`flm_ros_common.startup.stop_signals`), SIGINT and SIGTERM
    only set a flag that the spin loop checks every 0.1 s: rclpy's own handlers shut the context
    down and raise ``KeyboardInterrupt`` asynchronously, which could land inside the code that
    finishes the file. Here the context is still up when the loop ends, so the messages the
    middleware has received but the node not yet taken are written too; then the bag is closed
    outside any signal handler, and further signals during the close only ask again.

    A recorder whose launcher has died (``flm run`` killed: the kernel's ``PR_SET_PDEATHSIG``
    SIGTERM, the plant and controller SIGKILLed with it) finishes the bag and leaves without
    tearing down DDS (``os._exit``). A process SIGKILLed while it held the mutex of another's
    Fast DDS shared-memory port leaves it locked, and a publish or the participant's teardown
    waits on that lock (gdb: ``interprocess_mutex::lock`` under ``Port::try_push`` and under
    ``SharedMemChannelResource::release``). Measured beside a full ``make test``: of 67 such
    kills, 6 kept the recorder 1.0 to 4.5 s after its bag was complete (4 past the 2 s in which
    a killed run's nodes must be gone; 4 ended in a segfault in ``destroy_node``); leaving this
    way, 25 of 25 were gone within 0.16 s. Nobody is left to read its last status or see its
    participant leave; the killed peers' participants linger as long.
    """
    launcher = os.getppid()
    # Readable once the launcher has exited (a zombie too): getppid() is no test, since a killed
    # launcher's exiting threads adopt its children before the last one is gone.
    launcher_fd = os.pidfd_open(launcher) if hasattr(os, 'pidfd_open') else None
    try:
        init_ros(args, signal_handler_options=SignalHandlerOptions.NO)
    except FlmError as error:
        print(f'recorder: error: {error}', file=sys.stderr)
        return 2
    with stop_signals() as stop:
        recorder = None
        executor = SingleThreadedExecutor()
        code = 0
        write_error = None
        try:
            recorder = Recorder()
            executor.add_node(recorder)
            while not stop and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
                # Let messages pile up for a moment: the next wake-up drains them all at once.
                time.sleep(_BATCH_PERIOD)
        except ExternalShutdownException:
            pass
        except (BagError, RecorderConfigError) as error:
            print(f'recorder: error: {error}', file=sys.stderr)
            code = 2
        except OSError as error:
            # Disk full, file system gone read-only, quota: the bag holds what its closed chunks
            # hold (readable, flm analyze warns it is truncated); say so once, no traceback.
            write_error = error
            code = 2
        finally:
            if recorder is not None and write_error is None:
                # What the middleware already holds goes into the bag too (a lagging recorder
                # would otherwise drop its backlog on Ctrl-C); at most 1 s, so that a recorder
                # whose flm run was killed is gone within 2 s (ci-g: 5 s of backlog outlived it).
                deadline = time.monotonic() + 1.0
                while rclpy.ok() and time.monotonic() < deadline and recorder.drain():
                    pass
            # The launcher's death sends SIGTERM: then give its exit a moment to complete.
            orphaned = launcher_fd is not None and bool(
                select.select([launcher_fd], [], [], 0.5 if signal.SIGTERM in stop else 0.0)[0])
            if recorder is not None:
                executor.remove_node(recorder)
                try:
                    if orphaned:
                        recorder.close(report=False)
                    else:
                        recorder.destroy_node()
                except OSError as error:  # the summary did not fit either
                    write_error = write_error or error
                    code = 2
                paths = ', '.join(map(str, recorder.bag_paths))
                if write_error is not None:
                    print(f'recorder: error: cannot write {paths}: {write_error.strerror or write_error} '
                          f'(after {recorder.stats.messages} messages; the bag keeps the chunks written '
                          'before)', file=sys.stderr)
                else:
                    print(f'recorder: wrote {paths} ({recorder.stats.messages} messages)',
                          file=sys.stderr)
            if orphaned:
                print(f'recorder: its launcher (pid {launcher}) is gone; leaving without tearing '
                      'down DDS', file=sys.stderr)
                sys.stderr.flush()
                sys.stdout.flush()
                os._exit(code)
            executor.shutdown(timeout_sec=1.0)
            rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
