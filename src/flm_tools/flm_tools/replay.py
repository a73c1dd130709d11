"""The ``replay`` node: publish a bag's messages again with their recorded timing.

Messages are published in log-time order, message ``i`` at ``(log_time_i - log_time_first) /
rate`` seconds of wall time after playback started, as the CDR bytes that were recorded (no
decoding), on the recorded topic names, with the QoS the recorded publishers offered (reliability
and durability; depth at least 1000). ``/clock`` is replayed like any other topic (the plant
recorded it), so nodes with ``use_sim_time`` follow the bag's simulated time. ``/rosout`` and
``/parameter_events`` are left out unless named in ``topics``: replayed they would pass the
recorded nodes' logs and parameter changes off as the live graph's.

Parameters (all read-only): ``bag`` (the file), ``rate`` (speed factor), ``loop`` (start over at
the end), ``topics`` (only these; relative names are taken as ``/name``), ``start`` (skip the
first seconds of log time), ``clock`` (replay ``/clock`` even when ``topics`` leaves it out),
``delay`` (seconds to wait before the first message, so that subscribers can match: DDS
discovery takes a moment and what is published before it is lost to them).

A bag of a controller without ``publish_internals`` has no ``flm/reference`` and no
``flm/controller_state``; the replay publishes them recomputed (:func:`recomputed_internals`,
the law replayed by :func:`flm_tools.analysis.analyze_runs`), each right after the recorded
``flm/voltage_command`` with the same stamp, so a Foxglove layout or ``ros2 topic echo`` sees them
as in a bag that has them, for every run of a bag with plant resets (each analysed on its own);
only samples whose values are known are published.

``flm replay BAG`` runs the same node (:mod:`flm_tools.commands.replay`).
"""

from __future__ import annotations

import dataclasses
import importlib
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, KeyValue
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState

from flm_core.errors import BagError, FlmError, FlmUsageError
from flm_ros_common.interface import (
    CONTROLLER_STATE_NAMES,
    REFERENCE_NAMES,
    TOPIC_SPECS,
    TOPICS,
    UNNAMED_NODE,
    QosSpec,
    named_values_message,
    stamp_from_nanoseconds,
)
from flm_ros_common.live import LIVE_RATE_SPEC, LiveCopy
from flm_ros_common.qos import qos_profile
from flm_ros_common.ros_parameters import descriptor_for, node_options
from flm_ros_common.startup import init_ros, stop_signals
from flm_tools.alignment import starts_run
from flm_tools.analysis import analyze_runs
from flm_tools.bag import BagMessage, read_bag, stamp_from_cdr
from flm_tools.recorder import publish_configuration

__all__ = ['Replay', 'ReplayPlan', 'plan_replay', 'recomputed_internals', 'schedule', 'live_rig',
           'parameter_range', 'main']

#: The sim clock's topic (absolute).
CLOCK_TOPIC = TOPIC_SPECS['clock'].name

#: Left out of a replay unless asked for by name (see the module docstring).
_HIDDEN_BY_DEFAULT = ('/rosout', '/parameter_events')
#: Timer period of the playback loop (s): messages go out at most this late.
_TICK = 0.001


class ReplayConfigError(FlmUsageError):
    """A replay parameter is invalid (exit code 2)."""


@dataclass
class ReplayPlan:
    """What a replay publishes: messages in log-time order and their offsets (ns, at rate 1)."""

    messages: list[BagMessage]
    offsets: list[int]
    topics: dict[str, str]
    warning: str | None = None

    @property
    def duration(self) -> float:
        """Log time covered (s, at rate 1)."""
        return self.offsets[-1] * 1e-9 if self.offsets else 0.0


