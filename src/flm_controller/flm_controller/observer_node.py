"""``observer_node``: the state observer of :mod:`flm_core.observers` on the ROS graph.

It subscribes to the sensors (``flm/measured_joint_states``: encoder angle and strain-gauge
deflection in ``position``, and in ``effort[0]`` the voltage the amplifier held over the step that
ended at the measurement) and publishes the estimate of ``[theta, alpha, theta_dot, alpha_dot]``
on ``flm/observer/joint_states`` stamped like the measurement. A controller started with
``state_topic:=flm/observer/joint_states`` then closes the loop through it. With
``publish_internals`` on it also publishes the lumped disturbance estimate and the innovations as
named values on ``flm/observer/internals`` every sample (their live copy goes out at
``live_rate`` either way).

The estimate at ``t_k`` needs the measurement at ``t_k`` and the voltage applied from ``t_(k-1)``:
one message carries both. A measurement re-sent with the stamp already processed (the plant
resends while it waits) replaces the first one: the update is redone from the estimate before it
(keep the last). A stamp earlier than the last one means the plant was reset: the observer
restarts. A measurement without a finite voltage uses the last one received (counted as
``missing_voltages``). The observer's parameters take effect on the next sample without losing
the estimate.
"""

from __future__ import annotations

import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from flm_core.model import PHYSICAL_SPECS, FlexibleLinkParameters
from flm_core.observers import OBSERVER_SPECS, make_observer
from flm_core.parameters import ParameterSpec, SpecTable
from flm_ros_common.executor import (
    EndpointMatches,
    HotPath,
    HotSubscription,
    run_node,
)
from flm_ros_common.interface import (
    TOPIC_SPECS,
    TOPICS,
    LoopReport,
    named_values_message,
    nanoseconds_from_stamp,
    state_message,
)
from flm_ros_common.live import LIVE_RATE_SPEC, LiveCopy
from flm_ros_common.qos import topic_qos
from flm_ros_common.ros_parameters import ParameterGuard, declare_specs
from flm_ros_common.scheduling import REALTIME_PRIORITY_SPEC, apply_realtime_priority

__all__ = ['ObserverNode', 'OBSERVER_NODE_SPECS', 'INTERNALS_TOPIC', 'INTERNALS_NAMES', 'main']

#: Named values the node publishes beside the estimate (with ``publish_internals``).
INTERNALS_TOPIC = TOPICS['observer_internals']
INTERNALS_NAMES = ['disturbance', 'innovation_theta', 'innovation_alpha']

OBSERVER_NODE_SPECS = SpecTable([
    ParameterSpec('rate', 1000.0, 'sample rate the observer is designed for; must be the plant rate '
                  '(Hz)', 1.0, 10000.0, read_only=True),
    ParameterSpec('diagnostics_period', 1.0, 'period of /diagnostics (wall s)', 0.05, 60.0,
                  read_only=True),
    ParameterSpec('publish_internals', False,
                  f'publish {INTERNALS_TOPIC} every sample (one more message per sample)',
                  read_only=True),
    LIVE_RATE_SPEC,
    REALTIME_PRIORITY_SPEC,
])


