"""The ROS interface of the suite: topic names, message types, QoS and array <-> message conversion.

Only common_interfaces messages are used (custom .msg packages cannot be built from pip). Topic names
are relative, so ``--ros-args -r __ns:=/rig2`` moves a whole rig; the default namespace prefix is
``flm``.

================================  ===========================  ==========================================
topic                             type                         content
================================  ===========================  ==========================================
``/clock``                        rosgraph_msgs/Clock          sim time, one per plant sample
``flm/joint_states``              sensor_msgs/JointState       true state: name [hub, link], position
                                                               [theta, alpha] (rad), velocity (rad/s)
``flm/measured_joint_states``     sensor_msgs/JointState       sensors: position [encoder angle,
                                                               strain-gauge deflection] (rad)
``flm/applied_voltage``           sensor_msgs/JointState       name [hub_motor], effort [V] after the
                                                               amplifier, stamped with the sample start
``flm/voltage_command``           sensor_msgs/JointState       name [hub_motor], effort [V]; stamp = stamp
                                                               of the state it answers
``flm/reference``                 sensor_msgs/JointState       named values: y_d, y_d_dot, y_d_ddot
``flm/controller_state``          sensor_msgs/JointState       named values: see CONTROLLER_STATE_NAMES
``flm/observer/joint_states``     sensor_msgs/JointState       observer_node's estimate, as joint_states
``flm/observer/internals``        sensor_msgs/JointState       named values: disturbance estimate and
                                                               innovations (observer_node)
``flm/live/link_shape``           sensor_msgs/JointState       a beam link's modal coordinates: name
                                                               [q_1..q_N], position q, velocity q_dot;
                                                               at live_rate, best effort (beam only)
``flm/node_parameters``           rcl_interfaces/ParameterEvent  every parameter of a node, transient local
``/diagnostics``                  diagnostic_msgs/DiagnosticArray  node health, counters
================================  ===========================  ==========================================

"Named values" messages carry ``position[i]`` = the value called ``name[i]``: the idiom that lets
PlotJuggler, Foxglove and ``ros2 topic echo`` show a stamped vector without a custom message.

This module imports message packages but not rclpy.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

__all__ = [
    'NAMESPACE',
    'TOPICS',
    'LIVE_ONLY_TOPICS',
    'link_shape_names',
    'JOINT_NAMES',
    'MOTOR_NAMES',
    'REFERENCE_NAMES',
    'CONTROLLER_STATE_NAMES',
    'DATA_QOS_DEPTH',
    'DIAGNOSTICS_QOS_DEPTH',
    'LoopReport',
    'UNNAMED_NODE',
    'time_from_stamp',
    'stamp_from_time',
    'stamp_from_nanoseconds',
    'nanoseconds_from_stamp',
    'state_message',
    'state_from_message',
    'voltage_message',
    'voltage_from_message',
    'named_values_message',
    'named_values_from_message',
    'rig_hardware_id',
    'matched_key',
    'matched_publishers_key',
]

NAMESPACE = 'flm'

#: Relative topic names by role; types are listed in the module docstring.
TOPICS = {
    'joint_states': f'{NAMESPACE}/joint_states',
    'measured': f'{NAMESPACE}/measured_joint_states',
    'applied_voltage': f'{NAMESPACE}/applied_voltage',
    'voltage_command': f'{NAMESPACE}/voltage_command',
    'reference': f'{NAMESPACE}/reference',
    'controller_state': f'{NAMESPACE}/controller_state',
    'node_parameters': f'{NAMESPACE}/node_parameters',
    'observer_state': f'{NAMESPACE}/observer/joint_states',
    'observer_internals': f'{NAMESPACE}/observer/internals',
    'link_shape': f'{NAMESPACE}/live/link_shape',
}

#: The topics published at the display rate only (best effort, flm_ros_common.live), not per sample.
LIVE_ONLY_TOPICS = (TOPICS['link_shape'],)

JOINT_NAMES = ['hub', 'link']
MOTOR_NAMES = ['hub_motor']
REFERENCE_NAMES = ['y_d', 'y_d_dot', 'y_d_ddot']
CONTROLLER_STATE_NAMES = ['error', 'error_rate', 'error_integral', 'sliding', 'u_equivalent',
                          'u_switching', 'voltage']

#: History depth of the data topics (reliable): 10 s at 1 kHz of room for a subscriber (a recorder, a
#: test probe) that falls behind on a loaded machine; at 1000, Fast DDS lost ~100-sample bursts there.
DATA_QOS_DEPTH = 10_000
#: History depth of the nodes' /diagnostics publishers: reports are few (1-10 Hz) but a recorder
#: that lags a fast lockstep run by seconds must still get each one (at depth 10 a loaded
#: recorder lost the plant's latched conflict report; flm analyze then printed 0 conflicts).
DIAGNOSTICS_QOS_DEPTH = 100
#: The node name rmw gives an endpoint whose node discovery has not named yet (for a few
#: milliseconds after the endpoint appears; seconds under load).
UNNAMED_NODE = '_NODE_NAME_UNKNOWN_'


def nanoseconds_from_stamp(stamp: Time) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def stamp_from_nanoseconds(nanoseconds: int) -> Time:
    """``builtin_interfaces/Time`` from integer nanoseconds."""
    sec, nanosec = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def time_from_stamp(stamp: Time) -> float:
    """Seconds (float) of a stamp."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_from_time(seconds: float) -> Time:
    """Stamp of a time in seconds, rounded to the nanosecond."""
    return stamp_from_nanoseconds(round(seconds * 1e9))


