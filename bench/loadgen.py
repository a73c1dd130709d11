"""Figure 5's load generator: the per-sample topics of the flm graph at increasing sample rates.

    python -m bench.loadgen --rates 500,1000,2000 --seconds 3 [--gap 1.0]

Per sample it publishes what the plant and the controller publish, with the same types, shapes
and QoS (reliable, keep last 1000): ``/clock``, ``flm/joint_states``,
``flm/measured_joint_states``, ``flm/applied_voltage``, ``flm/voltage_command``,
``flm/reference``, ``flm/controller_state``: 7 messages. Step ``i`` stamps its samples from
``1000 * (i + 1)`` s on, so a bag of the whole ramp can be counted step by step. It waits until
every publisher is matched, then runs each step for ``--seconds`` at its rate (publishing the
samples due every 0.5 ms; a step that cannot keep up publishes what it can in that time), pauses
``--gap`` s between steps, and prints one JSON line per step: ``rate`` asked, ``samples``,
``messages``, ``seconds`` taken and the ``offered`` message rate.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

__all__ = ['TOPICS', 'main']

#: (topic, kind) in publishing order; ``clock`` is rosgraph_msgs/Clock, the rest JointState.
TOPICS = (('/clock', 'clock'), ('flm/joint_states', 'state'), ('flm/measured_joint_states',
          'measured'), ('flm/voltage_command', 'voltage'), ('flm/reference', 'reference'),
          ('flm/controller_state', 'internals'), ('flm/applied_voltage', 'voltage'))
STEP_STAMP_S = 1000


def _messages():
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from flm_ros_common.interface import CONTROLLER_STATE_NAMES, JOINT_NAMES, MOTOR_NAMES, REFERENCE_NAMES

    def joint(names, position=(), velocity=(), effort=()):
        msg = JointState()
        msg.name = list(names)
        msg.position, msg.velocity, msg.effort = list(position), list(velocity), list(effort)
        return msg

    return {
        'clock': Clock(),
        'state': joint(JOINT_NAMES, (0.1, 0.01), (0.2, -0.3)),
        'measured': joint(JOINT_NAMES, (0.1, 0.01)),
        'voltage': joint(MOTOR_NAMES, effort=(0.5,)),
        'reference': joint(REFERENCE_NAMES, (0.1, 0.2, 0.3)),
        'internals': joint(CONTROLLER_STATE_NAMES, (0.0,) * len(CONTROLLER_STATE_NAMES)),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rates', required=True, help='comma-separated sample rates (Hz)')
    parser.add_argument('--seconds', type=float, default=3.0, help='length of each step (s)')
    parser.add_argument('--gap', type=float, default=1.0, help='pause between steps (s)')
    args = parser.parse_args(argv)
    rates = [float(r) for r in args.rates.split(',')]

    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from flm_ros_common.executor import hot_path

    rclpy.init()
    node = rclpy.create_node('bench_loadgen')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    messages = _messages()
    publishers = []
    for topic, kind in TOPICS:
        msg_type = Clock if kind == 'clock' else JointState
        publishers.append((node.create_publisher(msg_type, topic, qos, **hot_path()),
                           messages[kind], kind == 'clock'))
    try:
        deadline = time.monotonic() + 60.0
        while any(p.get_subscription_count() == 0 for p, _, _ in publishers):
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
            while (now := time.perf_counter()) < end:
                due = int((now - start) * rate) + 1
                while k < due:
                    sec, nanosec = divmod(base_ns + k * period_ns, 1_000_000_000)
                    for publisher, msg, is_clock in publishers:
                        stamp = msg.clock if is_clock else msg.header.stamp
                        stamp.sec, stamp.nanosec = sec, nanosec
                        publisher.publish(msg)
                    k += 1
                ahead = start + k / rate - time.perf_counter()
                if ahead > 0:
                    time.sleep(min(ahead, 0.0005))
            seconds = time.perf_counter() - start
            print(json.dumps({'step': step, 'rate': rate, 'samples': k,
                              'messages': k * len(publishers), 'seconds': seconds,
                              'offered': k * len(publishers) / seconds}), flush=True)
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
