"""The ``recorder`` node: subscribes, discovers, drains, reports; and its ``main``.

The plumbing only (see :mod:`flm_tools.recorder` for what a bag holds): the parameters are
declared from :data:`~flm_tools.recorder.parameters.PARAMETERS`, the topics and their QoS come
from :mod:`flm_tools.recorder.topics`, each message taken goes to
:class:`~flm_tools.recorder.writer.RecordingWriter`, and the counters of
:class:`~flm_tools.recorder.accounting.RecorderLedger` go out as the latched status on
``flm/recorder/status`` and at 1 Hz on ``/diagnostics``.

While messages keep coming, ``main`` takes them itself every 2 ms (:meth:`Recorder.drain`) and
lets the executor serve the rest (timers, services, match events, a message's callback) every
20 ms: rclpy's ``SingleThreadedExecutor`` rebuilds a wait set of every entity at each wake-up
(some 30 subscriptions, event handlers, timers and services), which was 20 % of the recorder's
time on a py-spy profile of a recorded lockstep run. Four interleaved pairs of 10 s `flm run`
(2026-12-24, a slow machine): the recorder 217-255 us a sample against 235-295, the loop
1572-1712 against 1495-1751 samples/s (3 of 4 pairs faster).

Reading the plant's tap (``sample_tap``, :mod:`flm_ros_common.sample_tap`) a batch comes every 20
samples and most wake-ups found nothing else to drain, so each paid for that wait set; the tap is
the recorder's hot path on :class:`flm_ros_common.executor.HotPathExecutor` instead (py-spy, 8 s
of a recorded lockstep run each: 395 busy samples against 463; four interleaved pairs of 20 s `flm run`:
17.1 against 17.8 s of CPU per run, loop 2.09x against 2.00x real time, medians, within the
noise). Without a tap the executor is rclpy's single-threaded one, as before.
"""

from __future__ import annotations

import functools
import os
import select
import signal
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterEvent
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import UInt8MultiArray

from flm_core.errors import BagError, FlmError
from flm_ros_common.executor import HotPath, HotPathExecutor, HotSubscription, serve_ready, take_queued
from flm_ros_common.interface import TOPIC_SPECS
from flm_ros_common.qos import topic_qos
from flm_ros_common.ros_parameters import node_options
from flm_ros_common.sample_tap import TAP_ROLES, tap_records
from flm_ros_common.startup import init_ros, leave_process, stop_signals
from flm_tools.recorder.accounting import RecorderLedger, TopicEntry
from flm_tools.recorder.parameters import PARAMETERS, RecorderConfigError, recorder_config
from flm_tools.recorder.scene import RecorderScene, scene_description
from flm_tools.recorder.topics import (
    DIAGNOSTICS_DEPTH,
    DIAGNOSTICS_TOPIC,
    NODE_PARAMETERS_QOS,
    NODE_PARAMETERS_TOPIC,
    STATUS_QOS,
    RecordedTopics,
    adapted_qos,
    message_class,
)
from flm_tools.recorder.writer import RecordingWriter
from flm_tools.recorder_status import RecorderStatus

__all__ = ['Recorder', 'publish_configuration', 'main']

#: One callback takes at most this many queued messages of a topic before yielding...
_DRAIN_LIMIT = 5000
#: ... this many from each topic in turn.
_DRAIN_BATCH = 100
#: Period (s, wall) of the status while its counts change: ``flm run`` sees the end of a run's
#: recording within it, and waits two of them for the count to settle (0.2 s took 0.75 s of every
#: run's end, 0.1 s 0.3 s; the status is one small message).
_STATUS_PERIOD = 0.1
#: Pause of the spin loop of ``main`` between wake-ups (s): batches ~2 ms of traffic per wake-up.
_BATCH_PERIOD = 0.002
#: While messages keep coming, ``main`` takes them itself (:meth:`Recorder.drain`) and serves the
#: executor's other work (timers, services, match events) only this often (s).
_HOUSEKEEPING_PERIOD = 0.02


