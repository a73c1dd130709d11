"""The processes of a run: its domain and environment, its processes (a node each, or the loop's
nodes composed in one) that die with the launcher, stopping them (SIGINT, then SIGTERM, then
SIGKILL), and the signal handling around them.

:class:`GroupProcess` (start in a session of its own with the output in log files, stop with the
whole group, reap, CPU seconds and memory from /proc, CPU pinning, waiting for a line of output)
and :func:`stop_processes` are the one process manager of the project: ``flm run`` uses them
through :class:`NodeProcess`, the test suite's ``tests/rosutil.py`` and the benchmark's
``bench/procs.py`` are thin layers over them.

The ROS domain is leased with the lock-file scheme of :mod:`flm_bringup.domains`, which the test
suite (``tests/rosutil.py``) uses too. Whatever kills the launcher, even SIGKILL, its nodes die
with it (``PR_SET_PDEATHSIG``); SIGINT and SIGTERM are held back while a node is forked and listed,
so an interrupt always finds every process started.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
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
    'KILL_TIMEOUT',
    'GroupProcess',
    'NodeProcess',
    'OutputWaitError',
    'command_line',
    'cpu_seconds',
    'find_processes_with_env',
    'group_members',
    'proc_stat',
    'process_argv',
    'start_node',
    'status_kib',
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

#: Seconds :func:`stop_processes` waits after SIGKILL (a killed process cannot delay its end).
KILL_TIMEOUT = 5.0


def _child_defaults() -> None:
    """In the child, before exec: the default SIGINT/SIGTERM, whatever the launcher had.

    A shell starts ``&`` jobs with SIGINT ignored and exec keeps an ignored disposition, so a
    child of a background launcher (a CI script's ``make test &``, a background ``flm run``)
    would ignore the SIGINT that stops it and be stopped only by the SIGTERM after the timeout.
    """
    with contextlib.suppress(ValueError):  # Popen from another thread than the main one
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # exec keeps the signal mask too: the launcher holds these back while it starts a child.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)


def _child_setup(parent: int, death_signal: int) -> None:
    """In the child, before exec: the default stop signals, and die with the launcher."""
    _child_defaults()
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(death_signal), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), death_signal)  # the launcher died before prctl took hold


# /proc readings -----------------------------------------------------------------------------------

def proc_stat(pid: int | str) -> list[bytes]:
    """Fields of ``/proc/<pid>/stat`` after the command name: ``[state, ppid, pgrp, ...]``.

    Raises
    ------
    OSError
        If the process is gone (or /proc is not there).
    """
    with open(f'/proc/{pid}/stat', 'rb') as stream:
        # The command name may hold spaces and parentheses: the fields start after the last ')'.
        return stream.read().rsplit(b')', 1)[1].split()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a live process (``/proc/<pid>/stat``), None if gone."""
    try:
        fields = proc_stat(pid)
        return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


def status_kib(pid: int, key: str) -> int | None:
    """A ``kB`` value (``VmRSS``, ``VmHWM``) from ``/proc/<pid>/status``, None if unavailable."""
    try:
        with open(f'/proc/{pid}/status') as stream:
            for line in stream:
                if line.startswith(key + ':'):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


def process_argv(pid: int) -> list[bytes] | None:
    """The arguments of process *pid* from ``/proc/<pid>/cmdline``; None once it is gone."""
    try:
        with open(f'/proc/{pid}/cmdline', 'rb') as stream:
            return stream.read().rstrip(b'\0').split(b'\0')
    except OSError:
        return None


def command_line(pid: int) -> str:
    """``pid``'s command line as one string (``?`` once it is gone), for reports."""
    argv = process_argv(pid)
    return '?' if argv is None else b' '.join(argv).decode(errors='replace').strip()


def _live_pids() -> Iterator[tuple[int, list[bytes]]]:
    """``(pid, stat fields)`` of every process that is not a zombie."""
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            fields = proc_stat(entry)
        except (OSError, IndexError):
            continue
        if fields and fields[0] not in (b'Z', b'X'):
            yield int(entry), fields


def group_members(pgid: int) -> list[int]:
    """Live (non-zombie) processes in process group *pgid*."""
    return [pid for pid, fields in _live_pids() if int(fields[2]) == pgid]


def find_processes_with_env(name: str, value: str) -> list[int]:
    """Pids of live (non-zombie) processes whose initial environment has ``name=value``
    (an environment marker is inherited: it finds descendants that left their process group).
    """
    needle = f'{name}={value}'.encode()
    me = os.getpid()
    found = []
    for pid, _ in _live_pids():
        if pid == me:
            continue
        try:
            with open(f'/proc/{pid}/environ', 'rb') as stream:
                environ = stream.read().split(b'\0')
        except OSError:
            continue
        if needle in environ:
            found.append(pid)
    return found


# One process --------------------------------------------------------------------------------------

class OutputWaitError(RuntimeError):
    """:meth:`GroupProcess.wait_for_output`: the process exited, or the time ran out, first."""


class GroupProcess:
    """One command in its own session (so its own process group), its output in log files: the
    one way the launcher, the test suite and the benchmark start, watch and stop a process.

    It is reaped with ``os.wait4``, which also gives its own resource usage
    (:attr:`maxrss_kib`); :attr:`vmhwm_kib` is ``VmHWM`` read just before a stop, the peak of the
    process's own image (``ru_maxrss`` of a forked child starts from its parent's size at the
    fork, and Linux carries that over ``exec``).

    Parameters
    ----------
    name : str
        Label (log file names, reports).
    argv : sequence of str
        Command line.
    env : mapping
        Environment.
    stdout_path : Path
        Where stdout goes (unless ``stdout_pipe``).
    stderr_path : Path, optional
        Where stderr goes; by default ``stdout_path`` (one log).
    cwd : path, optional
        Working directory.
    stdin : int or file, optional
        ``subprocess.DEVNULL`` (default) or ``subprocess.PIPE``.
    stdout_pipe : bool
        stdout is a pipe (:attr:`popen` ``.stdout``). Pipes are text, line-buffered.
    append : bool
        Append to the log files instead of truncating them.
    keep_fds : sequence of int
        Descriptors the process inherits (the run's domain lease and bag claim, held until the
        last process of the run is gone).
    death_signal : int, optional
        What the process gets when this one dies, however (``PR_SET_PDEATHSIG``), with SIGINT
        and SIGTERM back at their defaults in the child; None: neither.
    cpus : str, optional
        A ``taskset -c`` list such as ``'0'``: the process and every thread it will start, the
        middleware's included, run on those cores. ``taskset`` (util-linux) sets the affinity
        and execs the command, so the pid is the command's from its first instruction, which the
        affinity calls of a running process (``os.sched_setaffinity`` pins one thread) could
        not promise.
    """

    def __init__(self, name: str, argv: Sequence[str | os.PathLike[str]], env: Mapping[str, str],
                 stdout_path: Path, stderr_path: Path | None = None, *,
                 cwd: str | os.PathLike[str] | None = None, stdin=subprocess.DEVNULL,
                 stdout_pipe: bool = False, append: bool = False, keep_fds: Sequence[int] = (),
                 death_signal: int | None = None, cpus: str | None = None) -> None:
        self.name = name
        self.argv = [os.fspath(arg) for arg in argv]
        self.stdout_path = Path(stdout_path)
        self.stderr_path = Path(stderr_path) if stderr_path is not None else self.stdout_path
        #: The signals :func:`stop_processes` sent, in order.
        self.stop_signals: list[str] = []
        #: ``pid: command line`` of group members still alive after the process itself ended.
        self.orphans: list[str] = []
        self.maxrss_kib: int | None = None
        self.vmhwm_kib: int | None = None
        self._returncode: int | None = None
        self._reaping = threading.Lock()
        command = ['taskset', '-c', cpus, *self.argv] if cpus is not None else self.argv
        preexec = _child_defaults
        if death_signal is not None:
            parent = os.getpid()

            def preexec():
                _child_setup(parent, death_signal)

        mode = 'ab' if append else 'wb'
        piped = stdout_pipe or stdin is subprocess.PIPE
        self.stdout_path.parent.mkdir(parents=True, exist_ok=True)
        self.stderr_path.parent.mkdir(parents=True, exist_ok=True)
        with contextlib.ExitStack() as files:
            out = files.enter_context(open(self.stdout_path, mode))
            err = (out if self.stderr_path == self.stdout_path
                   else files.enter_context(open(self.stderr_path, mode)))
            # A session of its own: Ctrl-C at a terminal reaches the parent only, which then
            # stops its children in the order it chooses.
            self.popen = subprocess.Popen(
                command, stdin=stdin, stdout=subprocess.PIPE if stdout_pipe else out, stderr=err,
                env=dict(env), cwd=None if cwd is None else os.fspath(cwd), start_new_session=True,
                pass_fds=tuple(keep_fds), preexec_fn=preexec, text=piped,
                bufsize=1 if piped else -1)

    @property
    def pid(self) -> int:
        """Process id (and process group id)."""
        return self.popen.pid

    def _reap(self, options: int) -> bool:
        """``os.wait4`` the process; True once it has ended (its status is then kept).

        One reaper at a time (as :class:`subprocess.Popen` does): a thread polling while another
        waits must not take the status, or the other would see no child at all. A poll that finds
        a wait under way answers "still running".
        """
        if self._returncode is not None:
            return True
        if not self._reaping.acquire(blocking=not options & os.WNOHANG):
            return False
        try:
            if self._returncode is not None:
                return True
            try:
                pid, status, usage = os.wait4(self.popen.pid, options)
            except ChildProcessError:  # reaped elsewhere (``popen.wait()``): no resource usage
                self._returncode = (self.popen.returncode if self.popen.returncode is not None
                                    else -1)
                return True
            if pid == 0:
                return False
            self.popen.returncode = os.waitstatus_to_exitcode(status)  # popen.poll() knows it too
            self.maxrss_kib = usage.ru_maxrss  # Linux: kilobytes
            self._returncode = self.popen.returncode
            return True
        finally:
            self._reaping.release()

    @property
    def returncode(self) -> int | None:
        """Exit status, negative for a signal; ``None`` while running."""
        self._reap(os.WNOHANG)
        return self._returncode

    @property
    def running(self) -> bool:
        """Whether the process has not exited yet."""
        return self.returncode is None

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the process to end; return its exit status.

        Raises
        ------
        subprocess.TimeoutExpired
            If it is still running after ``timeout`` seconds.
        """
        if timeout is None:
            self._reap(0)
            return self._returncode
        deadline = time.monotonic() + timeout
        while not self._reap(os.WNOHANG):
            left = deadline - time.monotonic()
            if left <= 0:
                raise subprocess.TimeoutExpired(self.argv, timeout)
            time.sleep(min(0.02, left))
        return self._returncode

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` to the process group (nothing once the process has exited)."""
        if self.returncode is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)

    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0,
             label: str | None = None) -> int:
        """SIGINT, then SIGTERM, then SIGKILL to the process group: :func:`stop_processes` of one.

        Returns
        -------
        int
            The exit status.
        """
        stop_processes([self], sigint_timeout, sigterm_timeout, label)
        return self.wait()

    def stdout(self) -> str:
        """Everything written to stdout so far (the log; empty for a pipe)."""
        return _read(self.stdout_path)

    def stderr(self) -> str:
        """Everything written to stderr so far."""
        return _read(self.stderr_path) if self.stderr_path != self.stdout_path else ''

    def output(self) -> str:
        """The output so far: stdout, then stderr."""
        return '\n'.join(part for part in (self.stdout(), self.stderr()) if part)

    def failure_line(self) -> str:
        """The line that best says why the process ended: ``<name>: error: ...`` or the last one."""
        text = '\n'.join((self.stdout(), self.stderr()))
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        for line in reversed(lines):
            if ': error: ' in line or line.startswith(('error:', 'Error:')):
                return line
        for line in reversed(lines):
            if not line.startswith('[INFO]'):
                return line
        return 'no output'

    def wait_for_output(self, pattern: str, timeout: float, stream: str = 'both') -> re.Match:
        """Wait until ``pattern`` (a regex) appears in the output, failing at once if the process
        exits first.

        Parameters
        ----------
        pattern : str
            Regular expression searched in the whole text so far.
        timeout : float
            Seconds of wall time.
        stream : {'both', 'stdout', 'stderr'}
            Where to look.

        Returns
        -------
        re.Match
            The first match.

        Raises
        ------
        OutputWaitError
            On timeout, or if the process exits without printing it.
        """
        regex = re.compile(pattern)
        readers = {'stdout': (self.stdout,), 'stderr': (self.stderr,),
                   'both': (self.stdout, self.stderr)}[stream]
        deadline = time.monotonic() + timeout
        while True:
            # Whether it ran before reading: output written just before the exit still counts.
            ended = not self.running
            for read in readers:
                if match := regex.search(read()):
                    return match
            if ended:
                raise OutputWaitError(f'{self.name} exited ({self.returncode}) without printing '
                                      f'{pattern!r}')
            if time.monotonic() > deadline:
                raise OutputWaitError(f'{self.name} did not print {pattern!r} within {timeout:g} s')
            time.sleep(0.05)


