"""Shared helpers for the flm_ros test suite: ROS domains, private contexts, spinning, processes.

Everything here is plain Python; rclpy is imported lazily, so layer-1 tests (no ROS) can import this
module on a machine without the ROS wheels.

* :func:`acquire_domain` leases a ROS_DOMAIN_ID that no other pytest session or ``flm run`` on this
  machine holds (an exclusive ``fcntl.flock`` on ``/tmp/flm-ros-domains/<id>.lock``; ids 100-109 are
  kept free for manual experiments): the scheme of :mod:`flm_bringup.domains`, re-exported here.
* :func:`leased_environs` gives several processes a domain each, for a test that runs them at once.
* :func:`private_context` initialises a private ``rclpy.context.Context`` on a domain and always shuts
  it down; :class:`RosTestContext` adds node and executor bookkeeping on top.
* :func:`spin_until` / :func:`spin_for` spin an executor or node against a deadline.
* :class:`ProcessLauncher` starts console scripts from the venv's bin directory in their own process
  group, logs their output to files, and guarantees at :meth:`ProcessLauncher.close` that no process it
  started (nor any of their descendants) is left running.
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from flm_bringup.domains import (
    DOMAIN_IDS,
    DOMAIN_LOCK_DIR,
    RESERVED_DOMAIN_IDS,
    DomainLease,
    acquire_domain,
)
from flm_bringup.processes import (
    GroupProcess,
    OutputWaitError,
    command_line,
    find_processes_with_env,
    process_argv,
    stop_processes,
)
from flm_ros_common.transport import loopback_udp_scope

__all__ = [
    'DOMAIN_IDS',
    'DOMAIN_LOCK_DIR',
    'DiagnosticsWatch',
    'DomainLease',
    'ManagedProcess',
    'ProcessExitedError',
    'ProcessLauncher',
    'RESERVED_DOMAIN_IDS',
    'RosEnv',
    'RigReadiness',
    'RosTestContext',
    'SpinTimeoutError',
    'shared_memory_ports',
    'udp_addresses',
    'acquire_domain',
    'ament_prefix_path',
    'find_processes_with_env',
    'isolation_environ',
    'leased_environs',
    'private_context',
    'process_argv',
    'ros_param_args',
    'run_script',
    'skip_or_fail',
    'spin_for',
    'spin_until',
    'venv_bin',
    'venv_executable',
]

#: Environment marker put on every process the launcher starts; children inherit it, so a sweep of
#: /proc finds grandchildren that left the process group too.
PROCESS_TOKEN_VAR = 'FLM_TEST_PROCESS_TOKEN'

#: Environment that isolates DDS traffic to this machine and fixes the middleware.
ROS_ISOLATION = {
    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
    'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp',
}
#: Variables that would override the isolation above (ROS_LOCALHOST_ONLY is deprecated in Jazzy and
#: warns; static peers would widen discovery).
ROS_UNSET = ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS', 'FASTRTPS_DEFAULT_PROFILES_FILE')


# --------------------------------------------------------------------------------------------------
# Environment
# --------------------------------------------------------------------------------------------------

class RosEnv(dict):
    """A complete environment for a subprocess on one ROS domain (a ``dict``, usable as ``env=``)."""

    @property
    def domain_id(self) -> int:
        """The ROS_DOMAIN_ID of this environment."""
        return int(self['ROS_DOMAIN_ID'])


def skip_or_fail(reason: str) -> None:
    """Skip the test, or fail it when the run promised the complete venv.

    ``make test`` sets ``FLM_TEST_REQUIRE_ROS=1``: there, a missing rclpy or a missing install of our
    packages is a broken venv, not a reason to skip.
    """
    import pytest

    if os.environ.get('FLM_TEST_REQUIRE_ROS') == '1':
        pytest.fail(f'{reason} (FLM_TEST_REQUIRE_ROS=1: the venv is incomplete; re-run `make test`)',
                    pytrace=False)
    pytest.skip(reason)


def shared_memory_ports(pid: int) -> set[str]:
    """The Fast DDS shared-memory port segments process *pid* has mapped."""
    maps = Path(f'/proc/{pid}/maps').read_text()
    return {line.split()[-1] for line in maps.splitlines()
            if '/dev/shm/fastrtps_port' in line}


def udp_addresses(pid: int) -> set[str]:
    """The local IPv4 addresses of the UDP sockets process *pid* holds."""
    inodes = set()
    for fd in Path(f'/proc/{pid}/fd').iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith('socket:['):
            inodes.add(target[len('socket:['):-1])
    addresses = set()
    for line in Path(f'/proc/{pid}/net/udp').read_text().splitlines()[1:]:
        fields = line.split()
        if fields[9] in inodes:
            address = fields[1].split(':')[0]
            addresses.add(socket.inet_ntoa(struct.pack('<I', int(address, 16))))
    return addresses


def venv_bin() -> Path:
    """The directory holding this interpreter's console scripts (the venv's ``bin``, unresolved)."""
    return Path(sys.executable).parent


def venv_executable(name: str) -> Path:
    """Path of console script *name* next to ``sys.executable``.

    Raises
    ------
    FileNotFoundError
        If the script is not installed (the package is not installed into this venv).
    """
    path = venv_bin() / name
    if not path.exists():
        raise FileNotFoundError(f'{name!r} is not installed in {venv_bin()} (run `make test` to install)')
    return path


def ament_prefix_path(existing: str | None = None, prefix: str = sys.prefix) -> str:
    """``AMENT_PREFIX_PATH`` with *prefix* first (the ROS wheels keep their ament index there)."""
    parts = [p for p in (existing or '').split(os.pathsep) if p and p != prefix]
    return os.pathsep.join([prefix, *parts])


def isolation_environ(base: Mapping[str, str], domain_id: int | None = None,
                      ros_home: str | os.PathLike[str] | None = None) -> dict[str, str]:
    """A copy of *base* with the suite's ROS isolation applied.

    Parameters
    ----------
    base : mapping
        Environment to start from (usually ``os.environ``).
    domain_id : int, optional
        ROS_DOMAIN_ID to set.
    ros_home : path, optional
        ROS_HOME to set (logs go to ``ROS_HOME/log``).

    Returns
    -------
    dict
        The new environment.
    """
    env = dict(base)
    env.update(ROS_ISOLATION)
    for name in ROS_UNSET:
        env.pop(name, None)
    env['AMENT_PREFIX_PATH'] = ament_prefix_path(env.get('AMENT_PREFIX_PATH'))
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    if ros_home is not None:
        env['ROS_HOME'] = os.fspath(ros_home)
    return env


def leased_environs(stack: contextlib.ExitStack, count: int) -> list[RosEnv]:
    """``count`` subprocess environments (:func:`isolation_environ` of ``os.environ``), each on a
    ROS domain of its own, leased until ``stack`` closes: for processes a test runs at once that
    must not hear each other.
    """
    return [RosEnv(isolation_environ(os.environ, stack.enter_context(acquire_domain()).domain_id))
            for _ in range(count)]


def ros_param_args(params: Mapping[str, Any] | None = None, *, node_name: str | None = None,
                   params_file: str | os.PathLike[str] | None = None,
                   remaps: Mapping[str, str] | None = None) -> list[str]:
    """Build a ``--ros-args`` argument list.

    Floats are always written with a decimal point or exponent (``5.0``, not ``5``), since a double
    parameter refuses an integer value; booleans are written ``true``/``false``.

    Parameters
    ----------
    params : mapping, optional
        Parameter name -> value (bool, int, float, str or a list of those).
    node_name : str, optional
        ``-r __node:=<name>``.
    params_file : path, optional
        ``--params-file <path>``.
    remaps : mapping, optional
        ``from -> to`` remappings.

    Returns
    -------
    list of str
        ``['--ros-args', ...]``, or ``[]`` when nothing is given.
    """
    args: list[str] = []
    if node_name:
        args += ['-r', f'__node:={node_name}']
    for src, dst in (remaps or {}).items():
        args += ['-r', f'{src}:={dst}']
    if params_file is not None:
        args += ['--params-file', os.fspath(params_file)]
    for name, value in (params or {}).items():
        args += ['-p', f'{name}:={_format_param(value)}']
    return ['--ros-args', *args] if args else []


def _format_param(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f'parameter value {value!r} is not finite')
        text = repr(value)
        return text if any(c in text for c in '.eE') else text + '.0'
    if isinstance(value, int):
        return str(value)
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_format_param(v) for v in value) + ']'
    return str(value)


# --------------------------------------------------------------------------------------------------
# In-process rclpy
# --------------------------------------------------------------------------------------------------

@contextlib.contextmanager
def private_context(domain_id: int, args: Sequence[str] | None = None) -> Iterator[Any]:
    """Initialise a private ``rclpy.context.Context`` on *domain_id*; shut it down on exit.

    No signal handlers are installed, so Ctrl-C still reaches pytest. The context gets the
    transport and discovery profile the nodes give themselves
    (:func:`flm_ros_common.transport.use_loopback_udp`), so a probe is discovered as fast as a node.

    Parameters
    ----------
    domain_id : int
        ROS_DOMAIN_ID for the context.
    args : sequence of str, optional
        ROS arguments for ``rclpy.init``.

    Yields
    ------
    rclpy.context.Context
        The initialised context.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    with loopback_udp_scope():
        rclpy.init(args=list(args) if args is not None else None, context=context,
                   domain_id=int(domain_id), signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        context.try_shutdown()


class ProcessExitedError(AssertionError):
    """A process the test depends on (:meth:`RosTestContext.depend_on`) exited during a wait."""


class SpinTimeoutError(AssertionError):
    """:func:`spin_until` reached its deadline before the predicate became true."""


_SPIN_SLICE = 0.05  # s: how long one spin_once may block before the predicate is checked again


@contextlib.contextmanager
def _as_executor(executor_or_node: Any) -> Iterator[Any]:
    """Yield an executor: the given one, or a temporary one on the node's (nodes') context."""
    if hasattr(executor_or_node, 'spin_once') and hasattr(executor_or_node, 'add_node'):
        yield executor_or_node
        return
    from rclpy.executors import SingleThreadedExecutor

    nodes = list(executor_or_node) if isinstance(executor_or_node, (list, tuple)) else [executor_or_node]
    executor = SingleThreadedExecutor(context=nodes[0].context)
    for node in nodes:
        executor.add_node(node)
    try:
        yield executor
    finally:
        for node in nodes:
            executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)


