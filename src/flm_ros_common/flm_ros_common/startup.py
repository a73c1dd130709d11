"""Start-up every flm executable shares: the ROS environment, ``rclpy.init``, the stop signals.

A wrong ``ROS_DOMAIN_ID`` or a ``--params-file`` that does not exist surfaces in rcl as an
``RCLError`` with a C stack in it (or, for some domain ids, only when the first node is built).
:func:`init_ros` checks what it can before ``rclpy.init`` and turns what rcl refuses into one
:class:`~flm_core.errors.FlmUsageError` line, which every ``main`` prints with exit code 2.

:func:`stop_signals` is how every executable stops: SIGINT and SIGTERM only ask the spin loop to
end, instead of rclpy's handlers shutting the context down wherever the interpreter is;
:func:`leave_process` how a node's process ends once its context is shut down.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from typing import NoReturn

import rclpy
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from flm_core.errors import FlmUsageError
from flm_ros_common.ament_prefix import use_installed_prefix
from flm_ros_common.transport import use_loopback_udp

__all__ = ['MAX_DOMAIN_ID', 'check_domain_id', 'check_params_files', 'init_ros', 'leave_process',
           'stop_signals']

#: Largest ROS_DOMAIN_ID the DDS port mapping allows (Fast DDS: 232 with the default ports).
MAX_DOMAIN_ID = 232


def check_domain_id(environ: Mapping[str, str] | None = None) -> int | None:
    """The ROS_DOMAIN_ID of ``environ`` (default ``os.environ``); ``None`` if unset or empty.

    Raises
    ------
    FlmUsageError
        If it is not an integer in ``[0, MAX_DOMAIN_ID]``.
    """
    text = (os.environ if environ is None else environ).get('ROS_DOMAIN_ID', '')
    if not text.strip():
        return None
    stripped = text.strip()
    if not stripped.isdigit() or int(stripped) > MAX_DOMAIN_ID:
        raise FlmUsageError(f'ROS_DOMAIN_ID={text!r} must be an integer in [0, {MAX_DOMAIN_ID}] '
                            '(or unset for 0)')
    return int(stripped)


def check_params_files(args: Sequence[str] | None) -> None:
    """Refuse a ``--params-file PATH`` of ``args`` that is not a readable file.

    Raises
    ------
    FlmUsageError
        Naming the missing or unreadable file.
    """
    words = list(args or [])
    for index, word in enumerate(words):
        if word == '--params-file':
            if index + 1 >= len(words):
                raise FlmUsageError('--params-file needs a PATH')
            path = words[index + 1]
            if not os.path.isfile(path):
                raise FlmUsageError(f'--params-file {path!r}: no such file')
            if not os.access(path, os.R_OK):
                raise FlmUsageError(f'--params-file {path!r}: not readable')


def init_ros(args: Sequence[str] | None = None, **kwargs) -> None:
    """``rclpy.init(args=args, **kwargs)`` after :func:`check_domain_id`,
    :func:`check_params_files`, :func:`~flm_ros_common.ament_prefix.use_installed_prefix` (the
    ament index of the prefix these packages are installed in, whether ``AMENT_PREFIX_PATH`` is
    set or not) and :func:`~flm_ros_common.transport.use_loopback_udp` (UDP on the loopback
    instead of Fast DDS shared memory); whatever rcl still refuses becomes one line.

    Raises
    ------
    FlmUsageError
        For a bad ROS_DOMAIN_ID, a missing params file, a bad FLM_FASTDDS_TRANSPORT, or ROS
        arguments rcl cannot parse.
    """
    check_domain_id()
    use_installed_prefix()
    use_loopback_udp()
    ros_args = list(args) if args is not None else None
    if ros_args is None:
        ros_args = sys.argv
    check_params_files(_ros_part(ros_args))
    try:
        rclpy.init(args=args, **kwargs)
    except _rclpy.RCLError as error:
        rclpy.try_shutdown()
        first = str(error).strip().splitlines()[0] if str(error).strip() else 'rclpy.init failed'
        raise FlmUsageError(f'cannot start ROS: {first.split(", at ")[0]}') from None


def _ros_part(args: Sequence[str]) -> list[str]:
    """The words between ``--ros-args`` and the next ``--`` (where rcl looks for its flags)."""
    out, inside = [], False
    for word in args:
        if word == '--ros-args':
            inside = True
        elif word == '--' and inside:
            inside = False
        elif inside:
            out.append(word)
    return out


@contextlib.contextmanager
def stop_signals() -> Iterator[list[int]]:
    """SIGINT and SIGTERM ask to stop: the list yielded gets each signal's number.

    Use with ``init_ros(..., signal_handler_options=SignalHandlerOptions.NO)`` and a spin loop
    with bounded waits that ends once the list is not empty. With rclpy's own handlers a signal
    that lands while a node is built, or while the executor builds its wait set, shuts the
    context down under it and surfaces as a traceback; here it only asks the loop to stop.

    A list, not a ``threading.Event``: ``Event.set`` takes a lock, and a second signal landing
    inside the first handler's ``set()`` deadlocked the recorder for good. On leaving, the
    previous handlers come back, except that once a stop was asked for, further SIGINT/SIGTERM
    are ignored to the end: Python resets its handlers to the default when it finalizes, and a
    repeated Ctrl-C would then kill a process whose work is done (exit -2 after a complete bag).
    Outside the main thread (signals go to the main thread only) it installs nothing.
    """
    stop: list[int] = []

    def request_stop(signum, frame) -> None:
        stop.append(signum)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, signal.SIG_IGN if stop else handler)


def leave_process(code: int = 0) -> NoReturn:
    """End this process now, its ROS context shut down (``rclpy.try_shutdown``) and its files closed.

    What is left of a node's exit after that costs about 0.2 s here (2026-12-24) and serves
    nobody: Python's finalization, then Fast DDS's ``DomainParticipantFactory`` destructor, which
    sleeps 100 ms (``strace -k``). The participant has left by then: a peer saw the node's
    publisher gone from the graph at once either way. A rig stops in two rounds (the recorder
    last), so every ``flm run`` and each case of ``flm table --ros`` waited 0.4 s for it. Python's
    streams and C's stdio are flushed first. Only for a node's console script (its ``main`` with
    ``args`` None), never for code called in-process.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)
    os._exit(code)
