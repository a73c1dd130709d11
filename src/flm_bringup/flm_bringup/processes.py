"""The processes of a run: its domain and environment, each node in a process of its own that dies
with the launcher, stopping them (SIGINT, then SIGTERM, then SIGKILL), and the signal handling
around them.

The ROS domain is leased with the lock-file scheme of :mod:`flm_bringup.domains`, which the test
suite (``tests/rosutil.py``) uses too. Whatever kills the launcher, even SIGKILL, its nodes die
with it (``PR_SET_PDEATHSIG``); SIGINT and SIGTERM are held back while a node is forked and listed,
so an interrupt always finds every process started.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

from flm_bringup import domains as _domains
from flm_bringup.domains import DOMAIN_IDS, DomainLease
from flm_bringup.errors import RunError
from flm_ros_common.ament_prefix import use_installed_prefix

__all__ = [
    'DOMAIN_IDS_VAR',
    'domain_ids_from_environ',
    'acquire_domain',
    'run_environ',
    'say',
    'NodeProcess',
    'start_node',
    'stop_processes',
    'terminate_as_interrupt',
    'native_output_to_stderr',
    'patient_interrupts',
]

# --------------------------------------------------------------------------------------------------
# The run's domain and environment
# --------------------------------------------------------------------------------------------------

#: ``FLM_DOMAIN_IDS=180-189`` (or ``180,181``) narrows the ids runs lease, e.g. to a range of
#: one's own on a shared machine.
DOMAIN_IDS_VAR = 'FLM_DOMAIN_IDS'


def domain_ids_from_environ(environ: Mapping[str, str] | None = None) -> tuple[int, ...]:
    """The ids runs may lease: :data:`DOMAIN_IDS`, or those ``FLM_DOMAIN_IDS`` lists.

    Raises
    ------
    RunError
        If ``FLM_DOMAIN_IDS`` does not parse or lists an id outside 1..232.
    """
    text = (os.environ if environ is None else environ).get(DOMAIN_IDS_VAR, '').strip()
    if not text:
        return DOMAIN_IDS
    ids: set[int] = set()
    try:
        for part in text.split(','):
            low, sep, high = part.partition('-')
            ids.update(range(int(low), int(high) + 1) if sep else [int(low)])
    except ValueError:
        raise RunError(f'{DOMAIN_IDS_VAR}={text!r} must be ids or ranges, e.g. 180-189 or 5,7') from None
    if not ids or min(ids) < 1 or max(ids) > 232:
        raise RunError(f'{DOMAIN_IDS_VAR}={text!r} must list ids in 1..232')
    return tuple(sorted(ids))


def acquire_domain(ids: Sequence[int] = DOMAIN_IDS, lock_dir: str | os.PathLike[str] | None = None,
                   ) -> DomainLease:
    """:func:`flm_bringup.domains.acquire_domain`, failing with a :class:`RunError` (``flm`` exit 2).

    Raises
    ------
    RunError
        If every candidate id is held by someone else.
    """
    try:
        return _domains.acquire_domain(ids, lock_dir)
    except _domains.NoFreeDomainError as error:
        raise RunError(str(error)) from None


def run_environ(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of the run's processes: our domain, discovery on this machine only, the
    ament index of this install (:func:`~flm_ros_common.ament_prefix.ament_prefix_path`).
    """
    env = dict(os.environ if base is None else base)
    use_installed_prefix(env)
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # Deprecated in Jazzy (it warns) or widening discovery: not for a private run.
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
        env.pop(name, None)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


# --------------------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------------------

def say(message: str) -> None:
    """Print a message of the launcher on stderr (stdout is the command's own output)."""
    print(message, file=sys.stderr, flush=True)


_PR_SET_PDEATHSIG = 1
try:
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith('linux') else None
except OSError:  # no C library to call: children are still stopped, except after SIGKILL
    _LIBC = None


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _child_setup(parent: int, death_signal: int) -> None:
    """In the child, before exec: die with the launcher, and take the default SIGINT/SIGTERM."""
    # A shell starts `&` jobs with SIGINT ignored, and exec keeps an ignored disposition.
    with contextlib.suppress(ValueError):  # Popen from another thread than the main one
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # exec keeps the signal mask too: the launcher holds these back while it starts a child.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(death_signal), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), death_signal)  # the launcher died before prctl took hold


def start_node(processes: list, *args, **kwargs) -> NodeProcess:
    """Start a :class:`NodeProcess` and append it to ``processes``, with SIGINT and SIGTERM held
    back in between: a Ctrl-C that landed after the child was forked but before it was in the
    list left it running after ``flm`` had stopped "every node" (seen in a test, 1 run in 3).

    Held back at the Python level (our handlers, swapped for one that notes the signal, then the
    noted ones raised again), not only with the main thread's signal mask: a process-directed
    signal goes to any thread that does not block it (the middleware's), and Python then runs
    its handler in the main thread all the same (ci-g: the interrupt landed before the listing).
    """
    if threading.current_thread() is not threading.main_thread():
        process = NodeProcess(*args, **kwargs)
        processes.append(process)
        return process
    noted: list[int] = []
    listing = [True]

    def hold(signum, frame) -> None:
        if listing:
            noted.append(signum)
        else:  # left installed by an interrupted restore below: behave as the handler it replaced
            _forward(signum, frame, previous[signum])

    previous = {sig: signal.signal(sig, hold) for sig in _STOP_SIGNALS}
    held = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        process = NodeProcess(*args, **kwargs)
        processes.append(process)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
        listing.clear()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for sig in noted:
        signal.raise_signal(sig)  # now handled as it would have been, the process listed
    return process


