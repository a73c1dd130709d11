"""Fault: plant and controller on two hosts, with a slow, lossy or broken link between them.

Two network namespaces stand for the two hosts, joined by a veth pair on a private /30
(10.213.0.1 plant, 10.213.0.2 controller) that exists only inside them: each namespace holds ``lo``
and its end of the pair, nothing else, so discovery cannot reach the machine's other interfaces.
DDS runs over UDP only (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``: shared memory would bypass the link),
with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and the other host as ``ROS_STATIC_PEERS``. The test
process cannot join that traffic, so ``netns_observer.py`` watches from the plant's namespace.

Promises: with ``tc netem`` delay 2 ms and 1 % loss on both ends, lockstep gives the very same
samples (only slower) and real time accounts for every sample that missed its command; cutting the
link (veth down) trips the plant's watchdog to 0 V, and restoring it resumes the loop.

Needs root and iproute2; skipped with the reason where the kernel refuses namespaces, veth or netem
(CONFIG_NET_SCH_NETEM). The clean link runs the same checks, so the machinery is exercised anywhere.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import rosutil
from faultkit import assert_grid, classify_realtime, offline_loop, replay_law, replay_states, ros_args

pytestmark = pytest.mark.slow

RATE = 200.0
PERIOD_NS = round(1e9 / RATE)
ADDRESSES = {'plant': '10.213.0.1', 'controller': '10.213.0.2'}
OBSERVER = Path(__file__).with_name('netns_observer.py')


class RefusedError(Exception):
    """The kernel or the tools refused to build the two hosts."""


class TwoHosts:
    """Two network namespaces joined by a veth pair; everything removed by :meth:`close`."""

    def __init__(self) -> None:
        token = uuid.uuid4().hex[:6]
        self.ip_tool = shutil.which('ip')
        self.ns = {host: f'flm-{token}-{host}' for host in ADDRESSES}
        self.dev = {'plant': f'fv{token}p', 'controller': f'fv{token}c'}
        self.impaired = False

    def _ip(self, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        result = subprocess.run([self.ip_tool, *args], capture_output=True, text=True, timeout=30)
        if check and result.returncode != 0:
            raise RefusedError(f"`ip {' '.join(args)}`: {result.stderr.strip() or result.returncode}")
        return result

    def open(self) -> None:
        for ns in self.ns.values():
            self._ip('netns', 'add', ns)
        self._ip('link', 'add', self.dev['plant'], 'type', 'veth', 'peer', 'name', self.dev['controller'])
        for host, ns in self.ns.items():
            self._ip('link', 'set', self.dev[host], 'netns', ns)
            self._ip('-n', ns, 'addr', 'add', f'{ADDRESSES[host]}/30', 'dev', self.dev[host])
            self._ip('-n', ns, 'link', 'set', 'lo', 'up')
            self._ip('-n', ns, 'link', 'set', self.dev[host], 'up')

    def close(self) -> None:
        for ns in self.ns.values():
            self._ip('netns', 'del', ns, check=False)  # takes its end of the veth pair with it
        self._ip('link', 'del', self.dev['plant'], check=False)

    def interfaces(self, host: str) -> set[str]:
        out = self._ip('-n', self.ns[host], '-o', 'link', 'show').stdout
        return {line.split(':')[1].strip().split('@')[0] for line in out.splitlines()}

    def impair(self, delay_ms: float, loss_percent: float) -> None:
        """``tc netem`` on both ends; :class:`RefusedError` if the kernel lacks it."""
        if shutil.which('tc') is None:
            raise RefusedError('tc (iproute2) is not installed')
        for host, ns in self.ns.items():
            result = subprocess.run(['ip', 'netns', 'exec', ns, 'tc', 'qdisc', 'add', 'dev', self.dev[host],
                                     'root', 'netem', 'delay', f'{delay_ms}ms', 'loss', f'{loss_percent}%'],
                                    capture_output=True, text=True, timeout=30)
            if result.returncode != 0:
                raise RefusedError(f'tc netem: {result.stderr.strip()} (no CONFIG_NET_SCH_NETEM?)')
        self.impaired = True

    def link(self, up: bool) -> None:
        """Cut (``up=False``) or restore the link at the plant's end."""
        self._ip('-n', self.ns['plant'], 'link', 'set', self.dev['plant'], 'up' if up else 'down')

    def env(self, host: str, base) -> dict[str, str]:
        other = 'controller' if host == 'plant' else 'plant'
        env = dict(base)
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', ROS_STATIC_PEERS=ADDRESSES[other],
                   FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
        return env

    def start(self, processes, host: str, base_env, executable: str, *args, name: str):
        path = os.fspath(rosutil.venv_executable(executable)) if os.sep not in executable else executable
        return processes.start(self.ip_tool, 'netns', 'exec', self.ns[host], path, *args,
                               env=self.env(host, base_env), name=name)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0:
        pytest.skip('two hosts need root (ip netns add)')
    if shutil.which('ip') is None:
        pytest.skip('iproute2 (`ip`) is not installed: apt-get install iproute2')
    hosts = TwoHosts()
    try:
        hosts.open()
    except RefusedError as error:
        hosts.close()
        pytest.skip(f'the kernel refuses the two hosts here: {error}')
    try:
        yield hosts
    finally:
        hosts.close()


