"""``plant_node``: the simulated rig on the ROS graph; it owns simulated time.

Each sample it publishes the true state (``flm/joint_states``) and the sensor readings
(``flm/measured_joint_states``), both with the voltage the amplifier held over the step that
ended at the sample in ``effort[0]`` (0 V at a run's first sample), and every
``clock_decimation`` samples ``/clock``, in that order. It listens to ``flm/voltage_command``.
The applied voltage rides in the state because each message per sample costs the rig about a
sixth of a sample's CPU (docs/realtime_budget.md); /clock is decimated for the same reason, and
because nothing in the loop runs on it: the controller answers each state by its stamp.

``mode: lockstep`` (default)
    The plant steps from ``t_k`` only once it holds a command stamped ``t_k``, i.e. computed from
    the state it published; the run is then identical whatever the machine's load. It re-sends the
    current sample every ``resend_period`` while waiting (a controller that starts late still
    gets it).
``mode: realtime``
    A wall-clock timer steps at ``rate``; the newest command is held (ZOH). The commands are
    taken at each tick (and each watchdog tick), not as they arrive: the plant wakes once a
    sample, not twice, and each is timed by the middleware's reception timestamp. Every stepped
    sample is counted once: its own command on time, the previous sample's (late), an older one or none
    (missing), or 0 V held by the watchdog, so ``on_time + late + missing + held == samples``.
    Ticks the plant itself could not make (its timer fired more than a period late, e.g. no CPU)
    are ``overruns``; ``drift`` is sim time minus wall time since the clock started (paused time
    left out). Both modes time every command's state->command latency into a histogram: from
    just before the state's publish to the command's reception.

Safety as on a real amplifier, whatever the controller sends: non-finite commands give 0 V and are
counted; the voltage is clamped to ``amplifier.voltage_limit``; ``|alpha| > deflection_limit``
latches 0 V until reset; no valid command for ``command_timeout`` (wall) -> 0 V, logged once,
counted, and the plant steps on at real-time pace until commands return. In lockstep the watchdog
arms at the first valid command: before it, the plant waits at t = 0 for its controller.

Those rules of time are :class:`flm_core.rig_schedule.PlantSchedule`'s (no rclpy, unit-tested
alone); the node forwards its callbacks to it with the wall time and publishes what it decides.
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclpyClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt8MultiArray
from std_srvs.srv import SetBool, Trigger

from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.plant import FlexibleLinkPlant, PlantSettings, plant_specs
from flm_core.rig_accounting import status_problems
from flm_core.rig_schedule import MODES, CommandDecision, PlantSchedule
from flm_ros_common.executor import (
    EndpointMatches,
    HotPath,
    HotSubscription,
    run_node,
    take_queued,
)
from flm_ros_common.interface import (
    JOINT_NAMES,
    SERVICES,
    TOPIC_SPECS,
    TOPICS,
    UNNAMED_NODE,
    link_shape_names,
    named_values_message,
    rig_hardware_id,
    stamp_from_nanoseconds,
)
from flm_ros_common.joint_state_cdr import JointStateDecoder, JointStateEncoder
from flm_ros_common.live import LIVE_RATE_SPEC, LiveCopy
from flm_ros_common.qos import topic_qos
from flm_ros_common.ros_parameters import ParameterGuard, declare_specs, descriptor_for
from flm_ros_common.sample_tap import SAMPLE_TAP_SPEC, TAP_BATCH, TAP_ROLES, TapBatch
from flm_ros_common.scheduling import REALTIME_PRIORITY_SPEC, apply_realtime_priority

__all__ = ['PlantNode', 'NODE_SPECS', 'plant_node_specs', 'main']

#: Settings of the node itself (the model and rig settings come from :func:`plant_specs`).
NODE_SPECS = SpecTable([
    ParameterSpec('rate', 1000.0, 'plant sample rate (Hz)', 1.0, 10000.0, read_only=True),
    ParameterSpec('mode', 'lockstep', 'lockstep (deterministic) or realtime (wall-clock timer)',
                  choices=MODES, read_only=True),
    ParameterSpec('command_timeout', 0.5,
                  'watchdog: no valid command for this long (wall s) -> 0 V', 0.001, 60.0),
    ParameterSpec('resend_period', 0.2,
                  'lockstep: re-send the current sample if no command came for this long (wall s)',
                  0.001, 10.0),
    ParameterSpec('stop_time', 0.0,
                  'stop stepping once sim time reaches this (s); 0 = run until shut down',
                  0.0, 1.0e6),
    ParameterSpec('start_paused', False, 'start paused, publishing nothing until resumed with the '
                  'flm/pause service (then sample 0 goes out at once)'),
    ParameterSpec('diagnostics_period', 1.0, 'period of /diagnostics (wall s)', 0.05, 60.0),
    ParameterSpec('clock_decimation', 10, 'publish /clock at every N-th sample (and at a stop '
                  'or reset); 1 = every sample', 1, 1000, read_only=True),
    LIVE_RATE_SPEC,
    REALTIME_PRIORITY_SPEC,
    SAMPLE_TAP_SPEC,
])

_STATE_TAP, _MEASURED_TAP, _COMMAND_TAP = (TAP_ROLES.index(role) for role in
                                           ('joint_states', 'measured', 'voltage_command'))

#: Names a running plant accepts; the rest are read-only (the model is built once).
_LIVE = {'command_timeout', 'resend_period', 'stop_time', 'diagnostics_period',
         'amplifier.voltage_limit', 'deflection_limit'}


class PlantNode(Node):
    """The simulated flexible-link rig.

    Parameters
    ----------
    node_name : str
        Node name (the executable's name by default).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).
    """

    executable = 'plant_node'

    def __init__(self, node_name: str = 'plant_node', **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        preset_spec = plant_specs()['preset']
        preset = self.declare_parameter('preset', preset_spec.default,
                                        descriptor_for(preset_spec)).value
        specs = plant_node_specs(preset)
        values = declare_specs(self, specs)
        self._period_ns = round(1e9 / values['rate'])
        self._plant = FlexibleLinkPlant(self._settings(values), self._period_ns * 1e-9)
        self._mode = values['mode']
        self._reading = None  # (sample index, SensorReading) of the sample last published
        self._clock_decimation = values['clock_decimation']
        self._clock_due = None  # realtime: the /clock stamp sent in the tick's slack

        # Reported on /diagnostics at once when one changes: flm run resumes only then.
        self._scheduling = 'time-sharing'  # until the process's threads exist (end of __init__)
        self._matches = EndpointMatches(on_change=self._publish_diagnostics)
        per_sample = self._matches.publisher_options()
        self._clock_pub = self._matches.watch(self.create_publisher(
            Clock, TOPIC_SPECS['clock'].name, topic_qos('clock'), **per_sample))
        self._state_pub, self._measured_pub = (
            self._matches.watch(self.create_publisher(JointState, TOPICS[role], topic_qos(role),
                                                      **per_sample))
            for role in ('joint_states', 'measured'))
        self._diagnostics_pub = self.create_publisher(
            DiagnosticArray, TOPIC_SPECS['diagnostics'].name, topic_qos('diagnostics'))
        # A recorded rig's recorder reads the loop's messages from here, not from their topics
        # (flm_ros_common.sample_tap): one reader less for every per-sample publish.
        self._tap = self._tap_pub = None
        self._tap_due = False  # realtime: a full batch, sent in the tick's slack
        if values['sample_tap']:
            self._tap = TapBatch()
            self._tap_pub = self._matches.watch(self.create_publisher(
                UInt8MultiArray, TOPICS['sample_tap'], topic_qos('sample_tap'), **per_sample))
        # What viewers read (flm/live/*): a viewer on the per-sample topics would slow the loop.
        self._state_live, self._measured_live = (
            LiveCopy(self, JointState, TOPICS[role], values['live_rate'])
            for role in ('joint_states', 'measured'))
        # A beam's deflected shape for the drawings (live_view, the recorder's flm/rig_markers):
        # at the display rate only, since nothing in the loop reads it.
        self._shape_live = None
        if self._plant.model.name == 'beam':
            self._n_modes = self._plant.model.n_states // 2 - 1
            self._shape_names = link_shape_names(self._n_modes)
            self._shape_live = LiveCopy(self, JointState, TOPICS['link_shape'], values['live_rate'],
                                        live_only=True)
        # The loop's messages go out and come in as CDR bytes (flm_ros_common.joint_state_cdr).
        self._encode_state = JointStateEncoder(JOINT_NAMES, 2, 2, 2)
        self._encode_measured = JointStateEncoder(JOINT_NAMES, 2, 0, 2)
        self._decode_command = JointStateDecoder()
        self._command_sub = self._matches.watch(self.create_subscription(
            JointState, TOPICS['voltage_command'], self._on_command, topic_qos('voltage_command'),
            raw=True, **self._matches.subscription_options()))
        self.create_service(Trigger, SERVICES['reset'], self._on_reset)
        self.create_service(SetBool, SERVICES['pause'], self._on_pause)

        # When to step, with which command, and every count of it: the node only acts on it.
        self._schedule = PlantSchedule(
            self._mode, self._period_ns, time.monotonic_ns(),
            command_timeout=values['command_timeout'], resend_period=values['resend_period'],
            stop_time=values['stop_time'], paused=values['start_paused'])
        self._counted_before_reset = dict.fromkeys(('rejected_samples', 'saturated_samples',
                                                    'interlock_trips'), 0)
        self.command_publishers: list[str] = []  # named when two controllers latch
        self._reported: dict = {}  # the counters of the last /diagnostics report
        self._values = values

        self._guard = ParameterGuard(self, specs, values, check=self._check, apply=self._apply)
        # Every timer on the steady clock: with use_sim_time on (a blanket `/**: use_sim_time:
        # true` in a params file) the node clock is our own /clock, which stands still exactly
        # when the watchdog must fire, and the realtime loop would never start.
        self._steady = RclpyClock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_timer = self.create_timer(0.01, self._on_watchdog_tick, clock=self._steady)
        # realtime: ticks since a report fell due, sent in a later tick's slack (None: none due)
        self._diagnostics_ticks: int | None = None
        self._diagnostics_timer = self.create_timer(values['diagnostics_period'],
                                                    self._on_diagnostics_timer, clock=self._steady)
        self._step_timer = None
        if self._mode == 'realtime':
            self._step_timer = self.create_timer(self._period_ns * 1e-9, self._on_realtime_tick,
                                                 clock=self._steady)
            self._sync_step_timer()
        # A paused plant says nothing until it is resumed (and then publishes its sample at once):
        # an answer to a sample sent before every reader had matched would be lost to some of
        # them and repeated to the others at the resume.
        # Last: every thread of the process, the middleware's included, exists now.
        self._scheduling = apply_realtime_priority(self, values['realtime_priority'])
        if not self.paused:
            self._publish_sample()
        self.get_logger().info(
            f"plant ready: mode={self._mode} rate={values['rate']:g} Hz preset={preset} "
            f"disturbance={values['disturbance.enabled']} paused={self.paused}")

    def hot_path(self) -> HotPath:
        """The per-sample path (:class:`flm_ros_common.executor.HotPathExecutor`): lockstep wakes
        for every command in order (each is what it waits for); realtime wakes for its tick only
        and takes the commands queued since then itself (:meth:`_take_commands`); both wake for
        the 10 ms watchdog tick (served with the rest every 20 ms it could fire 20 ms late, and a
        lockstep resend or a coast wait that long). Realtime serves its services and other timers,
        and sends a due ``/clock``, tap batch and report (the report in the tick after its timer,
        not with the housekeeping), half a period after a tick: not while the controller
        answers, nor at the next tick.
        """
        if self._step_timer is None:
            return HotPath(subscriptions=[HotSubscription(self._command_sub)],
                           timers=[self._watchdog_timer])
        return HotPath(timers=[self._step_timer, self._watchdog_timer], polled=[self._command_sub],
                       housekeeping_after=self._step_timer,
                       housekeeping_delay=0.5e-9 * self._period_ns, slack=self._flush_slack,
                       slack_wanted=self._slack_pending)

    # -- configuration ---------------------------------------------------------------------
    @staticmethod
    def _settings(values) -> PlantSettings:
        return PlantSettings.from_mapping({k: v for k, v in values.items() if k in plant_specs(
            values['preset'])})

    def _check(self, values) -> None:
        self._settings(values)

    def _apply(self, changed, values) -> None:
        self._values = values
        self._schedule.configure(command_timeout=values['command_timeout'],
                                 resend_period=values['resend_period'], stop_time=values['stop_time'])
        if {'amplifier.voltage_limit', 'deflection_limit'} & set(changed):
            # Only the amplifier and interlock change: keep the stepper, state and counters.
            self._plant.settings = self._settings(values)
        if 'stop_time' in changed:
            self._sync_step_timer()
        if 'diagnostics_period' in changed:
            self._diagnostics_timer.cancel()
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(values['diagnostics_period'],
                                                        self._on_diagnostics_timer,
                                                        clock=self._steady)

    # -- time and publishing -----------------------------------------------------------------
    @property
    def plant(self) -> FlexibleLinkPlant:
        """The simulated rig (read-only use in tests)."""
        return self._plant

    @property
    def paused(self) -> bool:
        """Paused (``flm/pause``, ``start_paused``)."""
        return self._schedule.paused

    @property
    def stamp_ns(self) -> int:
        """Sim time of the current sample (ns)."""
        return self._plant.k * self._period_ns

    def _stopped(self) -> bool:
        return self._schedule.stopped(self._plant.k)

    def _publish_sample(self) -> None:
        """Publish the current sample: the state first, the sensor reading next (what the
        controller and an observer wait for), ``/clock`` last when due: each publish costs the
        middleware ~0.1 ms here, and the controller computes its answer while the rest go out.
        """
        k = self._plant.k
        stamp_ns = self.stamp_ns
        # A command answering this state can be received while the rest goes out, and its
        # reception timestamp (realtime) is then earlier than the end of this call.
        published_ns = time.monotonic_ns()
        # A re-sent sample carries the same reading: drawing new gauge noise on a resend would make
        # a lockstep run depend on how often the plant had to wait.
        if self._reading is None or self._reading[0] != k:
            self._reading = (k, self._plant.measure())
        reading = self._reading[1]
        effort = (self._plant.applied_voltage, 0.0)  # held over the step that ended here
        theta, alpha, theta_dot, alpha_dot = self._plant.joints
        state = self._encode_state(stamp_ns, (theta, alpha), (theta_dot, alpha_dot), effort)
        self._state_pub.publish(state)
        measured = self._encode_measured(
            stamp_ns, (reading.encoder_angle, reading.gauge_deflection), (), effort)
        self._measured_pub.publish(measured)
        tap = self._tap
        if tap is not None:
            now_ns = time.time_ns()
            tap.add(_STATE_TAP, now_ns, state)
            tap.add(_MEASURED_TAP, now_ns, measured)
        stamp = None
        if k % self._clock_decimation == 0 or self._stopped():
            stamp = stamp_from_nanoseconds(stamp_ns)
            if self._step_timer is not None and not self._stopped():
                # Realtime: in the tick's slack (hot_path), not before the controller's answer.
                self._clock_due = stamp
            else:
                self._clock_pub.publish(Clock(clock=stamp))
        # After the loop's own publishes: the controller is computing while these go out.
        self._state_live.offer(stamp_ns, state)
        self._measured_live.offer(stamp_ns, measured)
        if self._shape_live is not None and self._shape_live.due(stamp_ns):
            stamp = stamp or stamp_from_nanoseconds(stamp_ns)
            values = self._plant.values
            n = self._n_modes
            shape = named_values_message(stamp, self._shape_names, values[1:n + 1])
            shape.velocity = list(values[n + 2:])
            self._shape_live.publisher.publish(shape)
        if tap is not None and k % TAP_BATCH == 0:
            if self._step_timer is not None and not self._stopped():
                self._tap_due = True  # realtime: in the tick's slack, as /clock
            else:
                self._flush_tap()
        self._schedule.on_published(k, published_ns)

    def _flush_clock(self) -> None:
        """Publish the realtime ``/clock`` still pending (:meth:`_publish_sample`), if any."""
        stamp, self._clock_due = self._clock_due, None
        if stamp is not None:
            self._clock_pub.publish(Clock(clock=stamp))

    def _flush_tap(self) -> None:
        """Publish the tap's batch so far, if any (:mod:`flm_ros_common.sample_tap`)."""
        self._tap_due = False
        if self._tap is not None:
            batch = self._tap.take()
            if batch is not None:
                self._tap_pub.publish(batch)

    def _flush_pending(self) -> None:
        """Realtime: the pending ``/clock`` and a full tap batch."""
        self._flush_clock()
        if self._tap_due:
            self._flush_tap()

    def _slack_pending(self) -> bool:
        """Whether the tick's slack has anything to send (a ``/clock``, a tap batch, a report)."""
        return self._clock_due is not None or self._tap_due or self._diagnostics_due

    def _flush_slack(self) -> None:
        """Realtime, in the tick's slack: :meth:`_flush_pending`, then a report that fell due."""
        self._flush_pending()
        if self._diagnostics_due:
            self._publish_diagnostics()

    def _on_diagnostics_timer(self) -> None:
        """A report falls due. A ticking realtime plant sends it in the slack of the next tick
        (:meth:`_flush_slack`), not here: the timer is served with the housekeeping, whose poll
        of the general wait set costs about 300 us, and the two in one slot (630 us more) held
        the next tick past its time (issue 24: 19 of the 23 tick gaps over 1.5 ms of a 20 s
        realtime run, 2026-12-24, sweep 6 s). Spun by an executor without a slack, the second
        tick after sends it (:meth:`_on_realtime_tick`).
        """
        if self._step_timer is not None and not self._step_timer.is_canceled():
            self._diagnostics_ticks = 0
        else:
            self._publish_diagnostics()

    def _advance(self, command: float) -> None:
        self._plant.step(self._schedule.on_step(command))
        self._publish_sample()
        if self._stopped():
            # At once: a recorder holding this report has the run's counters (flm run waits for it).
            self._publish_diagnostics()

    # -- commands ------------------------------------------------------------------------------
    def _on_command(self, data: bytes) -> None:
        """A command delivered by the executor (lockstep; realtime under an executor that ignores
        :meth:`hot_path`), received now.
        """
        if self._tap is not None:
            self._tap.add(_COMMAND_TAP, time.time_ns(), data)
        self._receive(data, time.monotonic_ns())
        self._flush_idle_tap()

    def _flush_idle_tap(self) -> None:
        """A command taken while the run does not step (the answer to a stopped run's last
        state, a late one): no further sample fills its batch, so it goes out now.
        """
        if self._tap is not None and not self._schedule.running(self._plant.k):
            self._flush_tap()

    def _take_commands(self) -> None:
        """Realtime: take every command queued since the last take, oldest first, each at the
        wall time the middleware received it (the plant's wake-up and the wait for this tick
        are not the controller's latency).
        """
        if self._step_timer is None:
            return
        taken = take_queued(self._command_sub)
        if not taken:
            return
        now_ns = time.monotonic_ns()
        # The reception timestamps are on the system clock; the schedule times on the steady one.
        system_offset_ns = time.time_ns() - now_ns
        for data, info in taken:
            received_ns = info['received_timestamp']
            if self._tap is not None:
                self._tap.add(_COMMAND_TAP, received_ns if received_ns > 0 else time.time_ns(), data)
            self._receive(data, min(now_ns, received_ns - system_offset_ns) if received_ns > 0
                          else now_ns)
        self._flush_idle_tap()

    def _receive(self, data: bytes, now_ns: int) -> None:
        """A command (CDR bytes) received at wall time ``now_ns`` (steady clock)."""
        try:
            stamp_ns, _, _, _, effort = self._decode_command(data)
        except (TypeError, ValueError):
            return  # not little-endian CDR or cut short: nothing to take a stamp from
        # No effort is no valid command: refused by the amplifier like a NaN (0 V, counted).
        voltage = effort[0] if effort else float('nan')
        if self._schedule.on_answer(stamp_ns, now_ns):
            self._check_controllers(stamp_ns)
        self._act(self._schedule.on_command(stamp_ns, voltage, self._plant.k, now_ns))

    def _act(self, decision: CommandDecision) -> None:
        if decision.cleared:
            self.get_logger().info('voltage commands are back: watchdog cleared')
        if decision.step is not None:
            self._advance(decision.step)
        elif decision.resend:
            self._publish_sample()

    def _check_controllers(self, stamp_ns: int) -> None:
        """A sample was answered more often than it was published: if the graph holds more than
        one command publisher, two controllers drive this plant. Latch 0 V until flm/reset.
        """
        infos = self.get_publishers_info_by_topic(self._command_sub.topic_name)
        if not self._schedule.on_publishers(len(infos)):
            return  # one publisher sending twice (a test's hostile publisher): not a second rig
        names = self.command_publishers = self._command_publisher_names()
        self.get_logger().error(
            f'{len(infos)} publishers answer on {self._command_sub.topic_name} '
            f"({', '.join(names)}; sample {stamp_ns * 1e-9:.6f} s answered twice): applying 0 V "
            'until flm/reset; run one controller per plant')
        self._publish_diagnostics()

    def _command_publisher_names(self) -> list[str]:
        """Full names of the nodes publishing on our command topic; one that discovery has not
        named yet (``_NODE_NAME_UNKNOWN_``, seen in a latch report under load) is ``(not yet
        named)`` until a later report, which asks again.
        """
        return sorted({f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                       if info.node_name != UNNAMED_NODE else '(not yet named)'
                       for info in self.get_publishers_info_by_topic(self._command_sub.topic_name)})

    def _other_clock_publishers(self) -> list[str]:
        """Full names of the other publishers on our /clock topic, one entry per publisher.

        The endpoints are counted, not the names: a second plant_node started without a namespace
        has this node's full name, and leaving out every publisher so named hid it (both plants
        said ``clock_publishers: 1`` while their samples interleaved on one topic). This node owns
        one /clock publisher, so each further one under its name is another node's, listed as
        ``<name> (another node of this name)``. (rclpy in Jazzy does not give a publisher its own
        GID to compare with the endpoints' GIDs.)

        A node that died without leaving the graph stays listed until the middleware's lease
        runs out (Fast DDS: 20 s after a SIGKILL). A publisher whose node discovery has not named
        yet (rmw reports ``_NODE_NAME_UNKNOWN_`` for a few milliseconds after the endpoint appears)
        is left out until it is named, so a report always names the node it is about.
        """
        others = []
        if self.count_publishers(self._clock_pub.topic_name) > 1:  # else ours only: no names
            me = self.get_fully_qualified_name()
            names = [f"{info.node_namespace.rstrip('/')}/{info.node_name}"
                     for info in self.get_publishers_info_by_topic(self._clock_pub.topic_name)
                     if info.node_name != UNNAMED_NODE]
            namesakes = max(0, names.count(me) - 1)
            others = sorted([name for name in names if name != me]
                            + [f'{me} (another node of this name)'] * namesakes)
        if others and others != getattr(self, '_clocks_reported', None):
            self.get_logger().error(f"another /clock publisher on this graph: {', '.join(others)}")
        self._clocks_reported = others
        return others

    def _sync_step_timer(self) -> None:
        """Realtime: the tick runs only while the clock does (not paused, not past stop_time).

        A paused or stopped plant would otherwise wake at the plant rate to do nothing (at 1 kHz
        about a tenth of a core here, taken from the nodes starting beside it).
        """
        if self._step_timer is None:
            return
        if not self._schedule.running(self._plant.k):
            self._step_timer.cancel()
        elif self._step_timer.is_canceled():
            self._step_timer.reset()

    def _on_realtime_tick(self) -> None:
        self._flush_pending()  # an overrun tick came before the slack
        if self._diagnostics_due:
            self._diagnostics_ticks += 1
            if self._diagnostics_ticks > 1:
                self._publish_diagnostics()  # no slack came (another executor spins this node)
        self._take_commands()
        command = self._schedule.on_realtime_tick(self._plant.k, time.monotonic_ns(),
                                                  self._step_timer.time_until_next_call)
        if command is None:
            self._sync_step_timer()
        else:
            self._advance(command)

    def _on_watchdog_tick(self) -> None:
        self._take_commands()  # realtime, paused or stopped too: every command counted within 10 ms
        decision = self._schedule.on_watchdog_tick(self._plant.k, time.monotonic_ns())
        if decision.tripped:
            self.get_logger().warning(
                f"no valid voltage command for {self._values['command_timeout']:g} s: applying 0 V "
                'and stepping at real-time pace until commands return')
        for _ in range(decision.coast):
            # Free-run at real-time pace with 0 V, as the motor would coast on the bench.
            self._advance(0.0)
        if decision.resend:
            self._publish_sample()
        self._flush_clock()  # a coast's

    # -- services --------------------------------------------------------------------------------
    def _on_reset(self, request, response):
        self._take_commands()  # those received before the reset answer the old run
        # The core's counters restart with the run; /diagnostics keeps counting since start-up.
        for name, value in self._core_counts().items():
            self._counted_before_reset[name] += value
        self._plant.reset()
        self._reading = None
        self._schedule.reset(time.monotonic_ns())
        self._sync_step_timer()
        self._publish_sample()
        response.success = True
        response.message = 'plant reset to the initial state at t = 0'
        self.get_logger().info(response.message)
        return response

    def _on_pause(self, request, response):
        self._take_commands()
        self._schedule.pause(bool(request.data), time.monotonic_ns())
        self._sync_step_timer()
        response.success = True
        response.message = 'paused' if self.paused else 'running'
        if not self.paused:
            self._publish_sample()
        else:
            self._flush_tap()  # a paused run's samples are in the bag at once
        self.get_logger().info(f'plant {response.message} at t = {self.stamp_ns * 1e-9:.6f} s')
        return response

    # -- diagnostics -------------------------------------------------------------------------------
    def _core_counts(self) -> dict:
        p = self._plant
        return {'rejected_samples': p.rejected_commands, 'saturated_samples': p.saturated_samples,
                'interlock_trips': p.interlock_trips}

    def counters(self) -> dict:
        """The fault counters reported on ``/diagnostics``, counted since the node started.

        ``rejected_commands`` counts non-finite commands on receipt, ``rejected_samples`` the
        samples stepped at 0 V because of one; ``stale_commands`` those whose stamp answers no
        sample the plant can step (lockstep: not the current one; realtime: from the future or
        older than the command held).
        """
        core = {name: value + self._counted_before_reset[name]
                for name, value in self._core_counts().items()}
        schedule = self._schedule
        return {
            'sim_time': self.stamp_ns * 1e-9,
            'rejected_commands': schedule.rejected_commands,
            'rejected_samples': core['rejected_samples'],
            'saturated_samples': core['saturated_samples'],
            'saturation_time': core['saturated_samples'] * self._period_ns * 1e-9,
            'interlock_trips': core['interlock_trips'],
            'interlock_latched': self._plant.interlock_latched,
            'watchdog_trips': schedule.watchdog.trips,
            'watchdog_active': schedule.watchdog.active,
            'watchdog_samples': schedule.watchdog_samples,
            'late_commands': schedule.commands.late,
            'missing_commands': schedule.commands.missing,
            'stale_commands': schedule.stale_commands,
            'rejected_parameters': self._guard.rejected,
            **self.timing(),
            'controller_conflicts': schedule.latch.conflicts,
            'conflict_latched': schedule.latch.latched,
        }

    def timing(self) -> dict:
        """Realtime accounting and the latency histogram, as reported on ``/diagnostics``
        (:meth:`flm_core.rig_schedule.PlantSchedule.timing`).
        """
        return self._schedule.timing()

    @property
    def _diagnostics_due(self) -> bool:
        """Realtime: a report fell due and waits for a tick's slack."""
        return self._diagnostics_ticks is not None

    def _publish_diagnostics(self) -> None:
        # The samples before a report go out before it: the report from the end of a run comes
        # with the run's last batch (flm run waits for both in the recorder's counts).
        self._flush_tap()
        counters = self.counters()
        counters['loop_rate'] = self._schedule.loop_rate(time.monotonic_ns())
        status = DiagnosticStatus()
        # The node's full name and a hardware_id per namespace: /diagnostics is global, and two
        # rigs on one graph (-r __ns:=/rig2) must be told apart by their reports.
        status.name = f'{self.get_fully_qualified_name()}: plant'
        status.hardware_id = rig_hardware_id(self.get_namespace())
        problems = []
        clocks = self._other_clock_publishers()
        if clocks:
            problems.append(f"another /clock publisher on this graph ({', '.join(clocks)}): "
                            'two rigs share one sim time; remap /clock per rig')
        if counters['conflict_latched'] and '(not yet named)' in self.command_publishers:
            self.command_publishers = self._command_publisher_names()
        problems += status_problems(counters, self._reported, self.command_publishers)
        self._reported = counters
        status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        if counters['conflict_latched'] or clocks:
            status.level = DiagnosticStatus.ERROR
        status.message = '; '.join(problems) or ('paused' if self.paused else 'running')
        status.values = [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
        status.values.append(KeyValue(key='clock_publishers', value=str(1 + len(clocks))))
        status.values.append(KeyValue(key='scheduling', value=self._scheduling))
        status.values += [KeyValue(key=k, value=str(v)) for k, v in self._matches.counts().items()]
        if self.command_publishers:
            status.values.append(KeyValue(key='command_publishers',
                                          value=','.join(self.command_publishers)))
        array = DiagnosticArray()
        array.header.stamp = stamp_from_nanoseconds(self.stamp_ns)
        array.status = [status]
        self._diagnostics_pub.publish(array)
        self._diagnostics_ticks = None

    def destroy_node(self) -> None:
        """Send the tap's last batch, then destroy the node."""
        try:
            self._flush_tap()
        except Exception:  # the context is already shut down: nobody to send it to
            pass
        super().destroy_node()


def plant_node_specs(preset: str = 'paper') -> SpecTable:
    """Every parameter ``plant_node`` declares (besides ``use_sim_time``), as it declares them."""
    return SpecTable([_live(s) for s in plant_specs(preset)]) + NODE_SPECS


def _live(spec: ParameterSpec) -> ParameterSpec:
    """The plant's model settings are fixed once built: read-only unless listed in _LIVE."""
    if spec.name in _LIVE or spec.read_only:
        return spec
    return ParameterSpec(**{**spec.__dict__, 'read_only': True})


def main(args=None) -> None:
    """Run ``plant_node`` until shut down."""
    run_node(PlantNode, args)


if __name__ == '__main__':
    main()