def spin_until(executor_or_node: Any, predicate: Callable[[], Any], timeout: float,
               message: str | Callable[[], str] = '') -> Any:
    """Spin until ``predicate()`` is truthy or *timeout* seconds of wall time pass.

    Parameters
    ----------
    executor_or_node : rclpy.executors.Executor or rclpy.node.Node or list of Node
        What to spin. Nodes get a temporary executor on their own (private) context, never the
        global executor, which belongs to the default context.
    predicate : callable
        Checked before every ``spin_once``; its first truthy value is returned.
    timeout : float
        Deadline in seconds (wall clock).
    message : str or callable, optional
        Added to the :class:`SpinTimeoutError` message (a callable is evaluated only on timeout).

    Returns
    -------
    object
        The truthy value of ``predicate()``.

    Raises
    ------
    SpinTimeoutError
        If the deadline passes first.
    """
    deadline = time.monotonic() + timeout
    with _as_executor(executor_or_node) as executor:
        while True:
            value = predicate()
            if value:
                return value
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            executor.spin_once(timeout_sec=min(_SPIN_SLICE, remaining))
    detail = message() if callable(message) else message
    name = getattr(predicate, '__name__', 'predicate')
    raise SpinTimeoutError(f'{name} still false after {timeout:g} s' + (f': {detail}' if detail else ''))


