"""Baseline of figure 3: a bare rclpy ping-pong, the raw round-trip limit of the middleware here.

A pinger publishes a ``sensor_msgs/JointState`` shaped like the plant's state (hub and link
positions and velocities, stamped) and waits; an echo node answers each one with a
``sensor_msgs/JointState`` shaped like the controller's voltage command (the same stamp, one
effort); the pinger sends the next on receipt. Reliable, keep-last QoS of depth 1000 like the data
topics; the default ``SingleThreadedExecutor``. Nothing of flm_ros is used.

    python -m bench.baselines.rclpy_pingpong echo     # the second process of the two-process variant

:func:`measure_round_trips` runs either variant and returns round trips per second per window.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

PING, PONG = 'bench/ping', 'bench/pong'
ROOT = Path(__file__).resolve().parents[2]


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=1000)


def _make_echo(context):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Echo(Node):
        def __init__(self):
            super().__init__('bench_echo', context=context)
            self.pub = self.create_publisher(JointState, PONG, _qos())
            self.create_subscription(JointState, PING, self.on_ping, _qos())

        def on_ping(self, msg):
            out = JointState()
            out.header.stamp = msg.header.stamp
            out.name = ['hub_motor']
            out.effort = [0.5 * msg.position[0]]
            self.pub.publish(out)

    return Echo()


def _make_pinger(context):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Pinger(Node):
        def __init__(self):
            super().__init__('bench_pinger', context=context)
            self.pub = self.create_publisher(JointState, PING, _qos())
            self.sub = self.create_subscription(JointState, PONG, self.on_pong, _qos())
            self.seq = 0
            self.count = 0
            self.sent_at = 0.0

        def send(self):
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.seq, 1000)
            msg.header.stamp.nanosec *= 1_000_000
            msg.name = ['hub', 'link']
            msg.position = [0.1 * self.seq, 0.0]
            msg.velocity = [0.0, 0.0]
            self.sent_at = time.perf_counter()
            self.pub.publish(msg)

        def on_pong(self, msg):
            sec, nanosec = divmod(self.seq, 1000)
            if msg.header.stamp.sec == sec and msg.header.stamp.nanosec == nanosec * 1_000_000:
                self.count += 1
                self.seq += 1
                self.send()

    return Pinger()


def _spin_rounds(executor, pinger, seconds: float) -> float:
    """Round trips per second over ``seconds`` of ping-pong (resend after 0.5 s of silence)."""
    start_count = pinger.count
    start = time.perf_counter()
    end = start + seconds
    while True:
        now = time.perf_counter()
        if now >= end:
            break
        executor.spin_once(timeout_sec=0.05)
        if time.perf_counter() - pinger.sent_at > 0.5:
            pinger.send()
    return (pinger.count - start_count) / (time.perf_counter() - start)


def _wait_matched(executor, pinger, timeout: float = 30.0) -> None:
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline:
        if pinger.pub.get_subscription_count() >= 1 and pinger.sub.get_publisher_count() >= 1:
            return
        executor.spin_once(timeout_sec=0.05)
    raise TimeoutError('the echo node did not appear within 30 s')


def measure_round_trips(windows: int, seconds: float, two_process: bool, env: dict) -> list[float]:
    """Round trips per second in each of ``windows`` windows of ``seconds``.

    Parameters
    ----------
    windows, seconds : int, float
        Number and length of the measurement windows (after a 1 s warm-up).
    two_process : bool
        Echo in a second process (True) or both nodes on one executor in this process.
    env : dict
        The ROS environment (domain, discovery range, ROS_HOME); applied to this process too.
    """
    os.environ.update(env)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    echo_proc = None
    if two_process:
        echo_proc = subprocess.Popen([sys.executable, '-m', 'bench.baselines.rclpy_pingpong', 'echo'],
                                     cwd=ROOT, env=env, start_new_session=True,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    try:
        pinger = _make_pinger(context)
        nodes.append(pinger)
        if not two_process:
            nodes.append(_make_echo(context))
        for node in nodes:
            executor.add_node(node)
        _wait_matched(executor, pinger)
        pinger.send()
        _spin_rounds(executor, pinger, 1.0)      # warm-up
        return [_spin_rounds(executor, pinger, seconds) for _ in range(windows)]
    finally:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        if echo_proc is not None:
            _stop(echo_proc)


def _stop(proc: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
        if proc.poll() is not None:
            break
        os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue
    if proc.stderr is not None:
        proc.stderr.close()


def _echo_main() -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = _make_echo(None)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description='bare rclpy ping-pong: the echo side')
    parser.add_argument('role', choices=('echo',))
    parser.parse_args()
    sys.exit(_echo_main())