def _absolute(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def plan_replay(path, topics=None, start: float = 0.0, clock: bool = True) -> ReplayPlan:
    """Read a bag and select what to replay.

    Parameters
    ----------
    path : str or Path
        The bag: a file, a rosbag2-style folder or a split recording
        (:func:`flm_tools.bag.open_bag`), replayed as one.
    topics : iterable of str, optional
        Only these topics (``flm/joint_states`` and ``/flm/joint_states`` are the same);
        default every ROS 2 topic except ``/rosout`` and ``/parameter_events``.
    start : float
        Skip messages in the first ``start`` seconds of the bag's log time.
    clock : bool
        Add ``/clock`` (if recorded) even when ``topics`` does not list it.

    Returns
    -------
    ReplayPlan

    Raises
    ------
    BagError
        If the bag is unreadable, has no CDR messages to replay, a requested topic is not in
        it, or ``start`` is past its end.
    """
    if start < 0.0:
        raise ReplayConfigError(f'start {start!r} must be >= 0 s')
    bag = read_bag(path, log_time_order=True)
    ros_topics = {c.topic: c.schema_name for c in bag.channels.values() if c.is_ros2}
    if not ros_topics:
        raise BagError(f'{bag.path} has no ROS 2 (CDR) channels to replay'
                       + (f" (found {', '.join(sorted(bag.topics))})" if bag.topics else ''))
    command, recomputable = _recomputable(ros_topics)
    if topics:
        chosen = {_absolute(t) for t in topics}
        unknown = sorted(chosen - set(ros_topics) - set(recomputable))
        if unknown:
            raise BagError(f"{bag.path} has no topic {', '.join(unknown)}; it has "
                           f"{', '.join(sorted(ros_topics))}")
        if clock and CLOCK_TOPIC in ros_topics:
            chosen.add(CLOCK_TOPIC)
    else:
        chosen = {t for t in ros_topics if t not in _HIDDEN_BY_DEFAULT}
    # Recomputed: when asked for by name, or beside the commands they belong to.
    wanted = {t for t in recomputable if t in chosen or command in chosen}
    messages = [m for m in bag.messages if m.channel.topic in chosen and m.channel.is_ros2]
    note = ''
    if wanted:
        added, note = recomputed_internals(path, bag.messages, command, wanted)
        # stable: each after the command it belongs to
        messages = sorted(messages + added, key=lambda m: m.log_time)
        chosen = (chosen - wanted) | {m.channel.topic for m in added}
        ros_topics.update(recomputable)
    if not messages:
        raise BagError(f'{bag.path} has no messages on {", ".join(sorted(chosen))}')
    first = messages[0].log_time
    begin = first + round(start * 1e9)
    messages = [m for m in messages if m.log_time >= begin]
    if not messages:
        span = (bag.messages[-1].log_time - first) * 1e-9 if bag.messages else 0.0
        raise BagError(f'start {start:g} s is past the end of {bag.path} ({span:.3f} s of log time)')
    offsets = [m.log_time - begin for m in messages]
    warning = '; '.join(filter(None, (bag.warning, note))) or None
    return ReplayPlan(messages, offsets, {t: ros_topics[t] for t in sorted(chosen)}, warning)


def _recomputable(recorded) -> tuple[str | None, dict]:
    """The one rig's ``flm/voltage_command`` topic of a bag without its ``flm/reference`` and
    ``flm/controller_state``, and those two topics' ``{name: type}`` (``(None, {})`` otherwise).
    """
    ending = f"/{TOPICS['voltage_command']}"
    commands = [topic for topic in recorded if topic.endswith(ending)]
    if len(commands) != 1:
        return None, {}
    prefix = commands[0][:-len(ending)]
    topics = {f'{prefix}/{TOPICS[role]}': 'sensor_msgs/msg/JointState'
              for role in ('reference', 'controller_state')}
    if set(topics) & set(recorded):
        return None, {}
    return commands[0], topics


def recomputed_internals(path, messages: list[BagMessage], command: str, topics):
    """``(messages, note)``: the recomputed ``flm/reference`` and ``flm/controller_state`` (those
    of ``topics``) of a bag that lacks both, stamped and logged as the command they belong to.

    ``messages`` are the bag's; ``command`` its ``flm/voltage_command`` topic. The values are
    :func:`~flm_tools.analysis.analyze_runs`', run by run in a bag with plant resets (the
    commands split into runs where their stamps start over, as the analysis splits them);
    ``note`` says why there are none or fewer (a bag or a run that cannot be analysed, a replay
    that did not match every command).
    """
    try:
        results = analyze_runs(path)
    except BagError as error:
        return [], f'no recomputed reference or internals: {error}'
    if isinstance(results[-1], BagError):
        return [], f'no recomputed reference or internals: {results[-1]}'
    # A run that cannot be analysed goes without; the others still get theirs.
    several = len(results) > 1
    records = [r for r in results if not isinstance(r, BagError)]
    notes = [f'run {index}: no recomputed reference or internals: {result}'
             for index, result in enumerate(results) if isinstance(result, BagError)]
    notes += [f'run {record.run_index}: ' * several + record.replay.describe()
              for record in records if record.replay is not None and not record.replay.exact]
    sent = [(stamp, m) for m in messages if m.channel.topic == command
            and (stamp := stamp_from_cdr(m.data)) is not None]  # a command that is no CDR: none
    if not sent:
        return [], '; '.join(notes)
    channel = sent[0][1].channel
    prefix = command[:-len(TOPICS['voltage_command'])]
    outputs = [(dataclasses.replace(channel, id=-1 - i, topic=prefix + TOPICS[role]), names, role)
               for i, (role, names) in enumerate((('reference', REFERENCE_NAMES),
                                                  ('controller_state', CONTROLLER_STATE_NAMES)))
               if prefix + TOPICS[role] in topics]
    # The commands of each run: where their stamps start over, as the analysis splits them (a
    # command can be logged before the state it answers); by log time if they do not line up.
    runs: list[list[tuple]] = []
    last = None
    for stamp, message in sent:
        if starts_run(stamp, last):
            runs.append([])
        runs[-1].append((stamp, message))
        last = stamp
    added = []
    for record in records:
        start, end = record.run_window
        if len(runs) == len(results):
            logged = dict(runs[record.run_index])
        else:
            logged = {stamp: m for stamp, m in sent
                      if m.log_time >= start and (end is None or m.log_time < end)}
        columns = {'reference': record.reference, 'controller_state': record.internals}
        for k, stamp in enumerate(np.rint(record.time * 1e9).astype(np.int64).tolist()):
            answer = logged.get(stamp)
            if answer is None:
                continue
            header = stamp_from_nanoseconds(stamp)
            for out_channel, names, role in outputs:
                row = columns[role][k].tolist()
                if all(np.isfinite(row)):
                    data = serialize_message(named_values_message(header, names, row))
                    added.append(BagMessage(out_channel, answer.log_time, answer.publish_time,
                                            answer.sequence, data))
    return added, '; '.join(notes)


def schedule(offsets, rate: float) -> list[float]:
    """Wall-clock seconds after playback start at which each message is due."""
    if not rate > 0.0:
        raise ReplayConfigError(f'rate {rate!r} must be > 0')
    scale = 1e9 * rate
    return [offset / scale for offset in offsets]


def _qos(channel) -> QoSProfile:
    offers = channel.offered_qos_profiles
    reliable = all(o.get('reliability') != 'best_effort' for o in offers)
    latched = bool(offers) and all(o.get('durability') == 'transient_local' for o in offers)
    depth = max([1000] + [int(o.get('depth') or 0) for o in offers])
    return qos_profile(QosSpec(depth, reliable=reliable, transient_local=latched))


#: name -> (default, descriptor).
PARAMETERS = {
    'bag': ('', ParameterDescriptor(type=ParameterType.PARAMETER_STRING, read_only=True,
                                    description='the MCAP bag to replay (required)')),
    'rate': (1.0, ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, read_only=True,
        description='playback speed factor (2.0 = twice as fast)',
        floating_point_range=[FloatingPointRange(from_value=1e-3, to_value=1000.0, step=0.0)])),
    'loop': (False, ParameterDescriptor(type=ParameterType.PARAMETER_BOOL, read_only=True,
                                        description='start over at the end')),
    'topics': (Parameter.Type.STRING_ARRAY, ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
        description='replay only these topics (default: all but /rosout, /parameter_events)')),
    'start': (0.0, ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, read_only=True,
        description='skip the first seconds of the bag (s of log time)',
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1e9, step=0.0)])),
    'clock': (True, ParameterDescriptor(type=ParameterType.PARAMETER_BOOL, read_only=True,
                                        description='replay /clock even if topics leaves it out')),
    'force': (False, ParameterDescriptor(
        type=ParameterType.PARAMETER_BOOL, read_only=True,
        description='replay even onto a live graph (a plant_node or another /clock publisher)')),
    # as the nodes declare it: a viewer (live_view) of a replay reads the live copies too
    'live_rate': (LIVE_RATE_SPEC.default, descriptor_for(LIVE_RATE_SPEC)),
    'delay': (0.0, ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, read_only=True,
        description='wait this long before the first message (s): time for subscribers to match',
        floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0, step=0.0)])),
}