def spin_for(executor_or_node: Any, duration: float) -> None:
    """Spin for *duration* seconds of wall time (for checking that something does NOT happen)."""
    deadline = time.monotonic() + duration
    with _as_executor(executor_or_node) as executor:
        while (remaining := deadline - time.monotonic()) > 0:
            executor.spin_once(timeout_sec=min(_SPIN_SLICE, remaining))


class RosTestContext:
    """A private context plus an executor, with the nodes created in it destroyed at :meth:`close`.

    Parameters
    ----------
    context : rclpy.context.Context
        An initialised context.
    env : RosEnv
        The environment of the domain (for subprocesses that must join this graph).
    """

    def __init__(self, context: Any, env: RosEnv) -> None:
        from rclpy.executors import SingleThreadedExecutor

        self.context = context
        self.env = env
        self.domain_id = env.domain_id
        self.executor = SingleThreadedExecutor(context=context)
        self._nodes: list[Any] = []
        self._depends: list[ManagedProcess] = []

    def node(self, name: str, **kwargs: Any) -> Any:
        """Create an ``rclpy.node.Node`` in this context, added to :attr:`executor`."""
        from rclpy.node import Node

        return self.add(Node(name, context=self.context, **kwargs))

    def add(self, node: Any) -> Any:
        """Track *node* (built by the test, e.g. a real flm node class) and add it to the executor."""
        if node.context is not self.context:
            raise ValueError(f'node {node.get_name()!r} belongs to another context; pass context=ros.context')
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def depend_on(self, processes: Sequence[ManagedProcess]) -> None:
        """Make every later wait of this context stop at once, with its output, when one of
        *processes* exits without the test having signalled it (:meth:`check_processes`): a wait
        on a rig whose node has died cannot succeed, and would only wait out its timeout.
        """
        self._depends += [process for process in processes if process not in self._depends]

    def check_processes(self) -> None:
        """Raise :class:`ProcessExitedError` if a process of :meth:`depend_on` exited unbidden."""
        for process in self._depends:
            if not process.signalled and not process.running:
                raise ProcessExitedError(f'{process.name} exited (status {process.returncode}) while '
                                         f'the test waited on it:\n{process.describe()}')

    def spin_until(self, predicate: Callable[[], Any], timeout: float,
                   message: str | Callable[[], str] = '') -> Any:
        """:func:`spin_until` on :attr:`executor`, stopped by :meth:`check_processes`."""
        def guarded():
            self.check_processes()
            return predicate()

        guarded.__name__ = getattr(predicate, '__name__', 'predicate')
        return spin_until(self.executor, guarded, timeout, message)

    def spin_for(self, duration: float) -> None:
        """:func:`spin_for` on :attr:`executor`, then :meth:`check_processes`."""
        spin_for(self.executor, duration)
        self.check_processes()

    def close(self) -> None:
        """Destroy the tracked nodes (newest first) and the executor."""
        while self._nodes:
            node = self._nodes.pop()
            with contextlib.suppress(Exception):
                self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=1.0)


