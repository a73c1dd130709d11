"""Baseline of figure 3: a bare rclpy ping-pong, the raw round-trip limit of the middleware here.

A pinger publishes a ``sensor_msgs/JointState`` shaped like the plant's state (hub and link
positions and velocities, stamped) and waits; an echo node answers each one with a
``sensor_msgs/JointState`` shaped like the controller's voltage command (the same stamp, one
effort); the pinger sends the next on receipt. Reliable, keep-last QoS of depth 1000 like the data
topics. Each side spins either rclpy's ``SingleThreadedExecutor`` (``--executor single``) or its
C++ ``rclpy.experimental.EventsExecutor`` (``events``), both in a ``spin_once`` loop: the figures
measure both and take the faster as the middleware's limit. Nothing of flm_ros is used.

    python -m bench.baselines.rclpy_pingpong echo --executor events   # the second process
    python -m bench.baselines.rclpy_pingpong pacer --rate 1000 --seconds 10

:func:`measure_round_trips` runs either variant and returns round trips per second per window;
:class:`PingPongSession` keeps one open so a figure can interleave its windows with its own.

The ``pacer`` is figure 4's baseline, the plain real-time loop a user would write: a 1 kHz
wall-clock timer (steady clock) publishes ping ``k`` stamped ``k`` ms and, at the next tick,
counts whether the echo's answer to ``k`` arrived in time (on time), only the answer to ``k - 1``
(late) or neither (missing): the plant's realtime counters for its commands. It prints one JSON
line with the counts over ``--seconds`` after ``--warmup``.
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
EXECUTORS = ('single', 'events')


def topics(executor: str) -> tuple[str, str]:
    """Ping and pong topics of a session on ``executor``: sessions on both executors run side by
    side in one domain, and an echo must answer its own pinger only."""
    if executor == 'single':
        return PING, PONG
    return f'{PING}_{executor}', f'{PONG}_{executor}'


def make_executor(kind: str, context=None):
    """``SingleThreadedExecutor`` (``'single'``) or ``EventsExecutor`` (``'events'``) on ``context``."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == 'single':
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    raise ValueError(f'executor {kind!r} must be one of {EXECUTORS}')


def _qos():
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=1000)


def _make_echo(context, executor: str = 'single'):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Echo(Node):
        def __init__(self):
            super().__init__(f'bench_echo_{executor}', context=context)
            ping, pong = topics(executor)
            self.pub = self.create_publisher(JointState, pong, _qos())
            self.create_subscription(JointState, ping, self.on_ping, _qos())

        def on_ping(self, msg):
            out = JointState()
            out.header.stamp = msg.header.stamp
            out.name = ['hub_motor']
            out.effort = [0.5 * msg.position[0]]
            self.pub.publish(out)

    return Echo()


def _make_pinger(context, executor: str = 'single'):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Pinger(Node):
        def __init__(self):
            super().__init__(f'bench_pinger_{executor}', context=context)
            ping, pong = topics(executor)
            self.pub = self.create_publisher(JointState, ping, _qos())
            self.sub = self.create_subscription(JointState, pong, self.on_pong, _qos())
            self.seq = 0
            self.count = 0
            self.sent_at = 0.0
            self.rtts = []  # seconds, one per answered ping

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
                self.rtts.append(time.perf_counter() - self.sent_at)
                self.count += 1
                self.seq += 1
                self.send()

    return Pinger()


def _spin_rounds(executor, pinger, seconds: float) -> float:
    """Round trips per second over ``seconds`` of ping-pong (resend after 0.5 s of silence)."""
    start_count = pinger.count
    pinger.rtts = []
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