#: How long (s) :func:`live_rig` watches the graph when it finds nothing. Since the loopback
#: profile announces a participant 20 times in its first 2 s and every 1 s after
#: (:mod:`flm_ros_common.transport`), a new participant here saw a running plant's /clock
#: publisher, named, after 0 to 0.9 s (12 tries with a test suite running beside them,
#: 2026-12-23); before, a running plant announced itself every 3 s and was seen after more than
#: 3 s under load. So an empty graph costs a replay this long; a rig it does not see within it is
#: not refused.
LIVE_GRAPH_WAIT = 3.0


def live_rig(node: Node, wait: float = LIVE_GRAPH_WAIT) -> str:
    """What on ``node``'s graph says a rig is running: ``'/plant_node publishes /clock'``, ...

    Looks for another node publishing ``/clock`` (as remapped for ``node``) and for a node named
    ``plant_node``, for up to ``wait`` seconds of discovery; ``''`` if none shows up.
    """
    clock = node.resolve_topic_name(CLOCK_TOPIC)
    deadline = time.monotonic() + wait
    named_by = None  # when an unnamed /clock publisher must have its name
    while True:
        infos = node.get_publishers_info_by_topic(clock)
        # The endpoint shows up before its node's name does (_NODE_NAME_UNKNOWN_): wait for it,
        # as long again as the whole watch from when the endpoint was seen (seen at the end of
        # the watch under load, it was refused as "a node" once).
        named = [i for i in infos if i.node_name != UNNAMED_NODE]
        # (Called before this node has a /clock publisher: every one found is another's, also
        # one of another node named replay.)
        clocks = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in named})
        if clocks:
            return f"{', '.join(clocks)} publishes {clock}"
        if len(named) < len(infos):
            named_by = named_by or time.monotonic() + wait
            if time.monotonic() >= named_by:
                return f'a node publishes {clock}'
        plants = sorted(f"{ns.rstrip('/')}/{name}" for name, ns in
                        node.get_node_names_and_namespaces() if name == 'plant_node')
        if plants:
            return f"{', '.join(plants)} runs"
        if time.monotonic() >= deadline and named_by is None:
            return ''
        time.sleep(0.05)