class ObserverNode(Node):
    """The observer node.

    Parameters
    ----------
    node_name : str, optional
        Defaults to ``observer_node``.
    measured_topic, estimate_topic : str, optional
        Topic names (defaults from :data:`flm_ros_common.interface.TOPICS`).
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``, ...).
    """

    executable = 'observer_node'

    def __init__(self, node_name: str = 'observer_node', measured_topic: str = TOPICS['measured'],
                 estimate_topic: str = TOPICS['observer_state'], **kwargs) -> None:
        super().__init__(node_name, **kwargs)
        if 'use_sim_time' not in self._parameter_overrides:
            self.set_parameters([Parameter('use_sim_time', value=True)])
        specs = OBSERVER_SPECS + PHYSICAL_SPECS + OBSERVER_NODE_SPECS
        values = declare_specs(self, specs)
        self._period_ns = round(1e9 / values['rate'])
        self.observer = self._build(values)
        self.samples = 0
        self.resets = 0
        self.duplicates = 0
        self.missing_voltages = 0
        self.irregular_samples = 0
        self.bad_measurements = 0
        self._voltage = 0.0  # the last finite voltage received
        self._last_stamp_ns = None
        self._previous_stamp = None  # the stamp processed before the last one
        self._before_last = None  # observer snapshot before the last processed stamp
        self._guard = ParameterGuard(self, specs, values, check=self._build, apply=self._apply)
        # Reported on /diagnostics at once when one changes: flm run resumes the plant only then.
        self._scheduling = 'time-sharing'  # until the process's threads exist (end of __init__)
        self._matches = EndpointMatches(on_change=self._publish_diagnostics)
        per_sample = self._matches.publisher_options()
        self._estimate_pub = self._matches.watch(self.create_publisher(
            JointState, estimate_topic, topic_qos('observer_state'), **per_sample))
        self._internals_pub = None
        if values['publish_internals']:
            self._internals_pub = self._matches.watch(self.create_publisher(
                JointState, INTERNALS_TOPIC, topic_qos('observer_internals'), **per_sample))
        self._report = LoopReport(self, 'observer', self.create_publisher(
            DiagnosticArray, TOPIC_SPECS['diagnostics'].name, topic_qos('diagnostics')))
        # What viewers read (flm/live/*): a viewer on the per-sample topics would slow the loop.
        self._estimate_live, self._internals_live = (
            LiveCopy(self, JointState, topic, values['live_rate'])
            for topic in (estimate_topic, INTERNALS_TOPIC))
        measured = HotSubscription(self._matches.watch(self.create_subscription(
            JointState, measured_topic, self._on_measured, topic_qos('measured'),
            **self._matches.subscription_options())))
        # Its services and timers are served right after an estimate went out.
        self._hot = HotPath(subscriptions=[measured], housekeeping_after=measured)
        self.create_service(Trigger, '~/reset', self._on_reset)
        # Wall time: on the node's sim-time clock, diagnostics would stop whenever the plant does.
        self.create_timer(values['diagnostics_period'], self._publish_diagnostics,
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._scheduling = apply_realtime_priority(self, values['realtime_priority'])
        self.get_logger().info(
            f"{values['observer.type']} observer ready: {measured_topic} -> "
            f"{estimate_topic} at {values['rate']:g} Hz")

    def hot_path(self) -> HotPath:
        """The per-sample path (:class:`flm_ros_common.executor.HotPathExecutor`): every
        measurement, in order.
        """
        return self._hot

    def _build(self, values):
        return make_observer(values, FlexibleLinkParameters.from_mapping(values),
                             self._period_ns * 1e-9)

    def _apply(self, changed, values) -> None:
        # Snapshots are [x, d] vectors of the same model, so the new observer carries on from
        # the estimate (and a resend of the last stamp is redone from the one before it).
        snapshot = self.observer.snapshot()
        self.observer = self._build(values)
        self.observer.resume(snapshot)

    def _restart(self) -> None:
        self.observer.reset()
        self.resets += 1
        self._voltage = 0.0
        self._last_stamp_ns = None
        self._previous_stamp = None
        self._before_last = None

    def _on_reset(self, request, response):
        self._restart()
        response.success = True
        response.message = 'observer restarts from the next measurement'
        self.get_logger().info(response.message)
        return response

    def _on_measured(self, msg: JointState) -> None:
        stamp_ns = nanoseconds_from_stamp(msg.header.stamp)
        measurement = list(msg.position[:2])
        if len(measurement) < 2 or not all(math.isfinite(v) for v in measurement):
            self._count_bad(f'measurement {list(msg.position)!r} is not [encoder, gauge] finite')
            return
        if len(msg.effort) >= 1 and math.isfinite(msg.effort[0]):
            voltage = self._voltage = float(msg.effort[0])
        else:
            self.missing_voltages += 1
            voltage = self._voltage
        last = self._last_stamp_ns
        if last is not None and stamp_ns < last:
            self.get_logger().info('measurement time went back (plant reset): observer restarts')
            self._restart()
            last = None
        if last is not None and stamp_ns == last:
            # A resend of the sample just processed: redo it from the estimate before it.
            self.duplicates += 1
            self.observer.resume(self._before_last)
            self._last_stamp_ns = self._previous_stamp
        self._process(stamp_ns, measurement, voltage, msg.header.stamp)

    def _process(self, stamp_ns: int, measurement, voltage: float, stamp) -> None:
        last = self._last_stamp_ns
        if last is None:
            voltage = 0.0  # the first sample of a run: nothing was applied before it
        elif stamp_ns - last != self._period_ns:
            self.irregular_samples += 1
            if self.irregular_samples == 1:
                self.get_logger().warning(
                    f'samples {(stamp_ns - last) * 1e-9:.6f} s apart, the observer assumes '
                    f'{self._period_ns * 1e-9:.6f} s (parameter rate)')
        before = self.observer.snapshot()
        try:
            estimate = self.observer.update(measurement, voltage)
        except ValueError as error:
            self.observer.resume(before)
            self._count_bad(str(error))
            return
        self._before_last = before
        self._previous_stamp = last
        self._last_stamp_ns = stamp_ns
        self.samples += 1
        estimate_msg = state_message(stamp, estimate.state)
        self._estimate_pub.publish(estimate_msg)
        due = self._estimate_live.due(stamp_ns)
        if due:
            self._estimate_live.publisher.publish(estimate_msg)
        if self._internals_pub is None and not due:
            return
        internals = named_values_message(stamp, INTERNALS_NAMES,
                                         (estimate.disturbance, *estimate.innovation))
        if self._internals_pub is not None:
            self._internals_pub.publish(internals)
        if due:
            self._internals_live.publisher.publish(internals)

    def _count_bad(self, why: str) -> None:
        self.bad_measurements += 1
        if self.bad_measurements == 1 or math.log10(self.bad_measurements).is_integer():
            self.get_logger().error(f'measurement ignored ({self.bad_measurements} so far): {why}')

    def counters(self) -> dict:
        """The counters reported on ``/diagnostics``."""
        return {'samples': self.samples, 'resets': self.resets, 'duplicates': self.duplicates,
                'missing_voltages': self.missing_voltages,
                'irregular_samples': self.irregular_samples,
                'bad_measurements': self.bad_measurements,
                'rejected_parameters': self._guard.rejected}

    def _publish_diagnostics(self) -> None:
        counters = self.counters()
        trouble = counters['bad_measurements'] + counters['missing_voltages']
        problems = (f"{counters['bad_measurements']} bad measurements, "
                    f"{counters['missing_voltages']} missing voltages") if trouble else ''
        self._report.publish(self.samples, problems, {**counters, 'scheduling': self._scheduling,
                                                      **self._matches.counts()})


def main(args=None) -> None:
    """Run ``observer_node`` until shut down."""
    run_node(ObserverNode, args)


if __name__ == '__main__':
    main()
