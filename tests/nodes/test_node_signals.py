"""Layer 3: Ctrl-C or SIGTERM at any moment stops a node executable cleanly (exit 0, no traceback).

The nodes install their own handlers before ``rclpy.init`` (flm_ros_common/executor.py): a signal
that lands while a node is being built, or while the executor waits, only asks the loop to stop.
The moment the handlers are in is read from ``/proc/<pid>/status`` (SIGTERM appears among the
caught signals; Python itself catches only SIGINT), so the signals below land from that moment
on: during node construction, discovery and the running loop.
"""

from __future__ import annotations

import signal
import subprocess
import time

import pytest
import rosutil

pytest.importorskip('rclpy')

pytestmark = [pytest.mark.slow]

#: Seconds after the handlers are installed at which the signal is sent.
DELAYS = (0.0, 0.01, 0.05, 0.15, 0.4, 1.0, 2.0)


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
def test_signal_at_any_moment_is_a_clean_stop(executable, args, ros_domain):
    outcomes = []
    for delay in DELAYS:
        for signum in (signal.SIGINT, signal.SIGTERM) if delay == DELAYS[-1] else (signal.SIGINT,):
            returncode, stderr = _stop_at(executable, args, delay, signum, ros_domain)
            outcomes.append((delay, signal.Signals(signum).name, returncode, stderr))
    bad = [(d, s, rc, err[-600:]) for d, s, rc, err in outcomes if rc != 0 or 'Traceback' in err]
    assert not bad, f'unclean stops of {executable}: {bad}'