class Observer:
    """``netns_observer.py`` in the plant's namespace, read through its stdout."""

    def __init__(self, hosts: TwoHosts, processes, base_env, out: Path, unpause: bool = True,
                 rig=()) -> None:
        self.out = out
        args = [os.fspath(OBSERVER), '--out', os.fspath(out), '--every', '10',
                '--period-ns', str(PERIOD_NS)]
        args += ['--unpause'] if unpause else []
        # rosutil (tests/) for the readiness rule, beside the script's own folder.
        env = {**base_env, 'PYTHONPATH': os.pathsep.join(
            filter(None, [os.fspath(Path(rosutil.__file__).parent), base_env.get('PYTHONPATH')]))}
        self.process = hosts.start(processes, 'plant', env, sys.executable, *args, name='observer')
        self.rig = list(rig)  # the loop's processes: a wait stops when one of them exits

    def diagnostics(self) -> list[dict]:
        lines = self.process.stdout().splitlines()
        return [json.loads(line[5:]) for line in lines if line.startswith('diag ')]

    def newest_sample(self) -> int:
        """Newest joint-state stamp the observer heard (ns)."""
        lines = [line for line in self.process.stdout().splitlines() if line.startswith('sample ')]
        return int(lines[-1].split()[1]) if lines else -1

    def newest_command(self) -> int:
        """Newest voltage-command stamp the observer heard (ns): that stream crosses the link."""
        lines = [line for line in self.process.stdout().splitlines() if line.startswith('newest ')]
        return int(lines[-1].split()[2]) if lines else -1

    def wait(self, predicate, timeout: float, what: str):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            assert self.process.running, f'the observer exited\n{self.process.describe()}'
            for process in self.rig:
                assert process.signalled or process.running, \
                    f'{process.name} exited (status {process.returncode})\n{process.describe()}'
            time.sleep(0.1)
        raise AssertionError(f'{what} not within {timeout:g} s\n{self.process.describe()}')

    def wait_diag(self, predicate, timeout: float, what: str) -> dict:
        return self.wait(lambda: next((d for d in reversed(self.diagnostics()) if predicate(d)), None),
                         timeout, what)

    def finish(self) -> dict[str, np.ndarray]:
        self.process.send_signal(signal.SIGINT)
        self.process.wait(timeout=30)
        with np.load(self.out) as data:
            return {key: data[key] for key in data.files}