# --------------------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------------------



def matched_all(node: Any, values: Mapping[str, Any]) -> bool:
    """Whether one node's /diagnostics ``values`` say each per-sample publisher it counts has
    matched, on its own side, every subscription ``node``'s graph shows on that topic, and each
    per-sample subscription it counts every publisher the graph shows on that topic.

    For a node that (re)joins a running rig (a restarted plant, a new controller), which the rig
    start (:class:`RigReadiness`) does not cover: a subscription drops what a publisher it has
    not matched sends (flm_ros_common.executor.EndpointMatches).
    """
    from flm_ros_common.interface import matched_key, matched_publishers_key

    def counts(prefix):
        return {key[len(prefix):]: int(value) for key, value in values.items()
                if key.startswith(prefix + '/')}

    sending = counts(matched_key(''))
    hearing = counts(matched_publishers_key(''))
    return (bool(sending or hearing)
            and all(count >= node.count_subscribers(topic) for topic, count in sending.items())
            and all(count >= node.count_publishers(topic) for topic, count in hearing.items()))


class RigReadiness:
    """The launcher's readiness rule seen from a node of the test's context, and the resume of a
    rig started paused (``start_paused:=true``) once it holds: how every system test starts a rig.

    :func:`flm_bringup.monitor.rig_start_problems` (the rule ``flm run`` and ``rig_starter``
    resume on, asked as their :class:`~flm_bringup.monitor.GraphMonitor` asks it: the pause
    service once this node's own client sees it) on this node's graph, the recorder's latched
    status and the nodes' /diagnostics reports;
    the test's own subscriptions on the rig's topics count among the subscribers each node must
    have matched, and they must themselves have matched every publisher (a reader drops what a
    writer it has not matched yet sends).

    Parameters
    ----------
    ros : RosTestContext or None
        The test's context (its waits stop when a rig process dies: :meth:`RosTestContext.depend_on`);
        None where only :meth:`problems` is asked (a probe script with its own loop).
    node : rclpy.node.Node
        A node of that context (graph queries, the recorder's status, the pause client).
    reports : mapping
        The newest /diagnostics values per status name, kept up to date by the caller.
    listeners : mapping, optional
        ``{label: subscription}`` of the test's own readers on the rig's topics.
    """

    def __init__(self, ros: RosTestContext, node: Any, reports: Mapping[str, Mapping[str, Any]],
                 listeners: Mapping[str, Any] | None = None) -> None:
        self.ros = ros
        self.node = node
        self.reports = reports
        self.listeners = dict(listeners or {})
        self.recorder_status = None
        self._status_subscription = None
        self._pause = None

    def _follow_recorder(self) -> None:
        """Subscribe to the recorder's latched status as the launcher's monitor does (first use:
        a test without a recorder adds no reader to its graph)."""
        from diagnostic_msgs.msg import DiagnosticStatus

        from flm_bringup import system
        from flm_ros_common.qos import qos_profile
        from flm_tools.recorder_status import RecorderStatus

        def on_status(msg):
            self.recorder_status = RecorderStatus.from_values((kv.key, kv.value) for kv in msg.values)

        self._status_subscription = self.node.create_subscription(
            DiagnosticStatus, system.STATUS_TOPIC, on_status, qos_profile('latched'))

    def _pause_client(self) -> Any:
        """The node's :class:`flm_bringup.monitor.PlantPause` (made on first use)."""
        from flm_bringup.monitor import PlantPause

        if self._pause is None:
            self._pause = PlantPause(self.node)
        return self._pause

    def problems(self, rig: Sequence[Any]) -> list[str]:
        """What the rig's resume still waits for (empty: resume it).

        Parameters
        ----------
        rig : tuple of flm_bringup.system.RigNode
            :func:`flm_bringup.system.rig`.
        """
        from flm_bringup.monitor import rig_start_problems

        if self._status_subscription is None and any(node.role == 'recorder' for node in rig):
            self._follow_recorder()
        problems = rig_start_problems(tuple(rig), self.node, self.recorder_status, self.reports,
                                      self._pause_client())
        for label, subscription in self.listeners.items():
            publishers = self.node.count_publishers(subscription.topic_name)
            if subscription.get_publisher_count() < max(publishers, 1):
                problems.append(f'the test hearing {subscription.topic_name} ({label}) from all '
                                f'{max(publishers, 1)} publishers ({subscription.get_publisher_count()} '
                                'matched)')
        return problems

    def start(self, rig: Sequence[Any], processes: Sequence[ManagedProcess], timeout: float = 120.0,
              resume: bool = True) -> None:
        """Wait until :meth:`problems` is empty, then resume the plant (``flm/pause``).

        From here on every wait of the context fails at once, with its output, if one of
        *processes* (the rig's) exits unbidden.

        Parameters
        ----------
        rig : tuple of flm_bringup.system.RigNode
            The rig, its plant started with ``start_paused:=true``.
        processes : sequence of ManagedProcess
            The rig's processes.
        timeout : float
            Seconds of wall time for the rig to come up.
        resume : bool
            Resume the plant (False: leave it paused, ready).

        Raises
        ------
        ProcessExitedError
            One of *processes* exited first.
        SpinTimeoutError
            The rig did not come up in time; the message names what is missing.
        """
        def rig_ready():
            return not self.problems(rig)

        self.ros.depend_on(processes)
        self.ros.spin_until(rig_ready, timeout, lambda: 'the rig did not come up: still waiting for '
                                                        + ', '.join(self.problems(rig)))
        if resume:
            self.set_paused(False)

    def set_paused(self, paused: bool, timeout: float = 30.0) -> None:
        """Pause or resume the plant through ``flm/pause`` (asserts it accepted)."""
        pause = self._pause_client()
        assert pause.client.wait_for_service(timeout_sec=timeout), 'no flm/pause service'
        future = pause.request(paused)
        self.ros.spin_until(future.done, timeout, 'flm/pause did not answer')
        pause.check(future, paused)


