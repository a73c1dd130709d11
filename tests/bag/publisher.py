"""A stand-in for the rig in the recorder process tests: numbered samples on flm topics at a rate.

    python publisher.py --rate 1000 --count 2000 [--topics N] [--clock] [--forever] [--go FILE]
                        [--contract old|new]

Sample ``k`` is stamped ``k / rate`` (sim time) and carries ``k`` in ``position[0]`` (state),
``effort[0]`` (applied voltage) and ``y_d`` (reference), so a bag of it can be checked for holes and
analysed. With ``--contract new`` (issue 24) there is no ``flm/applied_voltage``: the state carries
the voltage held over the step that ended at it in ``effort`` (``[k - 1, 0]``, ``[0, 0]`` at sample
0), and ``/clock`` goes out every 10th sample only, as the plant's ``clock_decimation`` default.

It waits until every publisher has a subscriber (the recorder); with ``--go FILE`` it then sends
warm-up samples (number -1, stamp 0) on every topic every 50 ms until FILE exists: a reliable
volatile reader gets only what is published after *it* has matched the writer, which the writer
cannot see, so the test creates FILE once the recorder reports a warm-up sample on each topic. Then
it prints ``ready``, publishes (pacing itself to the rate; on a busy machine it falls behind, it
never skips), prints ``published N``, and exits once every reader has acknowledged every sample.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from flm_ros_common.interface import (
    DATA_QOS_DEPTH,
    REFERENCE_NAMES,
    named_values_message,
    stamp_from_nanoseconds,
    state_message,
    voltage_message,
)

EXTRA_TOPICS = ('flm/measured_joint_states', 'flm/voltage_command', 'flm/controller_state',
                'flm/observer/joint_states')


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--count', type=int, default=1000)
    parser.add_argument('--topics', type=int, default=3, help='3 (state, voltage, reference) .. 7')
    parser.add_argument('--clock', action='store_true', help='also /clock, as the plant does')
    parser.add_argument('--forever', action='store_true', help='ignore --count, run until killed')
    parser.add_argument('--go', default=None, help='warm up until this file exists')
    parser.add_argument('--contract', choices=('old', 'new'), default='old',
                        help='new: the applied voltage in the state, /clock every 10 samples')
    args = parser.parse_args()
    new = args.contract == 'new'
    rclpy.init()
    node = Node('test_publisher')
    # Ten times the rig's history: on a machine loaded by other jobs the middleware drops
    # samples in transit now and then, and reliable delivery repairs them only while the writer
    # still holds them. The tests are about the recorder keeping up, not about that margin.
    qos = QoSProfile(depth=10 * DATA_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    state = node.create_publisher(JointState, 'flm/joint_states', qos)
    applied = None if new else node.create_publisher(JointState, 'flm/applied_voltage', qos)
    reference = node.create_publisher(JointState, 'flm/reference', qos)
    extras = [node.create_publisher(JointState, t, qos) for t in EXTRA_TOPICS[:args.topics - 3]]
    clock = node.create_publisher(Clock, '/clock', qos) if args.clock else None
    publishers = [p for p in (state, applied, reference, *extras, clock) if p is not None]
    deadline = time.monotonic() + 60
    while any(p.get_subscription_count() == 0 for p in publishers):
        if time.monotonic() > deadline:
            print('no subscriber within 60 s', file=sys.stderr)
            return 1
        time.sleep(0.05)
    if args.go:
        warm = state_message(stamp_from_nanoseconds(0), [-1.0, 0.0, 0.0, 0.0])
        while not os.path.exists(args.go):
            if time.monotonic() > deadline:
                print(f'{args.go} did not appear within 60 s', file=sys.stderr)
                return 1
            for publisher in publishers[:-1] if clock is not None else publishers:
                publisher.publish(warm)
            if clock is not None:
                clock.publish(Clock())
            time.sleep(0.05)
    else:
        time.sleep(0.5)
    print('ready', flush=True)
    period_ns = round(1e9 / args.rate)
    start = time.monotonic()
    k = 0
    try:
        while args.forever or k < args.count:
            stamp = stamp_from_nanoseconds(k * period_ns)
            msg = state_message(stamp, [float(k), 0.0, 0.0, 0.0])
            if new:
                msg.effort = [float(k - 1) if k else 0.0, 0.0]
            state.publish(msg)
            if applied is not None:
                applied.publish(voltage_message(stamp, float(k)))
            reference.publish(named_values_message(stamp, REFERENCE_NAMES, [float(k), 0.0, 0.0]))
            for extra in extras:
                extra.publish(msg)
            if clock is not None and (not new or k % 10 == 0):
                clock.publish(Clock(clock=stamp))
            k += 1
            ahead = start + k / args.rate - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
    except KeyboardInterrupt:  # stopped by the test (--forever): its reader may be gone
        node.destroy_node()
        rclpy.try_shutdown()
        return 0
    elapsed = time.monotonic() - start
    print(f'published {k} samples on {len(publishers)} topics in {elapsed:.2f} s '
          f'({k * len(publishers) / max(elapsed, 1e-9):.0f} msg/s)', flush=True)
    # The writers' history goes with them: a sample lost on the way is repaired only after the
    # writer's next heartbeat (seconds), so wait until every reader has acknowledged everything.
    deadline = time.monotonic() + 60
    for publisher in publishers:
        left = max(deadline - time.monotonic(), 0.0)
        if not publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            print(f'{publisher.topic_name}: not acknowledged within 60 s', file=sys.stderr)
            return 1
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
