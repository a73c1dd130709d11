"""Fault: bad bag files given to ``flm analyze`` and ``flm replay``: the real processes, a real bag.

tests/bag/test_bag_faults.py fuzzes the reader and both commands in-process on bags written like the
recorder's (truncation anywhere, every flipped byte, empty, not MCAP, foreign MCAP, unreadable paths)
and runs the ``flm`` executable on a few that must exit 2. What this adds: a bag of a real run
(``flm run``: recorder, plant and controller as processes), damaged, through both commands as fresh
processes several at once under a timeout, including the recoverable cuts that ``flm replay`` really
plays onto the graph; and a replay whose log times span months, which must announce it and stop on
SIGINT. Promise: exit 2 with one line, or (a truncated bag) one warning line and a normal run;
never a traceback, never a hang.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
import rosutil

pytestmark = pytest.mark.slow

MAGIC = b'\x89MCAP0\r\n'
TIMEOUT = 90.0  # s per real process: far above what a working command needs


@pytest.fixture(scope='module')
def real_bag(tmp_path_factory) -> Path:
    """A bag of a short real run: recorder, plant and controller as processes (``flm run``)."""
    path = tmp_path_factory.mktemp('bags') / 'run.mcap'
    result = rosutil.run_script('flm', 'run', '--duration', '0.2', '--bag', path, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return path


def _foreign_json(path: Path) -> Path:
    from mcap.writer import Writer

    with open(path, 'wb') as stream:
        writer = Writer(stream)
        writer.start(profile='', library='another-program 1.0')
        schema = writer.register_schema(name='Pose', encoding='jsonschema',
                                        data=json.dumps({'type': 'object'}).encode())
        channel = writer.register_channel(topic='/pose', message_encoding='json', schema_id=schema)
        for i in range(50):
            writer.add_message(channel_id=channel, log_time=i * 10**7, publish_time=i * 10**7,
                               data=json.dumps({'x': i}).encode())
        writer.finish()
    return path


def _foreign_ros2(path: Path, topic: str = '/chatter', span_s: float = 0.5) -> Path:
    """A ROS 2 MCAP written by mcap-ros2-support (another program), std_msgs/String on *topic*."""
    from mcap_ros2.writer import Writer

    with open(path, 'wb') as stream:
        writer = Writer(stream)
        schema = writer.register_msgdef('std_msgs/msg/String', 'string data')
        for i in range(10):
            t = round(i * span_s / 9 * 1e9)
            writer.write_message(topic, schema, {'data': f'message {i}'}, log_time=t, publish_time=t)
        writer.finish()
    return path


def _cases(real_bag: Path, where: Path) -> dict[str, tuple[Path, str]]:
    """``{name: (file, kind)}``; kind is what the file is: truncated, flipped, or bad."""
    data = real_bag.read_bytes()
    rng = np.random.default_rng(20240611)
    cases: dict[str, tuple[Path, str]] = {}

    def add(name: str, content: bytes | None, kind: str) -> None:
        path = where / f'{name}.mcap'
        if content is not None:
            path.write_bytes(content)
        cases[name] = (path, kind)

    add('empty', b'', 'bad')
    add('magic_then_garbage', MAGIC + rng.integers(0, 256, 4096, dtype=np.uint8).tobytes(), 'bad')
    cases['foreign_json'] = (_foreign_json(where / 'foreign_json.mcap'), 'bad')
    cases['foreign_ros2'] = (_foreign_ros2(where / 'foreign_ros2.mcap'), 'foreign_ros2')
    cases['missing'] = (where / 'missing.mcap', 'bad')
    for offset in (4, len(data) // 2, len(data) - 40):
        add(f'truncated_at_{offset}', data[:offset], 'truncated')
    for offset in sorted(rng.choice(len(data), 2, replace=False).tolist()):
        flipped = bytearray(data)
        flipped[offset] ^= int(rng.integers(1, 256))
        add(f'flipped_at_{offset}', bytes(flipped), 'flipped')
    return cases


def _check_outcome(command: str, name: str, kind: str, status: int, stdout: str, stderr: str) -> None:
    label = f'flm {command} on {name}'
    assert 'Traceback' not in stdout + stderr, f'{label}: traceback\n{stderr}'
    lines = [line for line in stderr.splitlines() if line.strip()]
    if status == 2:
        errors = [line for line in lines if line.startswith(f'flm {command}: error: ')]
        assert len(errors) == 1 and len(lines) == 1, f'{label}: not one error line\n{stderr}'
        assert len(errors[0]) > len(f'flm {command}: error: ') + 10, f'{label}: says nothing'
        return
    assert status == 0, f'{label}: exit status {status}\n{stdout}\n{stderr}'
    # Success is for files that hold something valid: a cut bag's whole chunks, or (replay, a
    # generic tool) another program's ROS 2 bag. A flipped byte never passes.
    assert kind in ('truncated', 'foreign_ros2') and not (command == 'analyze' and kind == 'foreign_ros2'), \
        f'{label}: accepted a {kind} file\n{stdout}\n{stderr}'
    if kind == 'truncated':
        warnings = [line for line in lines if line.startswith(f'flm {command}: warning: ')]
        assert len(warnings) == 1 and 'truncated' in warnings[0], f'{label}: no truncation warning\n{stderr}'


def _run(command: str, path: Path, env, *extra: str):
    try:
        return rosutil.run_script('flm', command, *extra, path, env=env, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        return None


def test_real_processes_print_one_line_and_never_hang(real_bag, tmp_path, ros_domain):
    cases = _cases(real_bag, tmp_path)
    chosen = list(cases)
    runs = [(command, name) for name in chosen for command in ('analyze', 'replay')]

    def run(command_and_name):
        command, name = command_and_name
        path, _ = cases[name]
        if command == 'analyze':
            return _run('analyze', path, ros_domain)
        # Each replay on a domain of its own: replays side by side on one domain see each other's
        # /clock and refuse, as a replay onto a live graph must (ci-d: "/replay publishes /clock").
        with rosutil.acquire_domain() as lease:
            env = rosutil.RosEnv(rosutil.isolation_environ(os.environ, lease.domain_id))
            return _run('replay', path, env, '--rate', '1000')

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(run, runs))
    for (command, name), result in zip(runs, results):
        assert result is not None, f'flm {command} {name}: still running after {TIMEOUT:g} s (a hang)'
        _check_outcome(command, name, cases[name][1], result.returncode, result.stdout, result.stderr)
    played = [name for (command, name), result in zip(runs, results)
              if command == 'replay' and cases[name][1] == 'truncated' and result.returncode == 0]
    assert played, 'a bag cut after its first chunks is replayed, not refused'


def test_replay_of_a_bag_spanning_months_says_so_and_stops_on_sigint(tmp_path, processes):
    path = _foreign_ros2(tmp_path / 'months.mcap', '/flm/chatter', span_s=1.0e7)
    replay = processes.start('flm', 'replay', path)
    replay.wait_for_output(r'10 messages on /flm/chatter \(10000000\.000 s at rate 1\)', timeout=60)
    time.sleep(1.0)
    assert replay.running
    replay.send_signal(signal.SIGINT)
    status = replay.wait(timeout=20)
    assert status == 130, replay.output()
    assert 'Traceback' not in replay.output()


#: When the signal comes, counted from the moment the process is ready for it (see below): at once
#: (rclpy.init, the node being built), during discovery (the first second), and while playing.
SIGNAL_DELAYS = (0.0, 0.01, 0.03, 0.06, 0.1, 0.2, 0.35, 0.6, 1.0, 1.6)
#: What a replay stopped by a signal may print on stderr, and nothing else.
_CLEAN_STOP_LINES = (r'flm replay: 10 messages on /flm/chatter \(10000000\.000 s at rate 1\)',
                     r'\[INFO\] \[[0-9.]+\] \[replay\]: replaying 10 messages on 1 topics .*',
                     r'flm replay: interrupted')


@pytest.mark.parametrize('executable', ['flm', 'replay'])
def test_replay_exits_130_without_traceback_whenever_the_signal_comes(tmp_path, processes, executable):
    """SIGINT at staggered moments from start-up to playback (and SIGTERM once): exit 130, no traceback.

    Both executables say their plan once the node is built and the graph checked (a refusal onto a
    live graph is said before anything else), so the delays count from that line and land in
    discovery and playback (``tests/nodes/test_node_signals.py`` signals nodes while they are
    built). With rclpy's own
    signal handlers one such stop in five printed a traceback (the context shut down under the
    node being built, or under the executor's wait set).
    """
    path = _foreign_ros2(tmp_path / 'months.mcap', '/flm/chatter', span_s=1.0e7)
    # --force: the plan line then comes without the 3 s watch for a live rig before it
    # (replay.LIVE_GRAPH_WAIT); the moments after it are the same either way.
    if executable == 'flm':
        argv, ready, delays = ('flm', 'replay', '--force', path), _CLEAN_STOP_LINES[0], SIGNAL_DELAYS
    else:
        argv = ('replay', '--ros-args', '-p', f'bag:={path}', '-p', 'force:=true')
        ready = _CLEAN_STOP_LINES[1]
        delays = SIGNAL_DELAYS[::2]
    signals = [signal.SIGINT] * (len(delays) - 1) + [signal.SIGTERM]

    def stop_at(delay, sig, env):
        replay = processes.start(*argv, name=f'{executable}-{sig.name}-{delay:g}s', env=env)
        replay.wait_for_output(ready, timeout=60)
        time.sleep(delay)
        assert replay.running, replay.describe()
        replay.send_signal(sig)
        status = replay.wait(timeout=20)
        label = f'{executable} stopped by {sig.name} {delay:g} s after it was ready'
        assert 'Traceback' not in replay.output(), f'{label}: traceback\n{replay.describe()}'
        assert status == 130, f'{label}: exit status {status}\n{replay.describe()}'
        other = [line for line in replay.stderr().splitlines()
                 if line.strip() and not any(re.fullmatch(p, line) for p in _CLEAN_STOP_LINES)]
        assert not other, f'{label}: unexpected output {other}\n{replay.describe()}'
        assert not replay.stdout().strip(), f'{label}: wrote on stdout\n{replay.describe()}'

    # Four at a time, each replay on a ROS domain of its own (one after the other they took 16 s,
    # mostly waiting out the delays); each delay counts from its own replay's plan line.
    with contextlib.ExitStack() as leases:
        envs = rosutil.leased_environs(leases, len(delays))
        with ThreadPoolExecutor(4) as pool:
            list(pool.map(stop_at, delays, signals, envs))