#: Marks of a replayed /diagnostics report: a key, and a suffix of its hardware_id.
REPLAYED_KEY = 'replayed'
REPLAYED_SUFFIX = '/replayed'


def _mark_replayed(plan: ReplayPlan) -> ReplayPlan:
    """The plan with each /diagnostics report marked as replayed (``replayed: true``, hardware_id
    ``...'/replayed'``): old statuses must not pass for the live rig's.
    """
    messages = []
    for message in plan.messages:
        if (message.channel.topic == TOPIC_SPECS['diagnostics'].name
                and message.channel.schema_name == 'diagnostic_msgs/msg/DiagnosticArray'):
            array = deserialize_message(message.data, DiagnosticArray)
            for status in array.status:
                if not status.hardware_id.endswith(REPLAYED_SUFFIX):
                    status.hardware_id += REPLAYED_SUFFIX
                    status.values.append(KeyValue(key=REPLAYED_KEY, value='true'))
            message = BagMessage(message.channel, message.log_time, message.publish_time,
                                 message.sequence, serialize_message(array))
        messages.append(message)
    return dataclasses.replace(plan, messages=messages)


def parameter_range(name: str) -> tuple[float, float]:
    """``(low, high)`` of a number parameter of :data:`PARAMETERS` (inclusive)."""
    bound = PARAMETERS[name][1].floating_point_range[0]
    return bound.from_value, bound.to_value


