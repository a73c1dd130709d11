"""Processes of the ROS figures: started in their own session, stopped for sure, peak RSS kept.

:class:`Processes` starts commands (``python -m ...`` of the venv's interpreter, in the repository
root) with their output in log files, and stops each with SIGINT, then SIGTERM, then SIGKILL of its
whole process group. It reaps with ``os.wait4``, which returns the child's own resource usage, so
every stopped process reports ``ru_maxrss``; but a forked child's ``ru_maxrss`` starts from its
parent's resident size at the fork (Linux carries the pre-exec high-water mark over ``exec``), so
the peak we use is ``VmHWM`` from ``/proc/<pid>/status``, the high-water mark of the process's own
address space, read just before the stop (:attr:`Managed.peak_kib`). :meth:`Processes.close`
stops whatever is still running: a figure that fails leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ['ROOT', 'Managed', 'Processes', 'cpu_seconds', 'python_module', 'run_json', 'status_kib']

ROOT = Path(__file__).resolve().parent.parent


def python_module(module: str, *args: str) -> list[str]:
    """``[python, -m, module, *args]`` with this interpreter (the venv's under ``make bench``)."""
    return [sys.executable, '-m', module, *args]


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


@dataclass
class Managed:
    """One started process."""

    name: str
    popen: subprocess.Popen
    log: Path
    returncode: int | None = None
    maxrss_kib: int | None = None
    vmhwm_kib: int | None = None
    rss_samples: list = field(default_factory=list)

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def peak_kib(self) -> int | None:
        """Peak RSS of the process's own image (``VmHWM`` before the stop; see the module)."""
        return self.vmhwm_kib

    def running(self) -> bool:
        if self.returncode is not None:
            return False
        self._reap(os.WNOHANG)
        return self.returncode is None

    def sample_rss(self) -> int | None:
        """Record and return the current ``VmRSS`` (kB)."""
        value = status_kib(self.pid, 'VmRSS') if self.running() else None
        if value is not None:
            self.rss_samples.append((time.monotonic(), value))
        return value

    def _reap(self, options: int) -> bool:
        try:
            pid, status, usage = os.wait4(self.pid, options)
        except ChildProcessError:
            self.returncode = self.popen.returncode if self.popen.returncode is not None else -1
            return True
        if pid == 0:
            return False
        self.returncode = os.waitstatus_to_exitcode(status)
        self.popen.returncode = self.returncode
        self.maxrss_kib = usage.ru_maxrss  # Linux: kilobytes
        return True

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the process to end by itself; True if it did."""
        deadline = time.monotonic() + timeout
        while self.returncode is None:
            if self._reap(os.WNOHANG):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT, SIGTERM, then SIGKILL to the process group; return the exit code."""
        if self.returncode is None:
            hwm = status_kib(self.pid, 'VmHWM')
            if hwm is not None:
                self.vmhwm_kib = hwm
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.returncode is not None:
                break
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.pid, sig)
            self.wait(wait)
        # Descendants that outlived their parent in its group (none expected).
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)
        return self.returncode

    def output(self, limit: int = 2000) -> str:
        """The tail of the process's log."""
        try:
            return self.log.read_text(errors='replace')[-limit:]
        except OSError:
            return ''


class Processes:
    """Starts and always stops the processes of one figure.

    Parameters
    ----------
    env : dict
        Environment of the children (``ctx.ros_env()``).
    log_dir : Path
        Where ``<name>.log`` files go.
    """

    def __init__(self, env: dict, log_dir: Path) -> None:
        self.env = dict(env)
        # Our sources and the bench package importable however the interpreter was installed.
        packages = ('flm_core', 'flm_ros_common', 'flm_plant', 'flm_controller', 'flm_tools', 'flm_bringup')
        paths = [str(ROOT)] + [str(ROOT / 'src' / p) for p in packages]
        existing = self.env.get('PYTHONPATH')
        self.env['PYTHONPATH'] = os.pathsep.join(paths + ([existing] if existing else []))
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.started: list[Managed] = []

    def start(self, name: str, command: list[str], stdin=subprocess.DEVNULL,
              stdout_pipe: bool = False, cpus: str | None = None) -> Managed:
        """Start ``command``; its stderr (and stdout unless piped) go to ``<name>.log``.

        Pipes (``stdin=subprocess.PIPE``, ``stdout_pipe``) are text, line-buffered. ``cpus`` (a
        ``taskset -c`` list such as ``'0'``) pins the process and every thread it will start,
        the middleware's included, to those cores: ``taskset`` (util-linux) sets the affinity
        and execs the command, so the pid is the command's from its first instruction, which
        the affinity calls of a running process (``os.sched_setaffinity`` pins one thread)
        could not promise.
        """
        if cpus is not None:
            command = ['taskset', '-c', cpus, *command]
        log = self.log_dir / f'{name}.log'
        stream = open(log, 'ab')
        piped = stdout_pipe or stdin is subprocess.PIPE
        try:
            popen = subprocess.Popen(command, cwd=ROOT, env=self.env, stdin=stdin,
                                     stdout=subprocess.PIPE if stdout_pipe else stream,
                                     stderr=stream, start_new_session=True, text=piped,
                                     bufsize=1 if piped else -1)
        finally:
            stream.close()
        managed = Managed(name, popen, log)
        self.started.append(managed)
        return managed

    def close(self) -> None:
        """Stop every process still running (in reverse start order)."""
        for managed in reversed(self.started):
            managed.stop(grace=3.0)
            for pipe in (managed.popen.stdin, managed.popen.stdout):
                if pipe is not None:
                    with contextlib.suppress(OSError):
                        pipe.close()

    def __enter__(self) -> Processes:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a running process (``/proc/<pid>/stat``), None if gone."""
    try:
        with open(f'/proc/{pid}/stat') as stream:
            fields = stream.read().rsplit(')', 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_json(procs: Processes, name: str, command: list[str], timeout: float = 60.0) -> dict:
    """Run ``command`` to its end; return its one JSON line with ``wait4_maxrss_kib`` added
    (for reference only: it includes the parent's size at the fork, see the module docstring).

    Raises
    ------
    RuntimeError
        If it prints nothing or an ``error``.
    """
    import json

    proc = procs.start(name, command, stdout_pipe=True)
    line = proc.popen.stdout.readline()
    proc.wait(timeout)
    proc.stop()
    if not line:
        raise RuntimeError(f'{name}: no answer: {proc.output()}')
    answer = json.loads(line)
    if 'error' in answer:
        raise RuntimeError(f"{name}: {answer['error']}: {proc.output()}")
    answer['wait4_maxrss_kib'] = proc.maxrss_kib
    return answer
