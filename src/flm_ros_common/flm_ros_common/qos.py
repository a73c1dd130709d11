"""The rclpy QoS profiles of the contract (:data:`flm_ros_common.interface.QOS`), built once."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from flm_ros_common.interface import QOS, TOPIC_SPECS, QosSpec

__all__ = ['qos_profile', 'topic_qos']


def qos_profile(spec: QosSpec | str) -> QoSProfile:
    """The ``QoSProfile`` of a :class:`QosSpec` or of its key in :data:`QOS`."""
    if isinstance(spec, str):
        spec = QOS[spec]
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE)


def topic_qos(role: str) -> QoSProfile:
    """The ``QoSProfile`` of the contract topic ``role`` (:data:`TOPIC_SPECS`)."""
    return qos_profile(TOPIC_SPECS[role].qos)