def _declare(node: Node, name: str, default, descriptor: ParameterDescriptor):
    """Declare one replay parameter; a refused value is a one-line :class:`ReplayConfigError`."""
    try:
        return node.declare_parameter(name, default, descriptor).value
    except (InvalidParameterValueException, InvalidParameterTypeException):
        allowed = (f'[{descriptor.floating_point_range[0].from_value:g}, '
                   f'{descriptor.floating_point_range[0].to_value:g}]'
                   if descriptor.floating_point_range else f'type {Parameter.Type(descriptor.type).name}')
        given = node._parameter_overrides.get(name)
        raise ReplayConfigError(f"parameter '{name}' = {given.value if given else default!r} is "
                                f'outside the allowed range {allowed} ({descriptor.description})'
                                ) from None


class Replay(Node):
    """Publishes a bag's messages with their recorded timing (see the module docstring).

    Parameters
    ----------
    node_name : str
        ``replay`` by default.
    plan : ReplayPlan, optional
        What to publish (by default planned from the parameters).
    autostart : bool
        Start playing at once; with False, :meth:`start` does (e.g. once subscribers matched).
    announce : callable, optional
        ``announce(plan)`` once the replay is accepted (the graph checked), before anything is
        published: what ``flm replay`` says about the bag; by default the plan's warning is logged.
    **settings
        Values for :data:`PARAMETERS` (``bag=..., rate=2.0``); other keyword arguments go to
        :class:`rclpy.node.Node`.

    Raises
    ------
    BagError, ReplayConfigError
        For a bag that cannot be replayed or an invalid parameter.
    """

    def __init__(self, node_name: str = 'replay', plan: ReplayPlan | None = None,
                 autostart: bool = True, announce: Callable[[ReplayPlan], None] | None = None,
                 **settings) -> None:
        super().__init__(node_name, **node_options(settings, PARAMETERS))
        values = {name: _declare(self, name, default, descriptor)
                  for name, (default, descriptor) in PARAMETERS.items()}
        if plan is None:
            if not values['bag']:
                raise ReplayConfigError("parameter 'bag' is required (the MCAP file to replay)")
            plan = plan_replay(values['bag'], values['topics'] or None, values['start'],
                               values['clock'])
        if not values['force']:
            live = live_rig(self)
            if live:
                raise ReplayConfigError(
                    f'the graph on this ROS_DOMAIN_ID is live ({live}): a replay would feed old '
                    'commands and time into the running rig; stop it, replay on another '
                    'ROS_DOMAIN_ID, or pass --force')
        # Only now: a refused replay says its one line and nothing before it.
        if announce is not None:
            announce(plan)
        elif plan.warning:
            self.get_logger().warning(plan.warning)
        self.plan = _mark_replayed(plan)
        self.rate = float(values['rate'])
        self.loop = bool(values['loop'])
        self.due = schedule(plan.offsets, self.rate)
        self.published = 0
        self.loops = 0
        self.done = False
        self._replay_publishers = {}
        # The nodes' live copies (flm_ros_common.live) of the per-sample topics, as the rig
        # publishes them: what live_view reads.
        self._live_copies = {}
        for message in plan.messages:
            channel = message.channel
            if channel.topic in self._replay_publishers:
                continue
            self._replay_publishers[channel.topic] = self._publisher_for(channel)
            if (channel.schema_name == 'sensor_msgs/msg/JointState' and '/flm/' in channel.topic
                    and '/flm/live/' not in channel.topic):
                self._live_copies[channel.topic] = LiveCopy(self, JointState, channel.topic,
                                                            values['live_rate'])
        self._index = 0
        self._started = time.monotonic() + float(values['delay'])
        self._timer = self.create_timer(_TICK, self.step, autostart=autostart)
        publish_configuration(self)
        self.get_logger().info(
            f'replaying {len(plan.messages)} messages on {len(plan.topics)} topics '
            f'({plan.duration:.3f} s at rate {self.rate:g}{", looping" if self.loop else ""})')

    def _publisher_for(self, channel):
        try:
            package, kind, name = channel.schema_name.split('/')
            msg_type = getattr(importlib.import_module(f'{package}.{kind}'), name)
        except (ValueError, ImportError, AttributeError):
            self.get_logger().warning(f'not replaying {channel.topic}: type '
                                      f'{channel.schema_name} is not installed')
            return None
        return self.create_publisher(msg_type, channel.topic, _qos(channel))

    @property
    def publishers_by_topic(self) -> dict:
        """``{topic: publisher}`` (None for a topic whose type is not installed)."""
        return dict(self._replay_publishers)

    def matched(self) -> bool:
        """True once every publisher has at least one subscription."""
        return all(p is None or p.get_subscription_count() > 0
                   for p in self._replay_publishers.values())

    def start(self) -> None:
        """(Re)start playback from the first message now."""
        self._index = 0
        self.done = False
        self._started = time.monotonic()
        self._timer.reset()

    def wait_for_acknowledgements(self, timeout: float = 2.0) -> bool:
        """Wait until reliable subscribers acknowledged everything published.

        A process that exits at once would take its unacknowledged last messages with it.
        """
        deadline = time.monotonic() + timeout
        acked = True
        for publisher in self._replay_publishers.values():
            if publisher is None:
                continue
            left = max(0.0, deadline - time.monotonic())
            acked &= publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
        return acked

    def step(self) -> float:
        """Publish every message that is due; return seconds until the next one (inf at the end)."""
        if self.done:
            return float('inf')
        elapsed = time.monotonic() - self._started
        if elapsed < 0.0:
            return -elapsed
        messages, due = self.plan.messages, self.due
        while self._index < len(messages) and due[self._index] <= elapsed:
            message = messages[self._index]
            publisher = self._replay_publishers.get(message.channel.topic)
            if publisher is not None:
                publisher.publish(message.data)
                self.published += 1
                copy = self._live_copies.get(message.channel.topic)
                stamp = copy and stamp_from_cdr(message.data)
                if stamp is not None:
                    copy.offer(stamp, message.data)
            self._index += 1
        if self._index < len(messages):
            return due[self._index] - elapsed
        self.loops += 1
        if self.loop:
            self._index = 0
            self._started = time.monotonic()
            return 0.0
        self.done = True
        self._timer.cancel()
        self.get_logger().info(f'replay finished: {self.published} messages published')
        return float('inf')