class PingPongSession:
    """A running ping-pong whose windows a figure interleaves with its own measurements.

    Between :meth:`window` calls nothing spins: the echo process sleeps in its executor's wait,
    so the session costs no CPU while another measurement runs.

    Parameters
    ----------
    two_process : bool
        Echo in a second process (True) or both nodes on one executor in this process.
    env : dict
        The ROS environment (domain, discovery range, ROS_HOME); applied to this process too.
    warmup : float
        Seconds of ping-pong after matching, before the first window.
    """

    def __init__(self, two_process: bool, env: dict, warmup: float = 1.0,
                 executor: str = 'single') -> None:
        os.environ.update(env)
        import rclpy

        self._rclpy = rclpy
        self.echo_proc = None
        if two_process:
            self.echo_proc = subprocess.Popen(
                [sys.executable, '-m', 'bench.baselines.rclpy_pingpong', 'echo', '--executor',
                 executor], cwd=ROOT, env=env, start_new_session=True,
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = make_executor(executor, self.context)
        self.nodes = []
        try:
            self.pinger = _make_pinger(self.context, executor)
            self.nodes.append(self.pinger)
            if not two_process:
                self.nodes.append(_make_echo(self.context, executor))
            for node in self.nodes:
                self.executor.add_node(node)
            _wait_matched(self.executor, self.pinger)
            self.pinger.send()
            _spin_rounds(self.executor, self.pinger, warmup)
        except BaseException:
            self.close()
            raise

    def window(self, seconds: float) -> float:
        """Round trips per second over ``seconds``."""
        # A pong that arrived between windows waits in the queue and restarts the exchange.
        return _spin_rounds(self.executor, self.pinger, seconds)

    def rtts(self) -> list[float]:
        """Round-trip times (s) of the last window."""
        return list(self.pinger.rtts)

    def close(self) -> None:
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.nodes = []
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)
        if self.echo_proc is not None:
            _stop(self.echo_proc)
            self.echo_proc = None

    def __enter__(self) -> PingPongSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def measure_round_trips(windows: int, seconds: float, two_process: bool, env: dict,
                        executor: str = 'single') -> list[float]:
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
    with PingPongSession(two_process, env, executor=executor) as session:
        return [session.window(seconds) for _ in range(windows)]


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


def _pacer_main(rate: float, seconds: float, warmup: float, subscribers: int) -> int:
    import json

    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import ExternalShutdownException
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = Node('bench_pacer')
    pub = node.create_publisher(JointState, PING, _qos())
    latest = [-1]

    def on_pong(msg):
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        latest[0] = max(latest[0], stamp)

    node.create_subscription(JointState, PONG, on_pong, _qos())
    period_ns = round(1e9 / rate)
    state = {'k': -1, 'on_time': 0, 'late': 0, 'missing': 0, 'ticks': 0, 'first': None}
    phase = {'measuring': False, 'done': False}
    msg = JointState()
    msg.name = ['hub', 'link']
    msg.velocity = [0.0, 0.0]

    def on_tick():
        k = state['k']
        if k >= 0 and phase['measuring']:
            stamp = k * period_ns
            state['ticks'] += 1
            if latest[0] >= stamp:
                state['on_time'] += 1
            elif latest[0] >= stamp - period_ns:
                state['late'] += 1
            else:
                state['missing'] += 1
        k += 1
        state['k'] = k
        if phase['measuring'] and state['first'] is None:
            state['first'] = k * period_ns
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * period_ns, 1_000_000_000)
        msg.position = [0.001 * k, 0.0]
        pub.publish(msg)

    code = 0
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < subscribers or node.count_publishers(PONG) < 1:
            if time.monotonic() > deadline:
                print(json.dumps({'error': 'the echo (and probe) did not appear within 30 s'}))
                return 1
            rclpy.spin_once(node, timeout_sec=0.05)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        node.create_timer(period_ns * 1e-9, on_tick, clock=steady)
        start = time.monotonic()
        while time.monotonic() < start + warmup:
            rclpy.spin_once(node, timeout_sec=0.01)
        phase['measuring'] = True
        measured = time.monotonic()
        while time.monotonic() < measured + seconds:
            rclpy.spin_once(node, timeout_sec=0.01)
        wall = time.monotonic() - measured
        phase['measuring'] = False
        print(json.dumps({'ticks': state['ticks'], 'on_time': state['on_time'],
                          'late': state['late'], 'missing': state['missing'], 'wall': wall,
                          'first_stamp_ns': state['first'], 'last_stamp_ns': state['k'] * period_ns}),
              flush=True)
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return code


def _echo_main(executor_kind: str) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    # Our own handlers and a spin_once loop: the EventsExecutor's spin() does not stop on SIGINT.
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = _make_echo(None, executor_kind)
    executor = make_executor(executor_kind)
    executor.add_node(node)
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description='bare rclpy ping-pong: the echo, or the 1 kHz pacer')
    parser.add_argument('role', choices=('echo', 'pacer'))
    parser.add_argument('--rate', type=float, default=1000.0, help='pacer: timer rate (Hz)')
    parser.add_argument('--seconds', type=float, default=10.0, help='pacer: measured time (s)')
    parser.add_argument('--warmup', type=float, default=1.0, help='pacer: time before it (s)')
    parser.add_argument('--executor', choices=EXECUTORS, default='single',
                        help='echo: the executor it spins')
    parser.add_argument('--subscribers', type=int, default=1,
                        help='pacer: wait for this many subscribers of the pings')
    options = parser.parse_args()
    if options.role == 'echo':
        sys.exit(_echo_main(options.executor))
    sys.exit(_pacer_main(options.rate, options.seconds, options.warmup, options.subscribers))