class DiagnosticsWatch:
    """The newest /diagnostics values per status name, on a node of the test's context, and the
    rig start on them (:class:`RigReadiness`).

    Parameters
    ----------
    ros : RosTestContext
        The test's context.
    name : str
        The watch node's name.
    listeners : mapping, optional
        As :class:`RigReadiness`.
    """

    def __init__(self, ros: RosTestContext, name: str = 'diagnostics_watch',
                 listeners: Mapping[str, Any] | None = None) -> None:
        from diagnostic_msgs.msg import DiagnosticArray

        self.ros = ros
        self.node = ros.node(name)
        self.reports: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 100)
        self.readiness = RigReadiness(ros, self.node, self.reports, listeners)

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            self.reports[status.name] = {kv.key: kv.value for kv in status.values}

    def start_rig(self, rig: Sequence[Any], processes: Sequence[ManagedProcess],
                  timeout: float = 120.0) -> None:
        """:meth:`RigReadiness.start`."""
        self.readiness.start(rig, processes, timeout)


def _tail(path: Path, limit: int) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return ''
    text = data[-limit:].decode(errors='replace')
    return ('...' + text) if len(data) > limit else text


class ManagedProcess(GroupProcess):
    """One started console script: :class:`flm_bringup.processes.GroupProcess` (its Popen, log
    files, stop of its group) with the test's view: whether the test signalled it, which signals
    its stop needed (:attr:`stop_log`), the leftovers of its group (:attr:`orphans`), and reports
    for a failing test.

    Built by :meth:`ProcessLauncher.start`; not meant to be constructed directly.
    """

    #: Seconds the leftovers of a group get after their leader exited before they count as orphans.
    ORPHAN_GRACE = 2.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        #: Whether the test has signalled it (:meth:`send_signal`, :meth:`stop`): its exit is then
        #: the test's doing, not a failure a wait on the rig should stop at.
        self.signalled = False

    @property
    def stop_log(self) -> list[str]:
        """The signals :meth:`stop` needed (``['SIGINT']``: it stopped on the first)."""
        return self.stop_signals

    def send_signal(self, sig: int) -> None:
        """Send *sig* to the process group (no-op once the process has exited)."""
        self.signalled = True
        super().send_signal(sig)

    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0) -> int:
        """Stop like a person at a terminal would: SIGINT, then SIGTERM, then SIGKILL, each to
        the whole process group (:func:`flm_bringup.processes.stop_processes`); members of the
        group still alive :attr:`ORPHAN_GRACE` s after it are listed in :attr:`orphans` and killed.

        Returns
        -------
        int
            The exit status (negative: killed by that signal).
        """
        stop_processes([self], sigint_timeout, sigterm_timeout, None,
                       orphan_grace=self.ORPHAN_GRACE)
        return self.wait()

    def output(self) -> str:
        """stdout then stderr, for assertion messages."""
        return f'--- stdout\n{self.stdout()}--- stderr\n{self.stderr()}'

    def wait_for_output(self, pattern: str, timeout: float, stream: str = 'both') -> re.Match:
        """:meth:`GroupProcess.wait_for_output`, failing the test with :meth:`describe`.

        Raises
        ------
        AssertionError
            On timeout or if the process exits without printing it.
        """
        try:
            return super().wait_for_output(pattern, timeout, stream)
        except OutputWaitError as error:
            raise AssertionError(f'{error}\n{self.describe()}') from None

    def describe(self, limit: int = 4000) -> str:
        """A report for a failing test: command, state, stop signals and the tail of each stream."""
        state = 'running' if self.running else f'exit status {self.returncode}'
        stops = f', stopped with {" -> ".join(self.stop_log)}' if self.stop_log else ''
        return (f'$ {" ".join(self.argv)}\n[{state}{stops}; pid {self.pid}]\n'
                f'--- stdout ({self.stdout_path})\n{_tail(self.stdout_path, limit)}\n'
                f'--- stderr ({self.stderr_path})\n{_tail(self.stderr_path, limit)}')