def _forward(signum: int, frame, handler) -> None:
    """Handle ``signum`` as ``handler`` (a callable, ``SIG_IGN`` or ``SIG_DFL``) would."""
    if callable(handler):
        handler(signum, frame)
    elif handler != signal.SIG_IGN:
        signal.signal(signum, handler)
        signal.raise_signal(signum)


class NodeProcess:
    """One node executable in its own process group, output to log files.

    Parameters
    ----------
    name : str
        Label (the node executable).
    argv : sequence of str
        Command line.
    env : mapping
        Environment.
    log_dir : Path
        Where ``<name>.out`` and ``<name>.err`` go.
    keep_fds : sequence of int
        Descriptors the process inherits (the run's domain lease and bag claim, so they are held
        until the last process of the run is gone).
    death_signal : int
        What the process gets when the launcher dies, however (``PR_SET_PDEATHSIG``).
    """

    def __init__(self, name: str, argv: Sequence[str], env: Mapping[str, str], log_dir: Path,
                 *, keep_fds: Sequence[int] = (), death_signal: int = signal.SIGKILL) -> None:
        self.name = name
        self.argv = list(argv)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f'{name}.out'
        self.stderr_path = log_dir / f'{name}.err'
        with open(self.stdout_path, 'wb') as out, open(self.stderr_path, 'wb') as err:
            # A session of its own: Ctrl-C at the terminal reaches flm only, which then stops the
            # nodes in order (the recorder last, so it can finish the bag).
            parent = os.getpid()
            self.popen = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=dict(env),
                start_new_session=True, pass_fds=tuple(keep_fds),
                preexec_fn=lambda: _child_setup(parent, death_signal))
        self.stop_signals: list[str] = []

    @property
    def pid(self) -> int:
        """Process id (and process group id)."""
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """Exit status, negative for a signal; ``None`` while running."""
        return self.popen.poll()

    def _signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)

    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0,
             label: str = 'flm') -> int:
        """SIGINT, then SIGTERM, then SIGKILL to the process group: :func:`stop_processes` of one.

        Returns
        -------
        int
            The exit status.
        """
        stop_processes([self], sigint_timeout, sigterm_timeout, label)
        return self.popen.wait()

    def output(self) -> str:
        """The output so far: stdout, then stderr."""
        parts = []
        for path in (self.stdout_path, self.stderr_path):
            with contextlib.suppress(OSError):
                parts.append(path.read_text(errors='replace'))
        return '\n'.join(parts)

    def failure_line(self) -> str:
        """The line that best says why the process ended: ``<name>: error: ...`` or the last one."""
        lines = [line.strip() for line in self.output().splitlines() if line.strip()]
        for line in reversed(lines):
            if ': error: ' in line or line.startswith(('error:', 'Error:')):
                return line
        for line in reversed(lines):
            if not line.startswith('[INFO]'):
                return line
        return 'no output'


def stop_processes(processes: Sequence[NodeProcess], sigint_timeout: float = 10.0,
                   sigterm_timeout: float = 5.0, label: str = 'flm') -> None:
    """Stop processes together: SIGINT to all, then SIGTERM, then SIGKILL to those still running.

    Each signal goes to the process's whole group, each step waits up to its timeout for all of
    them; a process that needed more than SIGINT is named on stderr. Group members still alive
    after their leader exited (children it left behind) are killed.
    """
    steps = ((signal.SIGINT, sigint_timeout), (signal.SIGTERM, sigterm_timeout), (signal.SIGKILL, 5.0))
    for index, (sig, timeout) in enumerate(steps):
        running = [p for p in processes if p.popen.poll() is None]
        if not running:
            break
        for process in running:
            if index:
                previous = steps[index - 1]
                say(f'{label}: {process.name} did not stop {previous[1]:g} s after '
                     f'{previous[0].name}: sending {sig.name}')
            process.stop_signals.append(sig.name)
            process._signal(sig)
        deadline = time.monotonic() + timeout
        for process in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
    for process in processes:
        process.popen.wait()
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.popen.pid, signal.SIGKILL)  # any child it left behind


# --------------------------------------------------------------------------------------------------
# The graph monitor: an rclpy node of the run's domain inside this process


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`KeyboardInterrupt` (so clean-up runs).

    SIGINT's handler is installed explicitly: a process started in the background by a shell
    inherits SIGINT ignored, and a run that ignored it could not be stopped as documented.
    """
    def handler(signum, frame):
        raise KeyboardInterrupt(f'signal {signal.Signals(signum).name}')

    try:
        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def native_output_to_stderr() -> Iterator[None]:
    """Send what native code writes on file descriptor 1 to stderr for the block.

    The middleware logs to the process's stdout (Fast DDS prints transport errors there), which
    would corrupt a command's own output such as ``flm run --json``.
    """
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


@contextlib.contextmanager
def patient_interrupts(label: str) -> Iterator[None]:
    """While nodes are being stopped, a further Ctrl-C only says to wait (the stops are bounded)."""
    def handler(signum, frame):
        say(f'{label}: stopping the nodes, please wait')

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