def _start_loop(hosts, processes, env, tmp_path, **plant_params):
    assert hosts.interfaces('plant') == {'lo', hosts.dev['plant']}
    assert hosts.interfaces('controller') == {'lo', hosts.dev['controller']}
    plant = hosts.start(processes, 'plant', env, 'plant_node',
                        *ros_args(rate=RATE, start_paused=True, diagnostics_period=0.2, **plant_params),
                        name='plant_node')
    controller = hosts.start(processes, 'controller', env, 'ismc_node', name='ismc_node')
    observer = Observer(hosts, processes, env, tmp_path / 'observed.npz', rig=(plant, controller))
    observer.wait(lambda: 'resumed' in observer.process.stdout(), 120,
                  "the rig's resume on the launcher's rule (the observer's last 'waiting' line "
                  'says what was missing)')
    return observer


def _impair(hosts, link):
    if link == 'netem':
        try:
            hosts.impair(2, 1)
        except RefusedError as error:
            pytest.skip(str(error))


@pytest.mark.parametrize('link', ['clean', 'netem'])
def test_lockstep_over_the_link_gives_the_same_samples(two_hosts, processes, ros_domain, tmp_path, link):
    _impair(two_hosts, link)
    duration = 0.5
    # Reliable delivery repairs a lost packet within the writer's heartbeat period (seconds): the
    # watchdog must wait longer than that, or it would coast through a repair.
    observer = _start_loop(two_hosts, processes, ros_domain, tmp_path, stop_time=duration,
                           command_timeout=30.0)
    final = observer.wait_diag(lambda d: d['sim_time'] >= duration - 1e-9, 300,
                               'the run reaching its stop time')
    time.sleep(0.5)
    data = observer.finish()
    samples = round(duration * RATE)
    expected = offline_loop('ismc', samples, period_ns=PERIOD_NS)
    assert_grid(data['joint_states_stamps'], period_ns=PERIOD_NS)
    np.testing.assert_array_equal(data['joint_states'][:samples], expected['states'])
    np.testing.assert_array_equal(data['applied_voltage'][:samples, 0], expected['applied'])
    assert final['watchdog_trips'] == 0


@pytest.mark.parametrize('link', ['clean', 'netem'])
def test_realtime_over_the_link_counts_every_late_command(two_hosts, processes, ros_domain, tmp_path, link):
    _impair(two_hosts, link)
    duration = 2.0
    observer = _start_loop(two_hosts, processes, ros_domain, tmp_path, mode='realtime', stop_time=duration)
    observer.wait_diag(lambda d: d['sim_time'] >= duration - 1e-9, 120, 'the run reaching its stop time')
    observer.wait(lambda: observer.newest_command() >= round(duration * 1e9), 60,
                  'the last commands reaching the observer')
    status = observer.diagnostics()[-1]
    data = observer.finish()
    samples = round(duration * RATE)
    stamps, applied = data['applied_voltage_stamps'], data['applied_voltage'][:, 0]
    np.testing.assert_array_equal(stamps, np.arange(samples) * PERIOD_NS)
    command_at = dict(zip(data['voltage_command_stamps'].tolist(), data['voltage_command'][:, 0].tolist()))
    counts = classify_realtime(stamps, applied, command_at, PERIOD_NS)
    assert status['late_commands'] == counts['late']
    assert status['missing_commands'] + status['watchdog_samples'] == counts['other']
    # Gracefully: held commands degrade the tracking but nothing runs away (a normal run stays
    # within 0.1 rad of the reference, its initial error).
    t = data['joint_states_stamps'] * 1e-9
    error = data['joint_states'][:, 0] - (0.3 * np.sin(0.5 * t) + 0.2 * np.cos(0.5 * t))
    assert np.all(np.isfinite(data['joint_states']))
    assert np.max(np.abs(error)) < 0.5
    if link == 'netem':
        assert counts['late'] + counts['other'] > 0, 'a 4 ms round trip at 200 Hz must make some late'
    if counts['late'] + counts['other']:
        assert any(d['level'] == 1 and ('late commands' in d['message'] or 'missing commands' in d['message'])
                   for d in observer.diagnostics()), 'late commands must raise the status to WARN'