class ProcessLauncher:
    """Starts console scripts for one test and guarantees they are all gone at :meth:`close`.

    Parameters
    ----------
    log_dir : Path
        Where ``<name>-<n>.out``/``.err`` go (the test's ``tmp_path``).
    env : mapping, optional
        Default environment for started processes (e.g. the test's :class:`RosEnv`).
    """

    def __init__(self, log_dir: Path, env: Mapping[str, str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.env = dict(env) if env is not None else dict(os.environ)
        self.token = uuid.uuid4().hex
        self.processes: list[ManagedProcess] = []
        self.leftovers: list[str] = []

    def start(self, executable: str | os.PathLike[str], *args: str | os.PathLike[str],
              env: Mapping[str, str] | None = None, extra_env: Mapping[str, str] | None = None,
              name: str | None = None, cwd: str | os.PathLike[str] | None = None) -> ManagedProcess:
        """Start *executable* with *args* in its own process group.

        Parameters
        ----------
        executable : str or path
            A console script name (looked up next to ``sys.executable``) or a path.
        *args : str or path
            Its arguments.
        env : mapping, optional
            Full environment; by default the launcher's.
        extra_env : mapping, optional
            Variables added on top.
        name : str, optional
            Label for log file names and reports; by default the executable's name.
        cwd : path, optional
            Working directory; by default the log directory.

        Returns
        -------
        ManagedProcess
            The running process.
        """
        exe = Path(executable)
        is_path = exe.is_absolute() or os.sep in os.fspath(executable)
        path = exe if is_path else venv_executable(str(executable))
        label = name or exe.name
        index = sum(1 for p in self.processes if p.name == label)
        stem = f'{label}-{index}' if index else label
        child_env = dict(self.env if env is None else env)
        child_env.update(extra_env or {})
        child_env[PROCESS_TOKEN_VAR] = self.token
        child_env.setdefault('PYTHONUNBUFFERED', '1')
        process = ManagedProcess(label, [path, *args], child_env, self.log_dir / f'{stem}.out',
                                 self.log_dir / f'{stem}.err', cwd=cwd or self.log_dir)
        self.processes.append(process)
        return process

    def describe(self) -> str:
        """:meth:`ManagedProcess.describe` of every process, for a failure report."""
        return '\n\n'.join(p.describe() for p in self.processes)

    def close(self) -> list[str]:
        """Stop every process (newest first), then kill any descendant still carrying our token.

        Returns
        -------
        list of str
            Command lines of descendants that were still alive after their parents stopped (a bug
            in whatever started them); they have been killed.
        """
        for process in reversed(self.processes):
            process.stop()
        found = [o for p in self.processes for o in p.orphans] + self._sweep()
        self.leftovers = list(dict.fromkeys(found))
        return self.leftovers

    def _sweep(self) -> list[str]:
        pids = find_processes_with_env(PROCESS_TOKEN_VAR, self.token)
        if not pids:
            return []
        found = [f'{pid}: {command_line(pid)}' for pid in pids]
        for sig in (signal.SIGTERM, signal.SIGKILL):
            for pid in pids:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, sig)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and find_processes_with_env(PROCESS_TOKEN_VAR, self.token):
                time.sleep(0.05)
            pids = find_processes_with_env(PROCESS_TOKEN_VAR, self.token)
            if not pids:
                break
        return found


def run_script(executable: str, *args: str | os.PathLike[str], env: Mapping[str, str] | None = None,
               timeout: float = 60.0, cwd: str | os.PathLike[str] | None = None,
               check: bool = False) -> subprocess.CompletedProcess:
    """Run a console script from the venv to completion and capture its output as text.

    Parameters
    ----------
    executable : str
        Console script name (next to ``sys.executable``) or a path.
    *args : str or path
        Its arguments.
    env : mapping, optional
        Environment; by default ``os.environ``.
    timeout : float
        Seconds before it is killed (raises ``subprocess.TimeoutExpired``).
    cwd : path, optional
        Working directory.
    check : bool
        Raise ``AssertionError`` with the output if the exit status is not 0.

    Returns
    -------
    subprocess.CompletedProcess
        With ``stdout`` and ``stderr`` as ``str``.
    """
    exe = executable if os.sep in executable else os.fspath(venv_executable(executable))
    result = subprocess.run([exe, *(os.fspath(a) for a in args)], stdin=subprocess.DEVNULL,
                            capture_output=True, text=True, timeout=timeout, cwd=cwd,
                            env=dict(env) if env is not None else None)
    if check and result.returncode != 0:
        raise AssertionError(f'{executable} {" ".join(map(str, args))} exited {result.returncode}\n'
                             f'--- stdout\n{result.stdout}--- stderr\n{result.stderr}')
    return result