class Recorder(Node):
    """Records the flm graph into an MCAP bag (see :mod:`flm_tools.recorder`).

    Parameters
    ----------
    node_name : str
        Node name, ``recorder`` by default.
    **settings
        Any of :data:`~flm_tools.recorder.parameters.PARAMETERS` (``bag=..., topics=[...],
        max_duration=...``); they become the parameters' values, as ``--ros-args -p`` would.
        Other keyword arguments go to :class:`rclpy.node.Node` (``context=...``,
        ``namespace=...``).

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
        self._config = recorder_config(values, self.get_namespace())
        self._ledger = RecorderLedger()
        self.stats = self._ledger.stats
        # The ledger's own dict: every topic met, recorded or not (tests look a topic up here).
        self._entries: dict[str, TopicEntry] = self._ledger.entries
        self._closing = False
        description = scene_description(self._config['scene_rate'], self.get_logger())
        self._topics = RecordedTopics(self.get_namespace(), self._config['topics'],
                                      drawing=description is not None,
                                      tap=self._config['sample_tap'])
        scene = None
        if description is not None:
            scene = RecorderScene(description, self._config['scene_rate'], self._topics.shape,
                                  self._shape_matched, self.get_logger())
        self._status_pub = self.create_publisher(DiagnosticStatus, self._topics.status, STATUS_QOS)
        self._status_sent: tuple | None = None
        self._writer = RecordingWriter(
            self._config, self._ledger, self._topics, scene, self._file_metadata,
            self._publishers_of, self._now_ns, self.publish_status)
        self._subscribe_known()
        self._tap_subscription = None
        self._tap_entries: list[TopicEntry | None] = [None] * len(TAP_ROLES)
        # Each tapped message's number on its topic as the plant sent or took it (a message
        # read from its topic carries its DDS publication sequence number there).
        self._tap_sequences = [0] * len(TAP_ROLES)
        self._subscribe_tap()
        self._discovery_timer = self.create_timer(self._config['discovery_period'], self._discover)
        self._flush_timer = self.create_timer(self._config['chunk_interval'] / 4.0,
                                              self._writer.flush_if_due)
        self._diagnostics = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAGNOSTICS_DEPTH)
        self._diagnostics_timer = self.create_timer(1.0, self._publish_diagnostics)
        self._status_timer = self.create_timer(_STATUS_PERIOD, self._publish_status_if_changed)
        # Like every flm node, its configuration goes out latched (and so into its own bag).
        publish_configuration(self)
        self._discover()
        self.publish_status()
        self.get_logger().info(f'recording to {self.bag_path}')

    # -- what it holds

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: type}`` of the topics subscribed so far."""
        return {e.topic: e.type_name for e in self._ledger.subscribed}

    def topics_recorded(self, topic: str) -> int:
        """Messages of ``topic`` written so far (all files)."""
        entry = self._entries.get(topic)
        return entry.count if entry is not None else 0

    @property
    def bag_path(self) -> Path:
        """The file being written now."""
        return self._writer.path

    @property
    def bag_paths(self) -> list[Path]:
        """Every file written so far, in order."""
        return self._writer.paths

    def _file_metadata(self) -> dict:
        return {'node': self.get_fully_qualified_name(),
                'use_sim_time': self.get_parameter('use_sim_time').value}

    def _publishers_of(self, topic: str) -> list:
        try:
            return self.get_publishers_info_by_topic(topic)
        except Exception:  # graph queries fail once the context is shut down
            return []

    def _shape_matched(self) -> bool:
        """Whether the run draws a beam: the shapes' writer is matched, or a node's parameter
        snapshot (the plant's, recorded before it is resumed) says ``link_model: beam``: the
        writer's match can come after the first states are taken, the queues being drained in turn.
        """
        shapes = self._entries.get(self._topics.shape)
        if shapes is not None and shapes.matches > 0:
            return True
        return any(_says_beam(data) for data, _ in self._ledger.parameters.values())

    # -- closing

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
        self._writer.close_file()
        if report:
            self.publish_status()

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()

    # -- subscriptions

    def _subscribe_known(self) -> None:
        for topic, type_name, qos in self._topics.contract(self._config['qos_depth']):
            self._subscribe(topic, type_name, qos)

    def _subscribe(self, topic: str, type_name: str, qos) -> None:
        try:
            msg_type = message_class(type_name)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warning(f'not recording {topic}: type {type_name} is not installed')
            self._entries[topic] = TopicEntry(topic, type_name, None, False)
            return
        entry = TopicEntry(topic, type_name, msg_type, topic == self._topics.gap,
                           self._topics.live_only(topic))
        self._entries[topic] = entry

        def on_message(data, info, entry=entry):
            self._on_message(entry, data, info)

        entry.subscription = self.create_subscription(
            msg_type, topic, on_message, qos, raw=True, event_callbacks=self._events(topic, [entry]))
        self._ledger.subscribed.append(entry)
        self.get_logger().info(f'recording {topic} [{type_name}]')

    def _events(self, topic: str, entries: list[TopicEntry]) -> SubscriptionEventCallbacks:
        """The lost and matched events of the subscription on ``topic`` that feeds ``entries``."""
        def on_lost(status):
            self.stats.lost_events += status.total_count_change
            self.get_logger().warning(f'{status.total_count_change} messages lost on {topic} '
                                      '(middleware report)')

        def on_matched(status):
            for entry in entries:
                entry.matches = status.total_count
            self.publish_status()

        return SubscriptionEventCallbacks(message_lost=on_lost, matched=on_matched)

    def _subscribe_tap(self) -> None:
        """Record the topics the plant's tap carries from its batches
        (:mod:`flm_ros_common.sample_tap`), with no subscription of their own.
        """
        tapped = self._topics.tapped
        if not tapped:
            return
        for topic, index in tapped.items():
            type_name = TOPIC_SPECS[TAP_ROLES[index]].type
            entry = TopicEntry(topic, type_name, message_class(type_name), topic == self._topics.gap)
            self._entries[topic] = entry
            self._ledger.subscribed.append(entry)
            self._tap_entries[index] = entry
        self._tap_subscription = self.create_subscription(
            UInt8MultiArray, self._topics.tap, self._on_tap, topic_qos('sample_tap'), raw=True,
            event_callbacks=self._events(self._topics.tap,
                                         [e for e in self._tap_entries if e is not None]))
        self.get_logger().info(f"recording {', '.join(tapped)} from {self._topics.tap}")

    def hot_path(self) -> HotPath:
        """The plant's tap, when it is read (:class:`flm_ros_common.executor.HotPathExecutor`):
        a batch wakes the recorder from a wait set of its own, not from one of every entity.
        """
        if self._tap_subscription is None:
            return HotPath()
        return HotPath(subscriptions=[HotSubscription(self._tap_subscription)])

    def _discover(self) -> None:
        try:
            graph = self.get_topic_names_and_types()
        except Exception:  # the context is going away
            return
        for topic, types in graph:
            if topic in self._entries or not self._topics.wanted(topic):
                continue
            if len(types) != 1:
                self.get_logger().warning(f'not recording {topic}: it has several types {types}')
                self._entries[topic] = TopicEntry(topic, '', None, False)
                continue
            offers = self.get_publishers_info_by_topic(topic)
            if not offers:
                continue  # only subscribers so far: wait for a publisher to learn its QoS
            self._subscribe(topic, types[0], adapted_qos(offers, self._config['qos_depth']))

    # -- writing

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_message(self, entry: TopicEntry, data: bytes, info: dict) -> None:
        now = self._now_ns() if self.get_clock().ros_time_is_active else None
        self._write(entry, data, info, now)
        self.drain(now)

    def _write(self, entry: TopicEntry, data: bytes, info: dict, now: int | None) -> None:
        if self._writer.write(entry, data, info, now):
            self.get_logger().info(f'split: now recording to {self.bag_path}')

    def _on_tap(self, data: bytes, info: dict) -> None:
        now = self._now_ns() if self.get_clock().ros_time_is_active else None
        self._write_tap(data, now)
        self.drain(now)

    def _write_tap(self, data: bytes, now: int | None) -> int:
        """Write each message of a tap batch on its topic, at the time the plant published or
        received it; return how many.
        """
        written = 0
        try:
            for index, log_time, message in tap_records(data):
                entry = self._tap_entries[index]
                self._tap_sequences[index] += 1
                if entry is not None:
                    self._write(entry, message, {
                        'received_timestamp': log_time, 'source_timestamp': log_time,
                        'publication_sequence_number': self._tap_sequences[index]}, now)
                    written += 1
        except ValueError as error:
            self.stats.lost_events += 1
            # counted each time (lost_events), said at most every 5 s: a flood stays one line
            self.get_logger().warning(f'{self._topics.tap}: {error}; the rest of the batch is lost',
                                      throttle_duration_sec=5.0)
        return written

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
        if self._tap_subscription is not None:
            # the plant's batches first, all of them (the tap's history bounds them)
            for data, _ in take_queued(self._tap_subscription):
                total += self._write_tap(data, now)
        pending = [entry for entry in self._ledger.subscribed if entry.subscription is not None]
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

    # -- health

    def diagnostic_status(self) -> DiagnosticStatus:
        """The recorder's counters as a ``DiagnosticStatus`` (WARN once anything was lost)."""
        self._writer.chunks()
        return self._ledger.diagnostic_status(f'{self.get_name()}: bag', str(self.bag_path),
                                              self._writer.size)

    def status(self) -> RecorderStatus:
        """What the recorder holds now (:mod:`flm_tools.recorder_status`)."""
        def count(subscription) -> int:
            try:
                return subscription.get_publisher_count()
            except Exception:  # the context is going away
                return 0

        publishers = {}
        if self._tap_subscription is not None:
            # the plant, under the tap's name and each tapped topic's
            publishers[self._topics.tap] = count(self._tap_subscription)
        for entry in self._ledger.subscribed:
            publishers[entry.topic] = (count(entry.subscription) if entry.subscription is not None
                                       else publishers[self._topics.tap])
        return self._ledger.status('closed' if self._writer.closed else 'recording',
                                   str(self.bag_path), self.bag_paths, publishers)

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
    publisher = node.create_publisher(ParameterEvent, NODE_PARAMETERS_TOPIC, NODE_PARAMETERS_QOS)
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
        executor = HotPathExecutor(housekeeping_period=_HOUSEKEEPING_PERIOD)
        code = 0
        write_error = None
        try:
            recorder = Recorder()
            executor.add_node(recorder)
            housekeeping = 0.0
            while not stop and rclpy.ok():
                # While messages come they are taken here, and the executor, whose wait set of
                # every entity is rebuilt at each wake-up, serves the rest every 20 ms; once none
                # comes, its wait (up to 0.1 s) is the recorder's. Module docstring: the figures.
                if recorder.drain():
                    now = time.monotonic()
                    if now >= housekeeping:
                        serve_ready(executor, _HOUSEKEEPING_PERIOD / 10)
                        housekeeping = now + _HOUSEKEEPING_PERIOD
                else:
                    executor.spin_once(timeout_sec=0.1)
                    housekeeping = time.monotonic() + _HOUSEKEEPING_PERIOD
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
    if args is None:
        leave_process(code)  # the bag is closed and the context shut down: nothing is left to do
    return code


@functools.lru_cache(maxsize=64)
def _says_beam(data: bytes) -> bool:
    """Whether a ``flm/node_parameters`` snapshot sets ``link_model`` to ``beam``.

    Asked at every drawing of a lumped run (no shape ever comes), of the same few snapshots:
    decoding a 60-parameter snapshot took 1.3 ms (2026-12-23), so four snapshots at 40 drawings
    a wall second would cost some 0.2 s of CPU a second; each is decoded once.
    """
    try:
        event = deserialize_message(data, ParameterEvent)
    except Exception:  # a foreign writer's bytes: no answer from them
        return False
    return any(p.name == 'link_model' and p.value.string_value == 'beam' for p in event.new_parameters)
