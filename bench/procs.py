"""Processes of the ROS figures: started in their own session, stopped for sure, peak RSS kept.

A thin layer over :class:`flm_bringup.processes.GroupProcess`, the project's one process manager.
:class:`Processes` starts commands (``python -m ...`` of the venv's interpreter, in the repository
root) with their output in one log file each, and stops each with SIGINT, then SIGTERM, then
SIGKILL of its whole process group. It reaps with ``os.wait4``, which returns the child's own
resource usage, so every stopped process reports ``ru_maxrss``; but a forked child's ``ru_maxrss``
starts from its parent's resident size at the fork (Linux carries the pre-exec high-water mark
over ``exec``), so the peak we use is ``VmHWM`` from ``/proc/<pid>/status``, the high-water mark of
the process's own address space, read just before the stop (:attr:`Managed.peak_kib`).
:meth:`Processes.close` stops whatever is still running: a figure that fails leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from flm_bringup.processes import GroupProcess, cpu_seconds, status_kib

__all__ = ['ROOT', 'Managed', 'Processes', 'cpu_seconds', 'python_module', 'run_json', 'status_kib']

ROOT = Path(__file__).resolve().parent.parent


def python_module(module: str, *args: str) -> list[str]:
    """``[python, -m, module, *args]`` with this interpreter (the venv's under ``make bench``)."""
    return [sys.executable, '-m', module, *args]


@dataclass
class Managed:
    """One started process: a :class:`flm_bringup.processes.GroupProcess` with the figures' view
    (its one log, its RSS samples, a stop with the bench's grace)."""

    name: str
    process: GroupProcess
    rss_samples: list = field(default_factory=list)

    @property
    def popen(self) -> subprocess.Popen:
        return self.process.popen

    @property
    def log(self) -> Path:
        return self.process.stdout_path

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        return self.process.returncode

    @property
    def maxrss_kib(self) -> int | None:
        """``ru_maxrss`` from ``wait4`` (includes the parent's size at the fork; see the module)."""
        return self.process.maxrss_kib

    @property
    def vmhwm_kib(self) -> int | None:
        return self.process.vmhwm_kib

    @property
    def peak_kib(self) -> int | None:
        """Peak RSS of the process's own image (``VmHWM`` before the stop; see the module)."""
        return self.process.vmhwm_kib

    def running(self) -> bool:
        return self.process.running

    def sample_rss(self) -> int | None:
        """Record and return the current ``VmRSS`` (kB)."""
        value = status_kib(self.pid, 'VmRSS') if self.running() else None
        if value is not None:
            self.rss_samples.append((time.monotonic(), value))
        return value

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for the process to end by itself; True if it did."""
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            return False
        return True

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGINT (``grace`` s), SIGTERM, then SIGKILL to the process group; return the exit code."""
        self.process.stop(grace, 3.0)
        return self.returncode

    def output(self, limit: int = 2000) -> str:
        """The tail of the process's log."""
        return self.process.stdout()[-limit:]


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
        ``taskset -c`` list such as ``'0'``) pins the process and every thread it will start
        (:class:`flm_bringup.processes.GroupProcess`).
        """
        process = GroupProcess(name, command, self.env, self.log_dir / f'{name}.log', cwd=ROOT,
                               stdin=stdin, stdout_pipe=stdout_pipe, append=True, cpus=cpus)
        managed = Managed(name, process)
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