def run_replay(args=None, **settings) -> int:
    """Initialise rclpy, replay until the end (or forever with ``loop``), clean up.

    Returns the exit code: 0 at the end, 130 when interrupted (SIGINT or SIGTERM). Errors in the
    bag or the parameters raise (:class:`BagError`, :class:`ReplayConfigError`).

    As in the recorder's ``main``, SIGINT and SIGTERM only set a flag that the loop checks every
    0.1 s. rclpy's own handlers shut the context down and raise ``KeyboardInterrupt`` wherever the
    interpreter happens to be: a replay stopped during playback often printed a traceback (an
    ``RCLError`` from a wait set built on the dead context), and now and then lost the signal and
    kept running.
    """
    with stop_signals() as stop:
        init_ros(args, signal_handler_options=SignalHandlerOptions.NO)
        node = None
        try:
            node = Replay(**settings)
            while not stop and rclpy.ok() and not node.done:
                rclpy.spin_once(node, timeout_sec=0.1)
            if not node.done:
                return 130
            node.wait_for_acknowledgements()
            return 0
        except ExternalShutdownException:
            return 130
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()


def main(args=None) -> int:
    """Entry point of ``ros2 run flm_bringup replay``."""
    try:
        return run_replay(args)
    except FlmError as error:
        print(f'replay: error: {error}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # A Ctrl-C before run_replay installed its handler.
        return 130


if __name__ == '__main__':
    sys.exit(main())