def _read(path: Path) -> str:
    try:
        return path.read_text(errors='replace')
    except FileNotFoundError:
        return ''


class NodeProcess(GroupProcess):
    """One node executable of a run: :class:`GroupProcess` with ``<name>.out`` and ``<name>.err``
    in ``log_dir``, dying with the launcher.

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
        As :class:`GroupProcess`.
    death_signal : int
        What the process gets when the launcher dies, however (``PR_SET_PDEATHSIG``).
    """

    def __init__(self, name: str, argv: Sequence[str], env: Mapping[str, str], log_dir: Path,
                 *, keep_fds: Sequence[int] = (), death_signal: int = signal.SIGKILL) -> None:
        super().__init__(name, argv, env, log_dir / f'{name}.out', log_dir / f'{name}.err',
                         keep_fds=keep_fds, death_signal=death_signal)

    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0,
             label: str | None = 'flm') -> int:
        """:meth:`GroupProcess.stop`, naming on stderr a node that needed more than SIGINT."""
        return super().stop(sigint_timeout, sigterm_timeout, label)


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


def stop_processes(processes: Sequence[GroupProcess], sigint_timeout: float = 10.0,
                   sigterm_timeout: float = 5.0, label: str | None = 'flm', *,
                   kill_timeout: float = KILL_TIMEOUT, orphan_grace: float = 0.0) -> None:
    """Stop processes together: SIGINT to all, then SIGTERM, then SIGKILL to those still running.

    Each signal goes to the process's whole group, each step waits up to its timeout for all of
    them. Before the first signal each process's ``VmHWM`` is kept (:attr:`GroupProcess.vmhwm_kib`).
    Group members still alive ``orphan_grace`` seconds after their leader exited (children it
    left behind) are listed in :attr:`GroupProcess.orphans` and killed.

    Parameters
    ----------
    processes : sequence of GroupProcess
        What to stop.
    sigint_timeout, sigterm_timeout, kill_timeout : float
        Seconds each step waits.
    label : str, optional
        Prefix of a line on stderr naming a process that needed more than SIGINT; None: silent.
    orphan_grace : float
        Seconds the leftovers of a group get to end by themselves before they are killed.
    """
    for process in processes:
        if process.running and (hwm := status_kib(process.pid, 'VmHWM')) is not None:
            process.vmhwm_kib = hwm
    steps = ((signal.SIGINT, sigint_timeout), (signal.SIGTERM, sigterm_timeout),
             (signal.SIGKILL, kill_timeout))
    for index, (sig, timeout) in enumerate(steps):
        running = [p for p in processes if p.running]
        if not running:
            break
        for process in running:
            if index and label is not None:
                previous = steps[index - 1]
                say(f'{label}: {process.name} did not stop {previous[1]:g} s after '
                    f'{previous[0].name}: sending {sig.name}')
            process.stop_signals.append(sig.name)
            process.send_signal(sig)
        deadline = time.monotonic() + timeout
        for process in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(max(0.0, deadline - time.monotonic()))
    for process in processes:
        process.wait()
        _end_group(process, orphan_grace)


def _end_group(process: GroupProcess, grace: float) -> None:
    """Kill what is left of ``process``'s group, listing it in its ``orphans``."""
    deadline = time.monotonic() + grace
    while (members := group_members(process.pid)) and time.monotonic() < deadline:
        time.sleep(0.05)
    process.orphans += [f'{pid}: {command_line(pid)}' for pid in members]
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, signal.SIGKILL)
    deadline = time.monotonic() + KILL_TIMEOUT
    while members and (members := group_members(process.pid)) and time.monotonic() < deadline:
        time.sleep(0.05)


# --------------------------------------------------------------------------------------------------
# Signals around the run
# --------------------------------------------------------------------------------------------------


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
    """While nodes are being stopped, a Ctrl-C only says to wait (the stops are bounded).

    One that comes while a finished run's nodes are stopped (no interrupt is on its way out
    already) is not lost: ``KeyboardInterrupt`` is raised once they are stopped.
    """
    interrupted = False

    def handler(signum, frame):
        nonlocal interrupted
        interrupted = True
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
    if interrupted:
        raise KeyboardInterrupt
