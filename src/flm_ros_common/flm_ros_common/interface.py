"""The ROS interface of the suite: topic names, message types, QoS and array <-> message conversion.

Only common_interfaces messages are used (custom .msg packages cannot be built from pip). Topic names
are relative, so ``--ros-args -r __ns:=/rig2`` moves a whole rig; the default namespace prefix is
``flm``.

:data:`TOPIC_SPECS` is the contract: each topic's name, type, QoS, rate, publishers and readers
(docs/reference.md prints it). Per sample, a rig carries three messages: the true state
(``flm/joint_states``), the sensors (``flm/measured_joint_states``), both with the voltage the
amplifier held over the step that ended at the sample in ``effort[0]`` (volts on the hub; 0 at a
run's first sample), and the command (``flm/voltage_command``), plus the observer's estimate in an
observer rig. ``/clock`` goes out every ``clock_decimation`` samples. The reference and the
controller's internals (``flm/reference``, ``flm/controller_state``) are deterministic functions of
the controller's parameters and the states it answered: ``flm analyze`` recomputes them from the
bag, and a controller publishes them per sample only with ``publish_internals`` on (their live
copies, for viewers, always). The cost of each message per sample is in docs/realtime_budget.md.

"Named values" messages carry ``position[i]`` = the value called ``name[i]``: the idiom that lets
PlotJuggler, Foxglove and ``ros2 topic echo`` show a stamped vector without a custom message.

This module imports message packages but not rclpy.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState

__all__ = [
    'NAMESPACE',
    'QosSpec',
    'QOS',
    'TopicSpec',
    'TOPIC_SPECS',
    'TOPICS',
    'SERVICES',
    'LIVE_ONLY_TOPICS',
    'link_shape_names',
    'JOINT_NAMES',
    'MOTOR_NAMES',
    'REFERENCE_NAMES',
    'CONTROLLER_STATE_NAMES',
    'DATA_QOS_DEPTH',
    'DIAGNOSTICS_QOS_DEPTH',
    'TAP_BATCH',
    'LoopReport',
    'UNNAMED_NODE',
    'time_from_stamp',
    'stamp_from_time',
    'stamp_from_nanoseconds',
    'nanoseconds_from_stamp',
    'state_message',
    'state_from_message',
    'state_from_arrays',
    'voltage_message',
    'voltage_from_message',
    'named_values_message',
    'named_values_from_message',
    'rig_hardware_id',
    'matched_key',
    'matched_publishers_key',
]

NAMESPACE = 'flm'


@dataclass(frozen=True)
class QosSpec:
    """A topic's QoS as plain data (:func:`flm_ros_common.qos.qos_profile` builds the rclpy one).

    Attributes
    ----------
    depth : int
        History depth (keep last).
    reliable : bool
        Reliable (else best effort).
    transient_local : bool
        Latched: a late subscriber gets the newest ``depth`` messages.
    """

    depth: int
    reliable: bool = True
    transient_local: bool = False


#: History depth of the data topics (reliable): 10 s at 1 kHz of room for a subscriber (a recorder, a
#: test probe) that falls behind on a loaded machine; at 1000, Fast DDS lost ~100-sample bursts there.
DATA_QOS_DEPTH = 10_000
#: History depth of the nodes' /diagnostics publishers: reports are few (1-10 Hz) but a recorder
#: that lags a fast lockstep run by seconds must still get each one (at depth 10 a loaded
#: recorder lost the plant's latched conflict report; flm analyze then printed 0 conflicts).
DIAGNOSTICS_QOS_DEPTH = 100
#: Samples per batch of the plant's tap (:mod:`flm_ros_common.sample_tap`): the recorder hears of
#: a sample at most this many samples late.
TAP_BATCH = 20

#: The QoS profiles of the contract, by name.
QOS = {
    'data': QosSpec(DATA_QOS_DEPTH),
    'clock': QosSpec(10),
    'live': QosSpec(1, reliable=False),
    'latched': QosSpec(1, transient_local=True),
    'diagnostics': QosSpec(DIAGNOSTICS_QOS_DEPTH),
    # the room of 'data' in batches of TAP_BATCH samples
    'tap': QosSpec(DATA_QOS_DEPTH // TAP_BATCH),
}


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the rig's contract.

    Attributes
    ----------
    role : str
        Key in :data:`TOPIC_SPECS` and :data:`TOPICS`.
    name : str
        Relative name (``flm/joint_states``) or absolute (``/clock``, ``/diagnostics``).
    type : str
        Message type, ``package/msg/Name``.
    qos : str
        Key in :data:`QOS`.
    rate : {'sample', 'optional', 'clock', 'live', 'event', 'tap'}
        ``sample``: one message per plant sample, always (the loop and the bag need each);
        ``optional``: one per sample only when the publisher's ``publish_internals`` is on (the
        bag can recompute it); ``clock``: one per ``clock_decimation`` samples; ``live``: at the
        display rate (``live_rate``), best effort; ``event``: on change or by period; ``tap``: a
        batch of per-sample messages per ``TAP_BATCH`` samples (:mod:`flm_ros_common.sample_tap`).
    publishers : tuple of str
        Node roles that publish it (:data:`flm_bringup.system` roles: plant, controller, observer,
        recorder, all).
    readers : tuple of str
        Node roles that read it in a rig (``viewer``: live_view serves it, from the live copy
        for a per-sample topic).
    content : str
        What a message holds, for the reference docs.
    """

    role: str
    name: str
    type: str
    qos: str
    rate: str
    publishers: tuple
    readers: tuple
    content: str

    @property
    def recorded(self) -> bool:
        """Whether the recorder writes it: every topic the recorder reads but the tap, whose
        messages it writes on their own topics.
        """
        return 'recorder' in self.readers and self.rate != 'tap'


