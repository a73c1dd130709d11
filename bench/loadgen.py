"""Figure 5's load generator: the per-sample topics of the flm graph at increasing sample rates.

    python -m bench.loadgen --rates 500,1000,2000 --seconds 3 [--gap 1.0] [--clock-decimation N]

Per sample it publishes what the plant and the controller publish with their defaults
(:data:`flm_ros_common.interface.TOPIC_SPECS`, ``publish_internals`` off), with the same types,
shapes and QoS: ``flm/joint_states`` and ``flm/measured_joint_states`` (the applied voltage in
``effort[0]``), ``/clock`` every ``--clock-decimation`` samples (default: the plant's), and
``flm/voltage_command``: 3 messages a sample and 1 of ``/clock`` every N. Step ``i`` stamps its
samples from ``1000 * (i + 1)`` s on, so a bag of the whole ramp can be counted step by step. It
waits until every publisher is matched, then runs each step for ``--seconds`` at its rate
(publishing the samples due every 0.5 ms; a step that cannot keep up publishes what it can in
that time), pauses ``--gap`` s between steps, and prints one JSON line per step: ``rate`` asked,
``samples``, ``messages``, ``published`` per topic, ``per_sample`` (messages a sample on
average), ``seconds`` taken and the ``offered`` message rate.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from flm_ros_common.interface import TOPIC_SPECS

__all__ = ['TOPICS', 'ROLES', 'main']

#: Contract roles in publishing order: the plant's state, sensors and /clock, the controller's answer.
ROLES = ('joint_states', 'measured', 'clock', 'voltage_command')
#: ``(absolute topic, role)`` in publishing order; ``clock`` is rosgraph_msgs/Clock, the rest JointState.
TOPICS = tuple(('/' + TOPIC_SPECS[role].name.lstrip('/'), role) for role in ROLES)
STEP_STAMP_S = 1000


def _messages():
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from flm_ros_common.interface import JOINT_NAMES, MOTOR_NAMES

    def joint(names, position=(), velocity=(), effort=()):
        msg = JointState()
        msg.name = list(names)
        msg.position, msg.velocity, msg.effort = list(position), list(velocity), list(effort)
        return msg

    return {
        'clock': Clock(),
        'joint_states': joint(JOINT_NAMES, (0.1, 0.01), (0.2, -0.3), (0.5, 0.0)),
        'measured': joint(JOINT_NAMES, (0.1, 0.01), (), (0.5, 0.0)),
        'voltage_command': joint(MOTOR_NAMES, effort=(0.5,)),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rates', required=True, help='comma-separated sample rates (Hz)')
    parser.add_argument('--seconds', type=float, default=3.0, help='length of each step (s)')
    parser.add_argument('--gap', type=float, default=1.0, help='pause between steps (s)')
    parser.add_argument('--clock-decimation', type=int, default=None,
                        help="samples per /clock message (default: the plant's clock_decimation)")
    args = parser.parse_args(argv)
    rates = [float(r) for r in args.rates.split(',')]

    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from flm_plant.plant_node import NODE_SPECS
    from flm_ros_common.executor import hot_path
    from flm_ros_common.qos import topic_qos

    decimation = args.clock_decimation or int(NODE_SPECS['clock_decimation'].default)
    rclpy.init()
    node = rclpy.create_node('bench_loadgen')
    messages = _messages()
    publishers = []
    for topic, role in TOPICS:
        msg_type = Clock if role == 'clock' else JointState
        publishers.append((node.create_publisher(msg_type, topic, topic_qos(role), **hot_path()),
                           messages[role], role == 'clock', topic))
    per_sample = sum(1.0 / decimation if is_clock else 1.0 for _, _, is_clock, _ in publishers)
    try:
        deadline = time.monotonic() + 60.0
        while any(p.get_subscription_count() == 0 for p, _, _, _ in publishers):
            if time.monotonic() > deadline:
                print(json.dumps({'error': 'no subscriber (the recorder) within 60 s'}), flush=True)
                return 1
            time.sleep(0.05)
        time.sleep(1.0)  # matched both ways: let the reliable readers settle
        print(json.dumps({'ready': True}), flush=True)
        for step, rate in enumerate(rates):
            base_ns = (step + 1) * STEP_STAMP_S * 1_000_000_000
            period_ns = round(1e9 / rate)
            start = time.perf_counter()
            end = start + args.seconds
            k = 0
            published = dict.fromkeys((topic for *_, topic in publishers), 0)
            while (now := time.perf_counter()) < end:
                due = int((now - start) * rate) + 1
                while k < due:
                    sec, nanosec = divmod(base_ns + k * period_ns, 1_000_000_000)
                    for publisher, msg, is_clock, topic in publishers:
                        if is_clock and k % decimation:
                            continue
                        stamp = msg.clock if is_clock else msg.header.stamp
                        stamp.sec, stamp.nanosec = sec, nanosec
                        publisher.publish(msg)
                        published[topic] += 1
                    k += 1
                ahead = start + k / rate - time.perf_counter()
                if ahead > 0:
                    time.sleep(min(ahead, 0.0005))
            seconds = time.perf_counter() - start
            messages_sent = sum(published.values())
            print(json.dumps({'step': step, 'rate': rate, 'samples': k, 'messages': messages_sent,
                              'published': published, 'per_sample': per_sample,
                              'seconds': seconds, 'offered': messages_sent / seconds}), flush=True)
            time.sleep(args.gap)
        time.sleep(1.0)  # let reliable delivery finish before the writers go away
    except KeyboardInterrupt:
        return 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
