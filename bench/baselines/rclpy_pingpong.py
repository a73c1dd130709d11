"""Baseline of figure 3: a bare rclpy ping-pong, the raw round-trip limit of the middleware here.

A pinger publishes a ``sensor_msgs/JointState`` shaped like the plant's state (hub and link
positions and velocities, stamped) and waits; an echo node answers each one with a
``sensor_msgs/JointState`` shaped like the controller's voltage command (the same stamp, one
effort); the pinger sends the next on receipt. Reliable, keep-last QoS of depth 1000 like the data
topics. Each side spins either rclpy's ``SingleThreadedExecutor`` (``--executor single``) or its
C++ ``rclpy.experimental.EventsExecutor`` (``events``), both in a ``spin_once`` loop: the figures
measure both and take the faster as the middleware's limit. Nothing of flm_ros is used.

    python -m bench.baselines.rclpy_pingpong echo --executor events   # the second process
    python -m bench.baselines.rclpy_pingpong tap --executor events    # a raw third reader
    python -m bench.baselines.rclpy_pingpong pacer --rate 1000 --seconds 10

:func:`measure_round_trips` runs either variant and returns round trips per second per window;
:class:`PingPongSession` keeps one open so a figure can interleave its windows with its own, and
counts the CPU seconds of its processes over each window (:attr:`PingPongSession.last_cpu`): the
per-sample budget's baseline is the CPU of one round trip. With ``tap=True`` a third process
subscribes to both topics with ``raw=True`` subscriptions (the serialized bytes handed to a
callback that keeps their length, on the same executor): the bare cost of one more reader of
every message, what a recorder adds at the least.

The ``pacer`` is figure 4's baseline, the plain real-time loop a user would write: a 1 kHz
wall-clock timer (steady clock) publishes ping ``k`` stamped ``k`` ms and, at the next tick,
counts whether the echo's answer to ``k`` arrived in time (on time), only the answer to ``k - 1``
(late) or neither (missing): the plant's realtime counters for its commands. It prints one JSON
line with the counts over ``--seconds`` after ``--warmup``.
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench.procs import cpu_seconds

PING, PONG = 'bench/ping', 'bench/pong'
ROOT = Path(__file__).resolve().parents[2]
EXECUTORS = ('single', 'events')


def topics(executor: str, tag: str = '') -> tuple[str, str]:
    """Ping and pong topics of a session on ``executor`` (and ``tag``): sessions on both
    executors, tapped or not, run side by side in one domain, and an echo must answer its own
    pinger only."""
    if executor == 'single' and not tag:
        return PING, PONG
    suffix = '' if executor == 'single' else f'_{executor}'
    return f'{PING}{suffix}{tag}', f'{PONG}{suffix}{tag}'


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


def _make_echo(context, executor: str = 'single', tag: str = ''):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Echo(Node):
        def __init__(self):
            super().__init__(f'bench_echo_{executor}{tag}', context=context)
            ping, pong = topics(executor, tag)
            self.pub = self.create_publisher(JointState, pong, _qos())
            self.create_subscription(JointState, ping, self.on_ping, _qos())

        def on_ping(self, msg):
            out = JointState()
            out.header.stamp = msg.header.stamp
            out.name = ['hub_motor']
            out.effort = [0.5 * msg.position[0]]
            self.pub.publish(out)

    return Echo()


def _make_pinger(context, executor: str = 'single', tag: str = ''):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Pinger(Node):
        def __init__(self):
            super().__init__(f'bench_pinger_{executor}{tag}', context=context)
            ping, pong = topics(executor, tag)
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


def _wait_matched(executor, pinger, timeout: float = 30.0, readers: int = 1, tap=None) -> None:
    """Until the pinger's publisher has ``readers`` readers, it sees the echo's publisher and the
    ``tap`` process (if any) has said it reads both topics."""
    deadline = time.perf_counter() + timeout
    tapped = tap is None
    while time.perf_counter() < deadline:
        if not tapped and select.select([tap.stdout], [], [], 0)[0]:
            line = tap.stdout.readline()
            if not line:
                raise RuntimeError(f'the tap ended: {tap.stderr.read()[-2000:]}')
            tapped = True
        if (tapped and pinger.pub.get_subscription_count() >= readers
                and pinger.sub.get_publisher_count() >= 1):
            return
        executor.spin_once(timeout_sec=0.05)
    raise TimeoutError(f'the echo node (and tap) did not appear within {timeout:g} s')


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
    executor : {'single', 'events'}
        The executor every process of the session spins.
    tap : bool
        Start a third process reading both topics raw (two-process sessions only).
    """

    def __init__(self, two_process: bool, env: dict, warmup: float = 1.0,
                 executor: str = 'single', tap: bool = False) -> None:
        os.environ.update(env)
        import rclpy

        if tap and not two_process:
            raise ValueError('a tapped ping-pong runs its echo in a second process (two_process)')
        self._rclpy = rclpy
        tag = '_tapped' if tap else ''
        self.echo_proc = self.tap_proc = None
        #: CPU seconds of each process over the last window: pinger (this process), echo, tap.
        self.last_cpu: dict[str, float] = {}
        self.last_round_trips = 0
        command = [sys.executable, '-m', 'bench.baselines.rclpy_pingpong']
        options = ['--executor', executor, '--tag', tag]
        if two_process:
            self.echo_proc = subprocess.Popen(
                [*command, 'echo', *options], cwd=ROOT, env=env, start_new_session=True,
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        if tap:
            self.tap_proc = subprocess.Popen(
                [*command, 'tap', *options], cwd=ROOT, env=env, start_new_session=True,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = make_executor(executor, self.context)
        self.nodes = []
        try:
            self.pinger = _make_pinger(self.context, executor, tag)
            self.nodes.append(self.pinger)
            if not two_process:
                self.nodes.append(_make_echo(self.context, executor))
            for node in self.nodes:
                self.executor.add_node(node)
            _wait_matched(self.executor, self.pinger, readers=2 if tap else 1, tap=self.tap_proc)
            self.pinger.send()
            _spin_rounds(self.executor, self.pinger, warmup)
        except BaseException:
            self.close()
            raise

    def _cpu(self) -> dict[str, float | None]:
        cpu = {'pinger': time.process_time()}
        for name, proc in (('echo', self.echo_proc), ('tap', self.tap_proc)):
            if proc is not None:
                cpu[name] = cpu_seconds(proc.pid)
        return cpu

    def window(self, seconds: float) -> float:
        """Round trips per second over ``seconds``; the CPU each process spent on them is left
        in :attr:`last_cpu` (the pinger's is this whole process's, its other nodes idle)."""
        # A pong that arrived between windows waits in the queue and restarts the exchange.
        before, count = self._cpu(), self.pinger.count
        rate = _spin_rounds(self.executor, self.pinger, seconds)
        after = self._cpu()
        self.last_round_trips = self.pinger.count - count
        self.last_cpu = {k: after[k] - before[k] for k in before
                         if before[k] is not None and after[k] is not None}
        return rate

    def cpu_us_per_round_trip(self) -> dict[str, float]:
        """CPU microseconds per round trip of each process over the last window."""
        trips = max(self.last_round_trips, 1)
        return {k: 1e6 * v / trips for k, v in self.last_cpu.items()}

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
        for proc in (self.echo_proc, self.tap_proc):
            if proc is not None:
                _stop(proc)
        self.echo_proc = self.tap_proc = None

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
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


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


def _make_tap(context, executor: str, tag: str):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    class Tap(Node):
        def __init__(self):
            super().__init__(f'bench_tap_{executor}{tag}', context=context)
            self.bytes = 0
            self.subs = [self.create_subscription(JointState, topic, self.on_message, _qos(),
                                                  raw=True)
                         for topic in topics(executor, tag)]

        def on_message(self, data):
            self.bytes += len(data)

    return Tap()


def _serve_main(role: str, executor_kind: str, tag: str) -> int:
    """The echo, or the tap (which prints one line once it reads both topics)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    # Our own handlers and a spin_once loop: the EventsExecutor's spin() does not stop on SIGINT.
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, frame: stop.append(signum))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = (_make_echo if role == 'echo' else _make_tap)(None, executor_kind, tag)
    executor = make_executor(executor_kind)
    executor.add_node(node)
    waiting = role == 'tap'
    try:
        while not stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            if waiting and all(sub.get_publisher_count() >= 1 for sub in node.subs):
                print('reading both topics', flush=True)
                waiting = False
    finally:
        executor.shutdown(timeout_sec=0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    parser = argparse.ArgumentParser(description='bare rclpy ping-pong: the echo, or the 1 kHz pacer')
    parser.add_argument('role', choices=('echo', 'tap', 'pacer'))
    parser.add_argument('--rate', type=float, default=1000.0, help='pacer: timer rate (Hz)')
    parser.add_argument('--seconds', type=float, default=10.0, help='pacer: measured time (s)')
    parser.add_argument('--warmup', type=float, default=1.0, help='pacer: time before it (s)')
    parser.add_argument('--executor', choices=EXECUTORS, default='single',
                        help='echo, tap: the executor it spins')
    parser.add_argument('--tag', default='', help='echo, tap: the session\'s topic suffix')
    parser.add_argument('--subscribers', type=int, default=1,
                        help='pacer: wait for this many subscribers of the pings')
    options = parser.parse_args()
    if options.role in ('echo', 'tap'):
        sys.exit(_serve_main(options.role, options.executor, options.tag))
    sys.exit(_pacer_main(options.rate, options.seconds, options.warmup, options.subscribers))