_JOINT_STATE = 'sensor_msgs/msg/JointState'

#: The rig's topics: the one list nodes, recorder, launcher, viewers, docs and tests read.
TOPIC_SPECS = {spec.role: spec for spec in (
    TopicSpec('joint_states', f'{NAMESPACE}/joint_states', _JOINT_STATE, 'data', 'sample',
              ('plant',), ('controller', 'recorder', 'viewer'),
              'true state: name [hub, link]; position [theta, alpha] (rad); velocity [theta_dot, '
              'alpha_dot] (rad/s); effort [the voltage the amplifier held over the step that ended '
              "at this sample (V; 0 at a run's first sample), 0]; stamp = sim time of the sample"),
    TopicSpec('measured', f'{NAMESPACE}/measured_joint_states', _JOINT_STATE, 'data', 'sample',
              ('plant',), ('observer', 'recorder', 'viewer'),
              'sensors: name [hub, link]; position [encoder angle after quantization, strain-gauge '
              'deflection] (rad); effort as flm/joint_states'),
    TopicSpec('voltage_command', f'{NAMESPACE}/voltage_command', _JOINT_STATE, 'data', 'sample',
              ('controller',), ('plant', 'recorder', 'viewer'),
              'name [hub_motor]; effort [V] commanded; stamp = stamp of the state it answers'),
    TopicSpec('observer_state', f'{NAMESPACE}/observer/joint_states', _JOINT_STATE, 'data',
              'sample', ('observer',), ('controller', 'recorder', 'viewer'),
              'estimated state, the layout of flm/joint_states without effort (observer rig)'),
    TopicSpec('clock', '/clock', 'rosgraph_msgs/msg/Clock', 'clock', 'clock', ('plant',),
              ('controller', 'observer', 'recorder', 'viewer'),
              'sim time at samples 0, N, 2N, ... (N = the plant\'s clock_decimation) and at the '
              'stop (real time: half a period after the sample\'s state, in the tick\'s slack); '
              'nothing in the loop runs on it (every message carries its sample\'s stamp)'),
    TopicSpec('reference', f'{NAMESPACE}/reference', _JOINT_STATE, 'data', 'optional',
              ('controller',), ('recorder', 'viewer'),
              'named values y_d (rad), y_d_dot (rad/s), y_d_ddot (rad/s^2) in position[]; '
              'flm analyze recomputes them from the parameters when a bag lacks them'),
    TopicSpec('controller_state', f'{NAMESPACE}/controller_state', _JOINT_STATE, 'data',
              'optional', ('controller',), ('recorder', 'viewer'),
              'named values error (rad), error_rate (rad/s), error_integral (rad s), sliding, '
              'u_equivalent (V), u_switching (V), voltage (V) in position[]; flm analyze replays '
              'the law over the states answered when a bag lacks them'),
    TopicSpec('observer_internals', f'{NAMESPACE}/observer/internals', _JOINT_STATE, 'data',
              'optional', ('observer',), ('recorder', 'viewer'),
              'named values disturbance (lumped input disturbance estimate, V; NaN where the '
              'design has none), innovation_theta, innovation_alpha (rad) in position[]'),
    TopicSpec('link_shape', f'{NAMESPACE}/live/link_shape', _JOINT_STATE, 'live', 'live',
              ('plant',), ('viewer', 'recorder'),
              "a beam link's modal coordinates (link_model beam only): named values q_1..q_N in "
              'position[], q_dot in velocity[]; tip deflection alpha = sum q; the drawings bend '
              'the link on this shape'),
    TopicSpec('node_parameters', f'{NAMESPACE}/node_parameters', 'rcl_interfaces/msg/ParameterEvent',
              'latched', 'event', ('plant', 'controller', 'observer'), ('recorder', 'viewer'),
              'all parameters of the node in new_parameters (node = its full name), at start and '
              'after each accepted change; a controller stamps it with the first sample time it '
              'applies to'),
    TopicSpec('recorder_status', f'{NAMESPACE}/recorder/status', 'diagnostic_msgs/msg/DiagnosticStatus',
              'latched', 'event', ('recorder',), ('launcher',),
              "the recorder's counts: samples and publishers matched per topic, the bag's path; "
              'flm run and rig_starter resume the plant on it'),
    TopicSpec('sample_tap', f'{NAMESPACE}/_sample_tap', 'std_msgs/msg/UInt8MultiArray', 'tap', 'tap',
              ('plant',), ('recorder',),
              'hidden; a recorded rig only (sample_tap: true): the plant\'s messages on '
              'flm/joint_states and flm/measured_joint_states and the commands it received, in '
              'batches for the recorder, which writes each on its own topic and reads none of the '
              'three (flm_ros_common.sample_tap)'),
    TopicSpec('diagnostics', '/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'diagnostics',
              'event', ('plant', 'controller', 'observer', 'recorder'), ('recorder', 'viewer'),
              'loop rate and fault counters as key/values; `subscriptions <topic>`: the '
              'subscriptions each per-sample publisher has matched, `publishers <topic>`: the '
              'publishers each per-sample subscription has matched (flm run resumes the plant '
              'when all are)'),
)}