def state_message(stamp: Time, state, frame_id: str = '') -> JointState:
    """JointState of ``[theta, alpha, theta_dot, alpha_dot]``."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = JOINT_NAMES
    msg.position = [float(state[0]), float(state[1])]
    msg.velocity = [float(state[2]), float(state[3])]
    return msg


def state_from_message(msg: JointState) -> list[float]:
    """``[theta, alpha, theta_dot, alpha_dot]`` from a JointState.

    Missing velocities (a sensors-only message) come back as NaN.

    Raises
    ------
    ValueError
        If the message does not carry the hub and link positions.
    """
    if len(msg.position) < 2:
        raise ValueError(f'joint state has {len(msg.position)} positions, expected 2 (hub, link)')
    velocity = list(msg.velocity) if len(msg.velocity) >= 2 else [float('nan')] * 2
    return [msg.position[0], msg.position[1], velocity[0], velocity[1]]


def voltage_message(stamp: Time, voltage: float) -> JointState:
    """JointState carrying a motor voltage in ``effort[0]``."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = MOTOR_NAMES
    msg.effort = [float(voltage)]
    return msg


def voltage_from_message(msg: JointState) -> float:
    """The voltage in a motor JointState; NaN if it carries none (rejected by the plant)."""
    return float(msg.effort[0]) if len(msg.effort) >= 1 else float('nan')


def named_values_message(stamp: Time, names, values) -> JointState:
    """JointState with ``position[i]`` = value named ``name[i]``."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg


def link_shape_names(n_modes: int) -> list[str]:
    """The names of ``flm/live/link_shape``'s values: ``q_1`` .. ``q_N``."""
    return [f'q_{i}' for i in range(1, n_modes + 1)]


def named_values_from_message(msg: JointState) -> dict[str, float]:
    """``{name: value}`` of a named-values JointState."""
    return dict(zip(msg.name, msg.position))


def rig_hardware_id(namespace: str) -> str:
    """``hardware_id`` of a rig's /diagnostics reports: ``flm_sim``, or ``flm_sim/rig2`` for the
    rig in namespace ``/rig2`` (two rigs on one graph share the global /diagnostics topic).
    """
    namespace = namespace.rstrip('/')
    return f'flm_sim{namespace}' if namespace else 'flm_sim'


class LoopReport:
    """The /diagnostics report of a node that answers samples (a controller, the observer).

    Status ``<full name>: <role>`` with the rig's hardware_id (:func:`rig_hardware_id`), level WARN
    with the problems as message if there are any (OK and ``running`` otherwise), and as values
    ``loop_rate`` (samples per wall second since the previous report) then the node's counters.

    Parameters
    ----------
    node : rclpy.node.Node
    role : str
        ``controller``, ``observer``.
    publisher : rclpy.publisher.Publisher
        The node's ``/diagnostics`` publisher (``DiagnosticArray``), kept as :attr:`publisher`.
    """

    def __init__(self, node, role: str, publisher) -> None:
        self._node = node
        self._role = role
        self.publisher = publisher
        self._wall = time.monotonic()
        self._samples = 0

    def publish(self, samples: int, problems: str, counters: Mapping[str, object]) -> None:
        """Publish a report; ``samples`` is the node's count of samples answered so far."""
        now = time.monotonic()
        rate = (samples - self._samples) / max(now - self._wall, 1e-9)
        self._wall, self._samples = now, samples
        node = self._node
        status = DiagnosticStatus(name=f'{node.get_fully_qualified_name()}: {self._role}',
                                  hardware_id=rig_hardware_id(node.get_namespace()),
                                  level=DiagnosticStatus.WARN if problems else DiagnosticStatus.OK,
                                  message=problems or 'running')
        status.values = [KeyValue(key=k, value=str(v)) for k, v in {'loop_rate': rate, **counters}.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = node.get_clock().now().to_msg()
        self.publisher.publish(array)


def matched_key(topic: str) -> str:
    """Key of a node's /diagnostics value that counts the subscriptions its publisher on ``topic``
    (fully qualified) has matched, writer side.

    A subscription that has matched a publisher from its own side, or that the graph shows, is
    not yet one the publisher sends to: the two sides discover each other independently, and on a
    loaded machine seconds apart. ``flm run`` resumes the plant only when every per-sample
    publisher reports all its subscribers matched.
    """
    return f'subscriptions {topic}'


def matched_publishers_key(topic: str) -> str:
    """Key of a node's /diagnostics value that counts the publishers its subscription on ``topic``
    (fully qualified) has matched, reader side.

    The other half of :func:`matched_key`: a reader drops what a writer it has not matched yet
    sends, even when that writer has matched the reader and sends to it. ``flm run`` resumes the
    plant only when every per-sample subscription reports the rig's publishers of its topic
    matched too.
    """
    return f'publishers {topic}'
