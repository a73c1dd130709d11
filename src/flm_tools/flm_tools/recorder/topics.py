"""What the recorder records and how it subscribes: every topic fact it uses, in one place.

The recorder's knowledge of the interface contract is here and nowhere else in the package: which
topics it subscribes before their publishers exist (:data:`CONTRACT`, with their types and QoS),
which absolute topics it always records (:data:`EXTRA_TOPICS`), which topic's stamps it checks for
gaps (:data:`GAP_TOPIC`), how it tells a per-sample topic from the others (:func:`topic_kind`), the
QoS of its latched status (:data:`STATUS_QOS`) and the QoS it subscribes with (:func:`contract_qos`
for the contract's topics, :func:`adapted_qos` for the topics it discovers).
:class:`RecordedTopics` resolves them in the node's namespace and decides what is recorded.

Nothing here assumes how often a topic is published: ``/clock`` is recorded as it comes (one per
sample or one per ``N`` samples alike) and never counted as samples; only the per-sample topics
(:func:`topic_kind`) count samples and only :data:`GAP_TOPIC` counts gaps.

The contract is :data:`flm_ros_common.interface.TOPIC_SPECS`: each topic's name, type, QoS and
rate come from there.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, replace

from rcl_interfaces.msg import ParameterEvent
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from flm_ros_common.interface import NAMESPACE, QOS, TOPIC_SPECS, TOPICS, QosSpec, TopicSpec
from flm_ros_common.qos import qos_profile
from flm_ros_common.ros_parameters import NODE_PARAMETERS_QOS
from flm_ros_common.sample_tap import TAP_ROLES
from flm_tools.recorder_status import STATUS_TOPIC
from flm_tools.scene_markers import SCENE_TOPIC

__all__ = ['ContractTopic', 'CONTRACT', 'CONTRACT_TYPES', 'EXTRA_TOPICS', 'CLOCK_TOPIC', 'CLOCK_TYPE',
           'DIAGNOSTICS_TOPIC', 'DIAGNOSTICS_DEPTH', 'NODE_PARAMETERS_TOPIC', 'NODE_PARAMETERS_QOS',
           'GAP_TOPIC', 'STATUS_QOS', 'RecordedTopics', 'topic_kind', 'contract_qos', 'adapted_qos',
           'message_class', 'graph_type_hash']

_JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
_PARAMETER_EVENT_TYPE = 'rcl_interfaces/msg/ParameterEvent'
#: Sim time, recorded as often as the plant sends it (never taken for one message per sample).
CLOCK_TOPIC = TOPIC_SPECS['clock'].name
CLOCK_TYPE = TOPIC_SPECS['clock'].type
#: The nodes' reports; the recorder records them (the newest ``sim_time`` of each is kept) and
#: publishes its own counters there at 1 Hz with this history depth.
DIAGNOSTICS_TOPIC = TOPIC_SPECS['diagnostics'].name
DIAGNOSTICS_DEPTH = QOS[TOPIC_SPECS['diagnostics'].qos].depth
#: Where every flm node's configuration goes out latched (relative name), the recorder's too
#: (with ``NODE_PARAMETERS_QOS``).
NODE_PARAMETERS_TOPIC = TOPICS['node_parameters']


@dataclass(frozen=True)
class ContractTopic:
    """A topic of the interface contract as the recorder subscribes to it.

    Attributes
    ----------
    type : str
        Message type, ``package/msg/Name``.
    reliable : bool
        Reliable (else best effort: a reliable reader would match no best-effort writer).
    transient_local : bool
        Latched (the configuration of nodes started before the recorder still arrives).
    live : bool
        Published at the display rate only, not per sample (``flm/live/link_shape``).
    """

    type: str
    reliable: bool
    transient_local: bool
    live: bool


def _contract_topic(spec: TopicSpec) -> ContractTopic:
    qos = QOS[spec.qos]
    return ContractTopic(type=spec.type, reliable=qos.reliable, transient_local=qos.transient_local,
                         live=spec.rate == 'live')


#: The interface contract's topics (relative names), subscribed at start-up, before discovery,
#: so a plant started after the recorder loses nothing.
CONTRACT = {spec.name: _contract_topic(spec) for role, spec in TOPIC_SPECS.items()
            if role in TOPICS and spec.recorded}
#: Their types by relative name.
CONTRACT_TYPES = {name: topic.type for name, topic in CONTRACT.items()}
#: Absolute topics recorded whatever ``topics`` says (with the QoS their publishers offer).
EXTRA_TOPICS = ('/parameter_events', '/rosout', DIAGNOSTICS_TOPIC, CLOCK_TOPIC)
#: Stamp gaps are counted on this topic (relative name).
GAP_TOPIC = TOPICS['joint_states']
#: The status is latched: reliable, transient local, the newest only.
STATUS_QOS = qos_profile('latched')

_MESSAGE_CLASSES = {_JOINT_STATE_TYPE: JointState, _PARAMETER_EVENT_TYPE: ParameterEvent}


def topic_kind(type_name: str, live_only: bool) -> tuple[bool, bool]:
    """Whether a topic of this type is per-sample and whether its messages are stamped.

    Parameters
    ----------
    type_name : str
        The topic's message type.
    live_only : bool
        A display-rate topic (a sample per display interval, not per plant sample).

    Returns
    -------
    per_sample : bool
        A ``sensor_msgs/JointState`` per plant sample: its distinct samples are counted.
    stamped : bool
        Its time is the message's first field (a header's stamp, or /clock's time), so a re-sent
        copy is told by stamp and bytes. /clock is stamped but not per-sample: the plant may
        send it once per several samples, and it is never counted as samples.
    """
    per_sample = type_name == _JOINT_STATE_TYPE and not live_only
    return per_sample, per_sample or live_only or type_name == CLOCK_TYPE


def contract_qos(name: str, depth: int) -> QoSProfile:
    """The QoS the recorder subscribes to the contract topic ``name`` (relative) with.

    Keep-last ``depth`` (the ``qos_depth`` parameter: room while the recorder is busy), the
    contract's reliability and durability.
    """
    topic = CONTRACT.get(name, ContractTopic(_JOINT_STATE_TYPE, True, False, False))
    return qos_profile(replace(QOS['data'], depth=depth, reliable=topic.reliable,
                               transient_local=topic.transient_local))


def adapted_qos(offers, depth: int) -> QoSProfile:
    """rosbag2's ``adapt_request_to_offers``: the strongest QoS every publisher offers."""
    reliable = all(o.qos_profile.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = all(o.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return qos_profile(QosSpec(depth, reliable=reliable, transient_local=latched))


def message_class(type_name: str):
    """The installed message class of ``package/msg/Name``.

    Raises
    ------
    ImportError, AttributeError, ValueError
        If the type is not installed or the name is malformed.
    """
    cls = _MESSAGE_CLASSES.get(type_name)
    if cls is None:
        package, kind, name = type_name.split('/')
        cls = getattr(importlib.import_module(f'{package}.{kind}'), name)
        _MESSAGE_CLASSES[type_name] = cls
    return cls


def graph_type_hash(publishers) -> str | None:
    """The ``RIHS01_...`` type hash the graph reports for a topic's publishers.

    None if no publisher reports a valid one (the writer then falls back to the installed type
    description, see :func:`flm_tools.bag.type_description_hash`).
    """
    for info in publishers:
        text = str(info.topic_type_hash)
        if text.startswith('RIHS'):
            return text
    return None


class RecordedTopics:
    """The recorder's topics resolved in its namespace, and the rule of what it records.

    Parameters
    ----------
    namespace : str
        The node's namespace (``/`` or ``/rig2``).
    selected : sequence of str
        The ``topics`` parameter, resolved (absolute names); empty: every ``flm/`` topic.
    drawing : bool
        Whether the recorder draws the rig itself (then a foreign ``flm/rig_markers`` is not
        recorded: a replay publishes a bag's drawing).
    tap : bool
        Whether the plant's per-sample messages come from its tap
        (:mod:`flm_ros_common.sample_tap`): the recorder then subscribes to none of
        :attr:`tapped` and writes them from the tap's batches.
    """

    def __init__(self, namespace: str, selected=(), drawing: bool = False, tap: bool = False) -> None:
        self.prefix = namespace.rstrip('/') + '/'
        self.selected = tuple(selected)
        self.drawing = drawing
        self.tap = self.prefix + TOPICS['sample_tap']
        self.flm_prefix = f'{self.prefix}{NAMESPACE}/'
        self.gap = self.prefix + GAP_TOPIC
        self.node_parameters = self.prefix + NODE_PARAMETERS_TOPIC
        self.shape = self.prefix + TOPICS['link_shape']
        self.scene = self.prefix + SCENE_TOPIC
        self.status = self.prefix + STATUS_TOPIC
        #: ``{absolute topic: its index in a tap record}`` of the topics the tap carries, and
        #: recorded (empty without a tap).
        self.tapped = {self.prefix + TOPICS[role]: index for index, role in enumerate(TAP_ROLES)
                       if tap and self.wanted(self.prefix + TOPICS[role])}

    def wanted(self, topic: str) -> bool:
        """Whether ``topic`` (absolute) is recorded."""
        if topic in EXTRA_TOPICS or topic == self.node_parameters:
            return True
        if topic == self.status:
            return False  # our own report, not part of the run
        if topic == self.tap:
            return False  # its batches are written as the messages they carry
        if topic == self.scene and self.drawing:
            return False  # drawn here from the joint states (a replay publishes a bag's drawing)
        if self.selected:
            return topic in self.selected
        if topic == self.shape:
            return True  # a live topic with no per-sample original: the beam's drawing needs it
        # not the viewers' copies (flm/live/*) of samples the bag has (flm_ros_common.live)
        return topic.startswith(self.flm_prefix) and not topic.startswith(self.flm_prefix + 'live/')

    def contract(self, depth: int) -> list[tuple[str, str, QoSProfile]]:
        """``(topic, type, QoS)`` of each contract topic recorded, to subscribe at start-up."""
        return [(self.prefix + name, topic.type, contract_qos(name, depth))
                for name, topic in CONTRACT.items()
                if self.wanted(self.prefix + name) and self.prefix + name not in self.tapped]

    def live_only(self, topic: str) -> bool:
        """Whether ``topic`` (absolute) is the display-rate topic the recorder records."""
        return topic == self.shape
