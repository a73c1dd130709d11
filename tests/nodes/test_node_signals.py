"""Layer 3: Ctrl-C or SIGTERM at any moment stops a node executable cleanly (exit 0, no traceback).

The nodes install their own handlers before ``rclpy.init`` (flm_ros_common/executor.py): a signal
that lands while a node is being built, or while the executor waits, only asks the loop to stop.
The moment the handlers are in is read from ``/proc/<pid>/status`` (SIGTERM appears among the
caught signals; Python itself catches only SIGINT), so the signals below land from that moment
on: during node construction, discovery and the running loop. The stops of one executable run
four at a time, each process on a ROS domain of its own (one after the other they took 9-13 s a
test, mostly waiting out the delays); the moments count from each process's own handlers.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
import rosutil

pytest.importorskip('rclpy')

pytestmark = [pytest.mark.slow]

#: Seconds after the handlers are installed at which the signal is sent.
DELAYS = (0.0, 0.01, 0.05, 0.15, 0.4, 1.0, 2.0)
#: Stops run at once (each process on its own domain).
AT_ONCE = 4


def _handlers_installed(pid: int) -> bool:
    try:
        with open(f'/proc/{pid}/status') as stream:
            for line in stream:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) & (1 << (signal.SIGTERM - 1)))
    except OSError:
        pass
    return False


def _stop_at(executable: str, args: tuple, delay: float, signum: int, env) -> tuple[int, str]:
    proc = subprocess.Popen([str(rosutil.venv_executable(executable)), *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 30.0
        while not _handlers_installed(proc.pid):
            assert proc.poll() is None, f'{executable} exited early: {proc.stderr.read()}'
            assert time.monotonic() < deadline, f'{executable} never installed its handlers'
            time.sleep(0.002)
        time.sleep(delay)
        proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=30)
        return proc.returncode, stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize('executable,args', [
    ('plant_node', ('--ros-args', '-p', 'stop_time:=5.0')),
    ('ismc_node', ()),
    ('composed_loop', ('--controller', 'csmc')),
], ids=['plant_node', 'ismc_node', 'composed_loop'])
def test_signal_at_any_moment_is_a_clean_stop(executable, args):
    stops = [(delay, signum) for delay in DELAYS
             for signum in ((signal.SIGINT, signal.SIGTERM) if delay == DELAYS[-1] else (signal.SIGINT,))]
    with contextlib.ExitStack() as leases:
        envs = rosutil.leased_environs(leases, len(stops))
        with ThreadPoolExecutor(AT_ONCE) as pool:
            results = list(pool.map(lambda stop, env: _stop_at(executable, args, *stop, env), stops, envs))
    outcomes = [(delay, signal.Signals(signum).name, returncode, stderr)
                for (delay, signum), (returncode, stderr) in zip(stops, results)]
    assert len(outcomes) == len(DELAYS) + 1
    bad = [(d, s, rc, err[-600:]) for d, s, rc, err in outcomes if rc != 0 or 'Traceback' in err]
    assert not bad, f'unclean stops of {executable}: {bad}'
