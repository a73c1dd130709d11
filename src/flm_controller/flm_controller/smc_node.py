"""Common node plumbing of the sliding-mode controller nodes (``csmc_node``, ``ismc_node``, and the
link-damping ``dcsmc_node``, ``dismc_node``).

The node subscribes to a state topic (``state_topic``, default the plant's true state), computes the
law from :mod:`flm_core.laws` and publishes the voltage stamped with the time of the state it
answers (``flm/voltage_command``). The reference and the controller's internals
(``flm/reference``, ``flm/controller_state``) go out per sample only with ``publish_internals``
on: they are deterministic functions of the parameters and the states answered, and ``flm
analyze`` recomputes them from a bag (:mod:`flm_core.law_replay`); each parameter snapshot on
``flm/node_parameters`` is stamped with the first sample time it applies to, for that replay.
Their live copies (``flm/live/...``, for viewers) go out at ``live_rate`` either way. Gains, reference,
nominal model and, for the link-damping laws, the ``damping.*`` surface design of
:mod:`flm_core.damping` are parameters that take effect on the next sample; a jump back in the
state's time (the plant was reset) or the ``~/reset`` service clears the integral state.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from flm_core.damping import DAMPING_SPECS
from flm_core.laws import CONTROLLER_SPECS, DAMPED_KINDS, make_controller, retune_from_values
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.references import REFERENCE_SPECS
from flm_ros_common.executor import EndpointMatches, HotPath, HotSubscription
from flm_ros_common.interface import (
    CONTROLLER_STATE_NAMES,
    MOTOR_NAMES,
    REFERENCE_NAMES,
    TOPIC_SPECS,
    TOPICS,
    LoopReport,
    named_values_message,
    stamp_from_nanoseconds,
    state_from_arrays,
)
from flm_ros_common.joint_state_cdr import JointStateDecoder, JointStateEncoder
from flm_ros_common.live import LIVE_RATE_SPEC, LiveCopy
from flm_ros_common.qos import topic_qos
from flm_ros_common.ros_parameters import ParameterGuard, declare_specs
from flm_ros_common.scheduling import REALTIME_PRIORITY_SPEC, apply_realtime_priority

__all__ = ['SmcNode', 'CONTROLLER_NODE_SPECS']

CONTROLLER_NODE_SPECS = SpecTable([
    ParameterSpec('state_topic', TOPICS['joint_states'],
                  'JointState topic with [theta, alpha] positions and velocities to feed back '
                  f"(true state {TOPICS['joint_states']}, or {TOPICS['observer_state']})",
                  read_only=True),
    ParameterSpec('diagnostics_period', 1.0, 'period of /diagnostics (wall s)', 0.05, 60.0,
                  read_only=True),
    ParameterSpec('publish_internals', False,
                  f"publish {TOPICS['reference']} and {TOPICS['controller_state']} every sample "
                  '(two more messages per sample; flm analyze recomputes both from a bag without '
                  'them)', read_only=True),
    LIVE_RATE_SPEC,
    REALTIME_PRIORITY_SPEC,
])


class SmcNode(Node):
    """A sliding-mode controller node; subclasses set :attr:`kind`.

    Parameters
    ----------
    node_name : str, optional
        Defaults to ``<kind>_node``.
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).
    """

    kind = 'smc'

    executable = 'smc_node'

    @classmethod
    def parameter_specs(cls) -> SpecTable:
        """Every parameter this node declares: law, damping design (dcsmc/dismc), reference, node."""
        law = CONTROLLER_SPECS + DAMPING_SPECS if cls.kind in DAMPED_KINDS else CONTROLLER_SPECS
        return law + REFERENCE_SPECS + CONTROLLER_NODE_SPECS

    def __init__(self, node_name: str | None = None, **kwargs) -> None:
        super().__init__(node_name or f'{self.kind}_node', **kwargs)
        # use_sim_time defaults to true for controllers; an explicit -p use_sim_time:=false wins.
        if 'use_sim_time' not in self._parameter_overrides:
            self.set_parameters([Parameter('use_sim_time', value=True)])
        specs = self.parameter_specs()
        values = declare_specs(self, specs)
        self.controller = make_controller(self.kind, values)
        self.samples = 0
        self.resets = 0
        self.bad_states = 0
        self._last_stamp_ns = None
        self._guard = ParameterGuard(self, specs, values,
                                     check=lambda v: make_controller(self.kind, v),
                                     apply=self._apply, stamp=self._applies_from)
        # Reported on /diagnostics at once when one changes: flm run resumes the plant only then.
        self._scheduling = 'time-sharing'  # until the process's threads exist (end of __init__)
        self._matches = EndpointMatches(on_change=self._publish_diagnostics)
        per_sample = self._matches.publisher_options()
        internals = ('reference', 'controller_state') if values['publish_internals'] else ()
        self._command_pub, *optional = (
            self._matches.watch(self.create_publisher(JointState, TOPICS[role], topic_qos(role),
                                                      **per_sample))
            for role in ('voltage_command', *internals))
        self._reference_pub, self._internals_pub = optional or (None, None)
        self._report = LoopReport(self, 'controller', self.create_publisher(
            DiagnosticArray, TOPIC_SPECS['diagnostics'].name, topic_qos('diagnostics')))
        # What viewers read (flm/live/*): a viewer on the per-sample topics would slow the loop.
        self._command_live, self._reference_live, self._internals_live = (
            LiveCopy(self, JointState, TOPICS[role], values['live_rate'])
            for role in ('voltage_command', 'reference', 'controller_state'))
        # The loop's messages come in and go out as CDR bytes (flm_ros_common.joint_state_cdr).
        self._decode_state = JointStateDecoder()
        self._encode_command = JointStateEncoder(MOTOR_NAMES, 0, 0, 1)
        self._state_sub = HotSubscription(
            self._matches.watch(self.create_subscription(
                JointState, values['state_topic'], self._on_state, topic_qos('joint_states'),
                raw=True, **self._matches.subscription_options())),
            newest_only=True)
        self.create_service(Trigger, '~/reset', self._on_reset)
        # Wall time: on the node's sim-time clock, diagnostics would stop whenever the plant does.
        self.create_timer(values['diagnostics_period'], self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._scheduling = apply_realtime_priority(self, values['realtime_priority'])
        self.get_logger().info(
            f"{self.kind} ready: state from {values['state_topic']}, K={values['switching_gain']:g} "
            f"lambda={values['lambda']:g} exponent={values['exponent']:g} law={values['law']}")

    def hot_path(self) -> HotPath:
        """The per-sample path (:class:`flm_ros_common.executor.HotPathExecutor`): the newest state
        only. A controller that fell behind answers the sample the plant is at; the states it
        skipped are counted (``skipped_states`` on /diagnostics). Its services, parameters and
        timers are served right after an answer went out, where they hold up no state.
        """
        return HotPath(subscriptions=[self._state_sub], housekeeping_after=self._state_sub)

    def _applies_from(self):
        """Stamp of a parameter snapshot: the first sample time it applies to (0 before the first
        state; 1 ns after the last state answered, since a change takes effect at the next one).
        """
        last = self._last_stamp_ns
        return stamp_from_nanoseconds(0 if last is None else last + 1)

    def _apply(self, changed, values) -> None:
        retune_from_values(self.controller, self.kind, changed, values)

    def _on_reset(self, request, response):
        self.controller.reset()
        self.resets += 1
        response.success = True
        response.message = f'{self.kind} integral and switching states cleared'
        self.get_logger().info(response.message)
        return response

    def _on_state(self, data: bytes) -> None:
        try:
            stamp_ns, _, position, velocity, _ = self._decode_state(data)
        except (TypeError, ValueError) as error:
            self._count_bad(f'the state does not decode as a JointState ({error})')
            return
        if self._last_stamp_ns is not None and stamp_ns < self._last_stamp_ns:
            self.controller.reset()
            self.resets += 1
            self.get_logger().info('state time went back (plant reset): integral state cleared')
        try:
            output = self.controller.update(stamp_ns * 1e-9, state_from_arrays(position, velocity))
        except ValueError as error:
            self._count_bad(str(error))
            return
        self._last_stamp_ns = stamp_ns
        self.samples += 1
        command = self._encode_command(stamp_ns, (), (), (output.voltage,))
        self._command_pub.publish(command)
        due = self._command_live.due(stamp_ns)
        if due:
            self._command_live.publisher.publish(command)
        if self._reference_pub is None and not due:
            return
        stamp = stamp_from_nanoseconds(stamp_ns)
        reference = named_values_message(stamp, REFERENCE_NAMES, output.reference)
        internals = named_values_message(
            stamp, CONTROLLER_STATE_NAMES,
            (output.error, output.error_rate, output.error_integral, output.sliding,
             output.equivalent, output.switching, output.voltage))
        if self._reference_pub is not None:
            self._reference_pub.publish(reference)
            self._internals_pub.publish(internals)
        if due:
            self._reference_live.publisher.publish(reference)
            self._internals_live.publisher.publish(internals)

    def _count_bad(self, why: str) -> None:
        self.bad_states += 1
        if self.bad_states == 1 or math.log10(self.bad_states).is_integer():
            self.get_logger().error(f'cannot compute a command ({self.bad_states} so far): {why}')

    def _publish_diagnostics(self) -> None:
        counters = {'samples': self.samples, 'resets': self.resets,
                    'bad_states': self.bad_states, 'skipped_states': self._state_sub.skipped,
                    'rejected_parameters': self._guard.rejected, 'scheduling': self._scheduling,
                    **self._matches.counts()}
        problems = f'{self.bad_states} states without a command' if self.bad_states else ''
        self._report.publish(self.samples, problems, counters)