def test_link_cut_trips_the_watchdog_and_the_loop_resumes_when_restored(two_hosts, processes, ros_domain,
                                                                        tmp_path):
    observer = _start_loop(two_hosts, processes, ros_domain, tmp_path, stop_time=120.0, command_timeout=0.3)
    observer.wait(lambda: observer.newest_sample() >= 0.3e9, 120, 'the loop running')
    two_hosts.link(up=False)
    observer.wait_diag(lambda d: d['watchdog_active'], 30, 'the watchdog tripping on the cut link')
    cut_at = observer.newest_sample()
    observer.wait(lambda: observer.newest_sample() >= cut_at + 0.5e9, 60, 'the plant coasting at 0 V')
    two_hosts.link(up=True)
    # Back up, the middleware first repairs what the cut lost (samples arrive in order; a repair
    # waits for the writer's next heartbeat), and a burst of repairs can lose packets again, so
    # the watchdog may trip more than once before the loop settles: each trip is counted.
    def settled():
        recent = observer.diagnostics()[-8:]
        return (len(recent) == 8 and not any(d['watchdog_active'] for d in recent)
                and len({d['watchdog_trips'] for d in recent}) == 1
                and recent[-1]['sim_time'] - recent[0]['sim_time'] >= 0.5
                and recent[0]['sim_time'] > cut_at * 1e-9 + 0.5)

    observer.wait(settled, 90, 'the loop running steadily again on the restored link')
    steady = round(observer.diagnostics()[-1]['sim_time'] * 1e9)
    observer.wait(lambda: observer.newest_command() >= steady, 60,
                  'the commands reaching the observer')
    final = observer.diagnostics()[-1]
    data = observer.finish()
    assert final['watchdog_trips'] >= 1 and not final['watchdog_active']

    stamps, states = data['joint_states_stamps'], data['joint_states']
    assert_grid(stamps, period_ns=PERIOD_NS)
    applied_stamps, applied = data['applied_voltage_stamps'], data['applied_voltage'][:, 0]
    assert_grid(applied_stamps, period_ns=PERIOD_NS)
    n = len(applied)
    np.testing.assert_array_equal(states[:n + 1], replay_states(applied, PERIOD_NS)[:len(states[:n + 1])])
    command_at = dict(zip(data['voltage_command_stamps'].tolist(), data['voltage_command'][:, 0].tolist()))
    # The observer hears the plant locally and the controller over the link, whose stream may
    # still be in repair when it stops: judge only the samples up to the newest command it has.
    heard = applied_stamps <= max(command_at)
    applied_stamps, applied = applied_stamps[heard], applied[heard]
    answered = np.array([command_at.get(s) == v for s, v in zip(applied_stamps.tolist(), applied.tolist())])
    # Commands applied up to the cut, 0 V whenever the plant coasted, commands again at the end.
    unanswered = np.flatnonzero(~answered)
    assert len(unanswered) >= 0.25 * RATE, 'the record must show the coasting'
    np.testing.assert_array_equal(applied[unanswered], 0.0)
    assert 1 <= np.count_nonzero(np.diff(unanswered) > 1) + 1 <= final['watchdog_trips'], \
        'a stretch of 0 V per watchdog trip at most (a trip while holding continues one)'
    assert final['watchdog_samples'] >= len(unanswered)
    assert answered[unanswered[-1] + 1:].sum() >= RATE / 2, 'the loop must run on after the restore'
    # Up to the cut the controller computed exactly the offline law's commands.
    before = stamps < applied_stamps[unanswered[0]]
    np.testing.assert_array_equal([command_at[s] for s in stamps[before].tolist()],
                                  replay_law('ismc', stamps[before], states[before]))
