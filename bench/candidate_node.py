"""Run a shipped node executable as one of issue 15's per-sample candidates (bench only).

``python -m bench.candidate_node VARIANT MODULE [ARGS...]`` applies the variant's change to the
node classes, then runs ``MODULE``'s ``main`` with ``ARGS`` as its command line, so the candidate
is the shipped node with that one difference:

``shipped``
    no change.
``depth1``
    the controller's state subscription is KEEP_LAST 1 and handed each message as it comes (the
    middleware keeps only the newest, instead of our newest-only take of the whole queue).
``fewer_publishes``
    per sample the plant publishes only ``flm/joint_states`` and ``/clock`` (every
    ``clock_decimation`` samples), the controller only ``flm/voltage_command`` (as it does with
    ``publish_internals`` off): ``flm/measured_joint_states`` and the live copies of the
    sensors, the reference and the controller's internals are not published. The upper bound of
    what moving the sensors off the per-sample path could give (the bag, and an observer, would
    then lack them).
``best_effort``
    every per-sample topic of the plant and the controller (:data:`TOPIC_SPECS` rate ``sample``,
    ``optional`` or ``clock``) best effort (as sensor streams are).

Nothing here is used by the nodes: the candidates that lose stay out of ``src/``.
"""

from __future__ import annotations

import importlib
import sys

from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from flm_controller import smc_node
from flm_plant import plant_node
from flm_ros_common import executor, qos
from flm_ros_common.interface import QOS, TOPIC_SPECS

VARIANTS = ('shipped', 'depth1', 'fewer_publishes', 'best_effort')


def _depth1() -> None:
    create = smc_node.SmcNode.create_subscription

    def create_subscription(self, msg_type, topic, callback, qos, **kwargs):
        if msg_type is JointState:
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE)
        return create(self, msg_type, topic, callback, qos, **kwargs)

    smc_node.SmcNode.create_subscription = create_subscription
    smc_node.HotSubscription = lambda subscription, newest_only=False: executor.HotSubscription(subscription)


def _mute(publisher) -> None:
    publisher.publish = lambda *args: None


def _fewer_publishes() -> None:
    controller_init = smc_node.SmcNode.__init__

    def controller(self, *args, **kwargs):
        controller_init(self, *args, **kwargs)
        for live in (self._reference_live, self._internals_live):
            _mute(live.publisher)
        for publisher in (self._reference_pub, self._internals_pub):  # with publish_internals
            if publisher is not None:
                _mute(publisher)

    plant_init = plant_node.PlantNode.__init__

    def plant(self, *args, **kwargs):
        plant_init(self, *args, **kwargs)
        _mute(self._measured_pub)
        _mute(self._measured_live.publisher)

    smc_node.SmcNode.__init__ = controller
    plant_node.PlantNode.__init__ = plant


def _best_effort() -> None:
    per_sample = {role for role, spec in TOPIC_SPECS.items()
                  if spec.rate in ('sample', 'optional', 'clock')}

    def topic_qos(role: str) -> QoSProfile:
        if role not in per_sample:
            return qos.topic_qos(role)
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QOS[TOPIC_SPECS[role].qos].depth,
                          reliability=ReliabilityPolicy.BEST_EFFORT)

    # The nodes build every profile through their module's topic_qos.
    smc_node.topic_qos = topic_qos
    plant_node.topic_qos = topic_qos


def main() -> int:
    variant, module, *args = sys.argv[1:]
    if variant not in VARIANTS:
        raise SystemExit(f'candidate_node: unknown variant {variant!r} (one of {", ".join(VARIANTS)})')
    {'shipped': lambda: None, 'depth1': _depth1, 'fewer_publishes': _fewer_publishes,
     'best_effort': _best_effort}[variant]()
    sys.argv = [module, *args]
    return importlib.import_module(module).main()


if __name__ == '__main__':
    sys.exit(main())