#: The plant's services (relative names): ``std_srvs/Trigger`` and ``std_srvs/SetBool``.
SERVICES = {'reset': f'{NAMESPACE}/reset', 'pause': f'{NAMESPACE}/pause'}

#: Names by role (relative for the flm topics, so ``__ns:=/rig2`` moves a rig).
TOPICS = {role: spec.name for role, spec in TOPIC_SPECS.items()
          if spec.name.startswith(f'{NAMESPACE}/')}

#: The topics published at the display rate only (best effort, flm_ros_common.live), not per sample.
LIVE_ONLY_TOPICS = tuple(spec.name for spec in TOPIC_SPECS.values() if spec.rate == 'live')

JOINT_NAMES = ['hub', 'link']
MOTOR_NAMES = ['hub_motor']
REFERENCE_NAMES = ['y_d', 'y_d_dot', 'y_d_ddot']
CONTROLLER_STATE_NAMES = ['error', 'error_rate', 'error_integral', 'sliding', 'u_equivalent',
                          'u_switching', 'voltage']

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
    return state_from_arrays(msg.position, msg.velocity)


def state_from_arrays(position, velocity) -> list[float]:
    """``[theta, alpha, theta_dot, alpha_dot]`` from a JointState's position and velocity
    arrays (:func:`state_from_message`; the nodes decode raw bytes into these arrays).

    Raises
    ------
    ValueError
        If there are fewer than two positions.
    """
    if len(position) < 2:
        raise ValueError(f'joint state has {len(position)} positions, expected 2 (hub, link)')
    if len(velocity) < 2:
        velocity = (math.nan, math.nan)
    return [position[0], position[1], velocity[0], velocity[1]]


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
