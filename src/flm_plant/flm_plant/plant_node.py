"""``plant_node``: the simulated rig on the ROS graph; it owns simulated time.

Each sample it publishes the true state (``flm/joint_states``), the sensor readings
(``flm/measured_joint_states``), the voltage the amplifier applied over the step just taken
(``flm/applied_voltage``, stamped with the step's start) and ``/clock``, in that order. It listens
to ``flm/voltage_command``.

``mode: lockstep`` (default)
    The plant steps from ``t_k`` only once it holds a command stamped ``t_k``, i.e. computed from
    the state it published; the run is then identical whatever the machine's load. It re-sends the
    current sample every ``resend_period`` while waiting (a controller that starts late still
    gets it).
``mode: realtime``
    A wall-clock timer steps at ``rate``; the newest command is held (ZOH). Every stepped sample is
    counted once: its own command on time, the previous sample's (late), an older one or none
    (missing), or 0 V held by the watchdog, so ``on_time + late + missing + held == samples``.
    Ticks the plant itself could not make (its timer fired more than a period late, e.g. no CPU)
    are ``overruns``; ``drift`` is sim time minus wall time since the clock started (paused time
    left out). Both modes time every command's state->command latency into a histogram.

Safety as on a real amplifier, whatever the controller sends: non-finite commands give 0 V and are
counted; the voltage is clamped to ``amplifier.voltage_limit``; ``|alpha| > deflection_limit``
latches 0 V until reset; no valid command for ``command_timeout`` (wall) -> 0 V, logged once,
counted, and the plant steps on at real-time pace until commands return. In lockstep the watchdog
arms at the first valid command: before it, the plant waits at t = 0 for its controller.
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock as RclpyClock
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.plant import FlexibleLinkPlant, PlantSettings, plant_specs
from flm_ros_common.executor import (
    EndpointMatches,
    HotPath,
    HotSubscription,
    run_node,
)
from flm_ros_common.interface import (
    DATA_QOS_DEPTH,
    DIAGNOSTICS_QOS_DEPTH,
    TOPICS,
    UNNAMED_NODE,
    nanoseconds_from_stamp,
    rig_hardware_id,
    stamp_from_nanoseconds,
    state_message,
    voltage_from_message,
    voltage_message,
)
from flm_ros_common.live import LIVE_RATE_SPEC, LiveCopy
from flm_ros_common.ros_parameters import ParameterGuard, declare_specs, descriptor_for

__all__ = ['PlantNode', 'NODE_SPECS', 'plant_node_specs', 'main']

DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DATA_QOS_DEPTH,
                      reliability=ReliabilityPolicy.RELIABLE)

#: Settings of the node itself (the model and rig settings come from :func:`plant_specs`).
NODE_SPECS = SpecTable([
    ParameterSpec('rate', 1000.0, 'plant sample rate (Hz)', 1.0, 10000.0, read_only=True),
    ParameterSpec('mode', 'lockstep', 'lockstep (deterministic) or realtime (wall-clock timer)',
                  choices=('lockstep', 'realtime'), read_only=True),
    ParameterSpec('command_timeout', 0.5,
                  'watchdog: no valid command for this long (wall s) -> 0 V', 0.001, 60.0),
    ParameterSpec('resend_period', 0.2,
                  'lockstep: re-send the current sample if no command came for this long (wall s)',
                  0.001, 10.0),
    ParameterSpec('stop_time', 0.0,
                  'stop stepping once sim time reaches this (s); 0 = run until shut down',
                  0.0, 1.0e6),
    ParameterSpec('start_paused', False, 'start paused (resume with the flm/pause service)'),
    ParameterSpec('diagnostics_period', 1.0, 'period of /diagnostics (wall s)', 0.05, 60.0),
    LIVE_RATE_SPEC,
])

#: Samples whose publications, answers and first publish time are kept (the two-controller check
#: and the latency histogram).
_ANSWERS_KEPT = 4096

#: How late (s) a 10 ms watchdog tick may be before the delay counts as the plant's own deafness.
_WATCHDOG_SLACK = 0.05

#: Upper edges (us) of the state->command latency histogram on /diagnostics; one more bin holds
#: the rest (``latency_over_5000us``).
LATENCY_EDGES_US = (250, 500, 750, 1000, 1500, 2000, 3000, 5000)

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

        # Reported on /diagnostics at once when one changes: flm run resumes only then.
        self._matches = EndpointMatches(on_change=self._publish_diagnostics)
        per_sample = self._matches.publisher_options()
        self._clock_pub = self._matches.watch(self.create_publisher(Clock, '/clock', 10, **per_sample))
        self._state_pub = self._matches.watch(self.create_publisher(
            JointState, TOPICS['joint_states'], DATA_QOS, **per_sample))
        self._measured_pub = self._matches.watch(self.create_publisher(
            JointState, TOPICS['measured'], DATA_QOS, **per_sample))
        self._applied_pub = self._matches.watch(self.create_publisher(
            JointState, TOPICS['applied_voltage'], DATA_QOS, **per_sample))
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', DIAGNOSTICS_QOS_DEPTH)
        # What viewers read (flm/live/*): a viewer on the per-sample topics would slow the loop.
        self._state_live, self._measured_live, self._applied_live = (
            LiveCopy(self, JointState, TOPICS[role], values['live_rate'])
            for role in ('joint_states', 'measured', 'applied_voltage'))
        self._command_sub = self._matches.watch(self.create_subscription(
            JointState, TOPICS['voltage_command'], self._on_command, DATA_QOS,
            **self._matches.subscription_options()))
        self.create_service(Trigger, 'flm/reset', self._on_reset)
        self.create_service(SetBool, 'flm/pause', self._on_pause)

        self.paused = bool(values['start_paused'])
        self.late_commands = 0
        self.missing_commands = 0
        self.on_time_commands = 0
        self.realtime_samples = 0
        self.overruns = 0
        self._overruns_before = 0  # overruns of the clock segments before the current one
        self._drift_before_ns = 0
        self._segment = None  # (wall ns, k) of the current segment's first tick, or None
        self._segment_drift_ns = 0
        self.latency_histogram = [0] * (len(LATENCY_EDGES_US) + 1)
        self.latency_max_ns = 0
        self.stale_commands = 0
        self.rejected_commands = 0
        self._counted_before_reset = dict.fromkeys(('rejected_samples', 'saturated_samples',
                                                    'interlock_trips'), 0)
        self.watchdog_trips = 0
        self.watchdog_samples = 0
        # One plant, one controller: a controller answers each publication of a sample at most
        # once, so more answers to a sample than its publications means a second answerer. The
        # wall time of the first publish times the first answer (the latency histogram).
        self._publications = {}  # stamp_ns -> [publications, answers, wall ns of first publish]
        self.controller_conflicts = 0
        self.conflict_latched = False
        self.command_publishers: list[str] = []
        self._next_publisher_check = 0.0
        self.watchdog_active = False
        self._watchdog_stamp = 0  # sample the last trip happened at: older answers prove nothing
        # Lockstep waits for its first controller; the watchdog arms at the first valid command,
        # so a controller that starts late does not find the run already advanced at 0 V.
        self._armed = False
        self._latest_command = None  # (stamp_ns, voltage) newest received
        self._last_valid_wall = time.monotonic()
        self._last_watchdog_tick = time.monotonic()
        self._last_publish_wall = time.monotonic()
        self._started_wall = time.monotonic()
        self._steps_since_diagnostics = 0
        self._values = values

        self._guard = ParameterGuard(self, specs, values, check=self._check, apply=self._apply)
        # Every timer on the steady clock: with use_sim_time on (a blanket `/**: use_sim_time:
        # true` in a params file) the node clock is our own /clock, which stands still exactly
        # when the watchdog must fire, and the realtime loop would never start.
        self._steady = RclpyClock(clock_type=ClockType.STEADY_TIME)
        self._watchdog_timer = self.create_timer(0.01, self._on_watchdog_tick, clock=self._steady)
        self._diagnostics_timer = self.create_timer(values['diagnostics_period'],
                                                    self._publish_diagnostics, clock=self._steady)
        self._step_timer = None
        if self._mode == 'realtime':
            self._step_timer = self.create_timer(self._period_ns * 1e-9, self._on_realtime_tick,
                                                 clock=self._steady)
            self._sync_step_timer()
        self._publish_sample()
        self.get_logger().info(
            f"plant ready: mode={self._mode} rate={values['rate']:g} Hz preset={preset} "
            f"disturbance={values['disturbance.enabled']} paused={self.paused}")

    def hot_path(self) -> HotPath:
        """The per-sample path (:class:`flm_ros_common.executor.HotPathExecutor`): every command in
        order, the realtime tick, and the 10 ms watchdog tick (served with the rest every 20 ms
        it could fire 20 ms late, and a lockstep resend or a coast wait that long).
        """
        timers = [self._step_timer] if self._step_timer is not None else []
        return HotPath(subscriptions=[HotSubscription(self._command_sub)],
                       timers=[*timers, self._watchdog_timer])

    # -- configuration ---------------------------------------------------------------------
    @staticmethod
    def _settings(values) -> PlantSettings:
        return PlantSettings.from_mapping({k: v for k, v in values.items() if k in plant_specs(
            values['preset'])})

    def _check(self, values) -> None:
        self._settings(values)

    def _apply(self, changed, values) -> None:
        self._values = values
        if {'amplifier.voltage_limit', 'deflection_limit'} & set(changed):
            # Only the amplifier and interlock change: keep the stepper, state and counters.
            self._plant.settings = self._settings(values)
        if 'stop_time' in changed:
            self._sync_step_timer()
        if 'diagnostics_period' in changed:
            self._diagnostics_timer.cancel()
            self.destroy_timer(self._diagnostics_timer)
            self._diagnostics_timer = self.create_timer(values['diagnostics_period'],
                                                        self._publish_diagnostics, clock=self._steady)

    # -- time and publishing -----------------------------------------------------------------
    @property
    def plant(self) -> FlexibleLinkPlant:
        """The simulated rig (read-only use in tests)."""
        return self._plant

    @property
    def stamp_ns(self) -> int:
        """Sim time of the current sample (ns)."""
        return self._plant.k * self._period_ns

    def _stopped(self) -> bool:
        stop = self._values['stop_time']
        return stop > 0.0 and self.stamp_ns >= round(stop * 1e9)

    def _publish_sample(self, applied: tuple | None = None) -> None:
        """Publish the current sample; ``applied`` = (stamp, voltage) of the step just taken.

        The state goes first, the sensor reading and the applied voltage next (what the
        controller and an observer wait for), ``/clock`` last: each publish costs the
        middleware ~0.1 ms here, and the controller computes its answer while the rest go out.
        """
        stamp = stamp_from_nanoseconds(self.stamp_ns)
        # A re-sent sample carries the same reading: drawing new gauge noise on a resend would make
        # a lockstep run depend on how often the plant had to wait.
        if self._reading is None or self._reading[0] != self._plant.k:
            self._reading = (self._plant.k, self._plant.measure())
        reading = self._reading[1]
        state = state_message(stamp, self._plant.state)
        self._state_pub.publish(state)
        measured = JointState()
        measured.header.stamp = stamp
        measured.name = ['hub', 'link']
        measured.position = [reading.encoder_angle, reading.gauge_deflection]
        self._measured_pub.publish(measured)
        if applied is not None:
            applied_msg = voltage_message(*applied)
            self._applied_pub.publish(applied_msg)
        self._clock_pub.publish(Clock(clock=stamp))
        # After the loop's own publishes: the controller is computing while these go out.
        self._state_live.offer(self.stamp_ns, state)
        self._measured_live.offer(self.stamp_ns, measured)
        if applied is not None:
            self._applied_live.offer(nanoseconds_from_stamp(applied[0]), applied_msg)
        self._last_publish_wall = time.monotonic()
        record = self._publications.get(self.stamp_ns)
        if record is None:
            self._publications[self.stamp_ns] = [1, 0, time.monotonic_ns()]
            if len(self._publications) > _ANSWERS_KEPT:
                del self._publications[next(iter(self._publications))]
        else:
            record[0] += 1

    def _advance(self, command: float) -> None:
        if self.conflict_latched:
            command = 0.0
        stamp = stamp_from_nanoseconds(self.stamp_ns)
        applied = self._plant.step(command)
        self._steps_since_diagnostics += 1
        self._publish_sample((stamp, applied))
        if self._stopped():
            # At once: a recorder holding this report has the run's counters (flm run waits for it).
            self._publish_diagnostics()

    # -- commands ------------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        stamp_ns = nanoseconds_from_stamp(msg.header.stamp)
        record = self._publications.get(stamp_ns)
        if record is not None:
            record[1] += 1
            if record[1] == 1:
                self._time_latency(time.monotonic_ns() - record[2])
            elif record[1] > record[0] and not self.conflict_latched:
                self._on_second_answer(stamp_ns)
        voltage = voltage_from_message(msg)
        valid = math.isfinite(voltage)
        if not valid:
            # Counted on receipt: a realtime tick applies only the newest command, and every bad
            # one must show on /diagnostics, also those a tick never applied.
            self.rejected_commands += 1
        if self._mode == 'lockstep':
            self._on_lockstep_command(stamp_ns, voltage, valid)
        else:
            self._on_realtime_command(stamp_ns, voltage, valid)

    def _on_lockstep_command(self, stamp_ns: int, voltage: float, valid: bool) -> None:
        if self.paused or self._stopped():
            return
        if self.watchdog_active:
            # Coasting at real-time pace, the plant is always ahead of a returning controller, so
            # its answers never match the current stamp: any valid answer to a sample published
            # since the trip means commands are back. Hold here and wait for the current one.
            if valid and self._watchdog_stamp <= stamp_ns <= self.stamp_ns:
                self._feed_watchdog()
                self._leave_watchdog()
                if stamp_ns == self.stamp_ns:
                    self._advance(voltage)
                    return
                self._publish_sample()
            self.stale_commands += 1
            return
        if stamp_ns != self.stamp_ns:
            if valid and self._watchdog_stamp <= stamp_ns < self.stamp_ns:
                # An answer to an earlier sample (a re-send's duplicate, or a controller working
                # through the states it missed after a cut or the watchdog): late, but alive.
                self._feed_watchdog()
            self.stale_commands += 1
            return
        if valid:
            self._feed_watchdog()
        self._advance(voltage)

    def _on_realtime_command(self, stamp_ns: int, voltage: float, valid: bool) -> None:
        latest = self._latest_command
        if stamp_ns > self.stamp_ns or (latest is not None and stamp_ns < latest[0]):
            # Answers no sample published yet, or older than the command held: never applied.
            self.stale_commands += 1
            return
        self._latest_command = (stamp_ns, voltage)
        if valid:
            self._feed_watchdog()
            if self.watchdog_active:
                self._leave_watchdog()

    def _time_latency(self, latency_ns: int) -> None:
        """Count the first answer to a sample in the state->command latency histogram."""
        latency_us = latency_ns / 1000.0
        index = 0
        for edge in LATENCY_EDGES_US:
            if latency_us <= edge:
                break
            index += 1
        self.latency_histogram[index] += 1
        self.latency_max_ns = max(self.latency_max_ns, latency_ns)

    def _end_segment(self) -> None:
        """Close the clock's current run of ticks (pause, stop, reset): its overruns and drift are
        kept, and the next tick starts a new one.
        """
        if self._segment is not None:
            self._overruns_before = self.overruns
            self._drift_before_ns += self._segment_drift_ns
            self._segment_drift_ns = 0
            self._segment = None

    def _account_tick(self) -> None:
        """Overruns and drift of the realtime clock at a tick, before it steps.

        The segment starts at its first tick; by the n-th tick after it, ``n`` ticks are due at
        ``period`` each. rcl's timer skips the periods it missed when its callback runs late, so
        every tick due and not made is one the plant could not make: it shows as an overrun, and
        sim time falls behind wall time by a period.
        """
        now = time.monotonic_ns()
        if self._segment is None:
            # Anchored on the timer's schedule, not on this tick's (possibly late) wall time: the
            # executor has already called the timer, so its next call is one period after the
            # time this tick was due.
            until_next = self._step_timer.time_until_next_call()
            due_at = now + until_next - self._period_ns if until_next is not None else now
            self._segment = (min(now, due_at), self._plant.k)
            return
        wall0, k0 = self._segment
        made = self._plant.k - k0
        due = (now - wall0) // self._period_ns
        self.overruns = max(self.overruns, self._overruns_before + due - made)
        self._segment_drift_ns = made * self._period_ns - (now - wall0)

    @property
    def drift(self) -> float:
        """Realtime: sim time minus wall time (s) over the clock's running time; negative when the
        plant falls behind.
        """
        return (self._drift_before_ns + self._segment_drift_ns) * 1e-9

    def _on_second_answer(self, stamp_ns: int) -> None:
        """A sample was answered more often than it was published: if the graph holds more than
        one command publisher, two controllers drive this plant. Latch 0 V until flm/reset.
        """
        now = time.monotonic()
        if now < self._next_publisher_check:
            return
        # A graph query per duplicate would slow a plant flooded by one publisher; twice a second
        # is enough to catch a second controller, which answers every sample.
        self._next_publisher_check = now + 0.5
        infos = self.get_publishers_info_by_topic(self._command_sub.topic_name)
        if len(infos) < 2:
            return  # one publisher sending twice (a test's hostile publisher): not a second rig
        self.conflict_latched = True
        self.controller_conflicts += 1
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

    def _feed_watchdog(self) -> None:
        self._last_valid_wall = time.monotonic()
        self._armed = True

    def _sync_step_timer(self) -> None:
        """Realtime: the tick runs only while the clock does (not paused, not past stop_time).

        A paused or stopped plant would otherwise wake at the plant rate to do nothing (at 1 kHz
        about a tenth of a core here, taken from the nodes starting beside it).
        """
        if self._step_timer is None:
            return
        if self.paused or self._stopped():
            self._step_timer.cancel()
        elif self._step_timer.is_canceled():
            self._step_timer.reset()

    def _on_realtime_tick(self) -> None:
        if self.paused or self._stopped():
            self._end_segment()
            self._sync_step_timer()
            return
        self._account_tick()
        command = 0.0
        latest = self._latest_command
        self.realtime_samples += 1
        if self.watchdog_active:
            command = 0.0
            self.watchdog_samples += 1
        elif latest is None or latest[0] < self.stamp_ns - self._period_ns:
            self.missing_commands += 1
            command = latest[1] if latest is not None else 0.0
        else:
            if latest[0] != self.stamp_ns:
                self.late_commands += 1
            else:
                self.on_time_commands += 1
            command = latest[1]
        self._advance(command)

    def _on_watchdog_tick(self) -> None:
        now = time.monotonic()
        # A late tick means this process could not listen (a long callback such as a big parameter
        # request, or no CPU): commands may be waiting in its queue, so that time is not the
        # controller's silence.
        deaf = now - self._last_watchdog_tick - _WATCHDOG_SLACK
        self._last_watchdog_tick = now
        if deaf > 0.0:
            self._last_valid_wall += deaf
        if self.paused or self._stopped():
            self._last_valid_wall = now
            return
        armed = self._armed or self._mode == 'realtime'
        if (armed and not self.watchdog_active
                and now - self._last_valid_wall > self._values['command_timeout']):
            self.watchdog_active = True
            self.watchdog_trips += 1
            self._watchdog_stamp = self.stamp_ns
            self._watchdog_started = now
            self._watchdog_steps = 0
            self.get_logger().warning(
                f"no valid voltage command for {self._values['command_timeout']:g} s: applying 0 V "
                'and stepping at real-time pace until commands return')
        if self.watchdog_active:
            if self._mode == 'lockstep':
                # Free-run at real-time pace with 0 V, as the motor would coast on the bench.
                due = int((now - self._watchdog_started) / (self._period_ns * 1e-9))
                for _ in range(max(0, due - self._watchdog_steps)):
                    if self._stopped():
                        break
                    self._advance(0.0)
                    self._watchdog_steps += 1
                    self.watchdog_samples += 1
            return
        if (self._mode == 'lockstep'
                and now - self._last_publish_wall > self._values['resend_period']):
            self._publish_sample()

    def _leave_watchdog(self) -> None:
        self.watchdog_active = False
        self.get_logger().info('voltage commands are back: watchdog cleared')

    # -- services --------------------------------------------------------------------------------
    def _on_reset(self, request, response):
        # The core's counters restart with the run; /diagnostics keeps counting since start-up.
        for name, value in self._core_counts().items():
            self._counted_before_reset[name] += value
        self._plant.reset()
        self._reading = None
        self._end_segment()
        self._publications.clear()
        self.conflict_latched = False
        self.watchdog_active = False
        self._watchdog_stamp = 0
        self._last_valid_wall = time.monotonic()
        self._latest_command = None
        self._sync_step_timer()
        self._publish_sample()
        response.success = True
        response.message = 'plant reset to the initial state at t = 0'
        self.get_logger().info(response.message)
        return response

    def _on_pause(self, request, response):
        self.paused = bool(request.data)
        self._end_segment()
        self._sync_step_timer()
        self._last_valid_wall = time.monotonic()
        response.success = True
        response.message = 'paused' if self.paused else 'running'
        if not self.paused:
            if self.watchdog_active:
                # Coast on from here: the paused time is not owed as a burst of 0 V samples.
                self._watchdog_started = time.monotonic()
                self._watchdog_steps = 0
            self._publish_sample()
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
        return {
            'sim_time': self.stamp_ns * 1e-9,
            'rejected_commands': self.rejected_commands,
            'rejected_samples': core['rejected_samples'],
            'saturated_samples': core['saturated_samples'],
            'saturation_time': core['saturated_samples'] * self._period_ns * 1e-9,
            'interlock_trips': core['interlock_trips'],
            'interlock_latched': self._plant.interlock_latched,
            'watchdog_trips': self.watchdog_trips,
            'watchdog_active': self.watchdog_active,
            'watchdog_samples': self.watchdog_samples,
            'late_commands': self.late_commands,
            'missing_commands': self.missing_commands,
            'stale_commands': self.stale_commands,
            'rejected_parameters': self._guard.rejected,
            **self.timing(),
            'controller_conflicts': self.controller_conflicts,
            'conflict_latched': self.conflict_latched,
        }

    def timing(self) -> dict:
        """Realtime accounting and the latency histogram, as reported on ``/diagnostics``.

        ``realtime_samples`` = ``on_time_commands + late_commands + missing_commands`` + the
        watchdog's realtime samples; ``overruns`` and ``drift`` are explained in the module
        docstring; ``latency_le_<N>us`` counts first answers to a sample within N us of its
        publication (not cumulative), ``latency_max_ms`` the slowest.
        """
        values = {'realtime_samples': self.realtime_samples,
                  'on_time_commands': self.on_time_commands,
                  'overruns': self.overruns, 'drift': self.drift}
        for edge, count in zip(LATENCY_EDGES_US, self.latency_histogram):
            values[f'latency_le_{edge}us'] = count
        values[f'latency_over_{LATENCY_EDGES_US[-1]}us'] = self.latency_histogram[-1]
        values['latency_max_ms'] = self.latency_max_ns * 1e-6
        return values

    def _publish_diagnostics(self) -> None:
        now = time.monotonic()
        elapsed = max(now - getattr(self, '_diagnostics_wall', self._started_wall), 1e-9)
        self._diagnostics_wall = now
        counters = self.counters()
        counters['loop_rate'] = self._steps_since_diagnostics / elapsed
        self._steps_since_diagnostics = 0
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
        if counters['conflict_latched']:
            problems.append(f"{len(self.command_publishers)} controllers on one plant "
                            f"({', '.join(self.command_publishers)}): 0 V latched until reset")
        if counters['interlock_latched']:
            problems.append('deflection interlock latched (0 V until reset)')
        if counters['watchdog_active']:
            problems.append('watchdog: no valid commands, 0 V applied')
        # Counts that grew since the last report: a monitor that shows only the level sees them.
        before = getattr(self, '_reported', {})
        for key, text in (('late_commands', 'late commands'), ('missing_commands', 'missing commands'),
                          ('overruns', 'ticks the plant could not make (overruns)'),
                          ('rejected_commands', 'non-finite commands rejected')):
            if counters[key] > before.get(key, 0):
                problems.append(f'{counters[key] - before.get(key, 0)} {text}')
        self._reported = counters
        status.level = DiagnosticStatus.WARN if problems else DiagnosticStatus.OK
        if counters['conflict_latched'] or clocks:
            status.level = DiagnosticStatus.ERROR
        status.message = '; '.join(problems) or ('paused' if self.paused else 'running')
        status.values = [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
        status.values.append(KeyValue(key='clock_publishers', value=str(1 + len(clocks))))
        status.values += [KeyValue(key=k, value=str(v)) for k, v in self._matches.counts().items()]
        if self.command_publishers:
            status.values.append(KeyValue(key='command_publishers',
                                          value=','.join(self.command_publishers)))
        array = DiagnosticArray()
        array.header.stamp = stamp_from_nanoseconds(self.stamp_ns)
        array.status = [status]
        self._diagnostics_pub.publish(array)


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
