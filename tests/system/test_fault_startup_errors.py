"""Fault: bad start-up input to every executable gives one line, exit 2, never a traceback.

Each case runs the real console script as a fresh process (``ros2 run`` runs the same wrappers):
values outside a parameter's range (rclpy's own ``InvalidParameterValueException`` included), NaN,
a missing ``--params-file``, ``ROS_DOMAIN_ID=abc`` for every executable, an unknown
``FLM_FASTDDS_TRANSPORT``, ``flm replay --rate``
below the replay node's range, ``flm param --timeout nan``, ``flm run --bag`` under a read-only
folder or naming an existing file or directory, and the recorder on a full disk. Promise: stderr
holds exactly one error line (the recorder's may follow its INFO log lines) naming the parameter or
file and the allowed range, the exit code is 2, and nothing was written where it was refused.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
from pathlib import Path

import pytest
import rosutil
from faultkit import Probe, ros_args, start_controller, start_plant

from flm_bringup import system
from flm_tools.bag import read_bag

pytestmark = pytest.mark.slow

#: (id, executable, arguments, extra environment, words the one line must contain).
_CASES = [
    ('ismc-exponent-1.5', 'ismc_node', ['--ros-args', '-p', 'exponent:=1.5'], {},
     ("'exponent'", '1.5', '(0, 1)')),
    ('ismc-switching-gain-negative', 'ismc_node', ['--ros-args', '-p', 'switching_gain:=-1.0'], {},
     ("'switching_gain'", '-1.0', '[0, 10000]')),
    ('ismc-switching-gain-nan', 'ismc_node', ['--ros-args', '-p', 'switching_gain:=.nan'], {},
     ("'switching_gain'", 'nan', 'finite', '[0, 10000]')),
    ('csmc-switching-gain-negative', 'csmc_node', ['--ros-args', '-p', 'switching_gain:=-1.0'], {},
     ("'switching_gain'", '[0, 10000]')),
    ('plant-rate-zero', 'plant_node', ['--ros-args', '-p', 'rate:=0.0'], {},
     ("'rate'", '0.0', '[1, 10000]')),
    ('plant-rate-negative', 'plant_node', ['--ros-args', '-p', 'rate:=-5.0'], {},
     ("'rate'", '-5.0', '[1, 10000]')),
    ('plant-stop-time-1e9', 'plant_node', ['--ros-args', '-p', 'stop_time:=1e9'], {},
     ("'stop_time'", '[0, 1000000]')),
    ('plant-missing-params-file', 'plant_node', ['--ros-args', '--params-file', '/nonexistent/p.yaml'],
     {}, ('--params-file', '/nonexistent/p.yaml', 'no such file')),
    ('ismc-missing-params-file', 'ismc_node', ['--ros-args', '--params-file', '/nonexistent/p.yaml'],
     {}, ('--params-file', 'no such file')),
    ('replay-node-rate', 'replay', ['--ros-args', '-p', 'bag:=/nonexistent.mcap', '-p', 'rate:=0.0001'],
     {}, ("'rate'", '0.0001', '[0.001, 1000]')),
    ('flm-replay-rate', 'flm', ['replay', '/nonexistent.mcap', '--rate', '0.0005'], {},
     ('--rate', '0.0005', '[0.001, 1000]')),
    ('flm-param-timeout-nan', 'flm', ['param', 'list', '/plant_node', '--timeout', 'nan'], {},
     ('--timeout', 'nan', '(0, 3600]')),
] + [
    (f'{exe}-domain-abc', exe, list(args), {'ROS_DOMAIN_ID': 'abc'}, ('ROS_DOMAIN_ID', "'abc'", '[0, 232]'))
    for exe, args in [
        ('plant_node', []), ('csmc_node', []), ('ismc_node', []), ('dcsmc_node', []),
        ('dismc_node', []), ('observer_node', []), ('composed_loop', []),
        ('recorder', ['--ros-args', '-p', 'bag:=/tmp/never-written.mcap']),
        ('replay', ['--ros-args', '-p', 'bag:=/nonexistent.mcap']),
        ('flm', ['param', 'list', '/plant_node']), ('live_view', []), ('rig_starter', []),
    ]
] + [
    ('flm-replay-domain-300', 'flm', ['replay', '/nonexistent.mcap'], {'ROS_DOMAIN_ID': '300'},
     ('ROS_DOMAIN_ID', "'300'", '[0, 232]')),
] + [
    (f'{exe}-fastdds-transport-shm', exe, list(args), {'FLM_FASTDDS_TRANSPORT': 'shm'},
     ('FLM_FASTDDS_TRANSPORT', "'shm'", 'udp_loopback, middleware'))
    for exe, args in [('plant_node', []), ('ismc_node', []),
                      ('recorder', ['--ros-args', '-p', 'bag:=/tmp/never-written.mcap']),
                      ('flm', ['run', '--duration', '0.1', '--bag', '/tmp/never-written.mcap'])]
]


def _one_error_line(result: subprocess.CompletedProcess) -> str:
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert 'Traceback' not in result.stderr, result.stderr
    assert len(lines) == 1, f'expected one line on stderr, got:\n{result.stderr}'
    assert ': error: ' in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize(('executable', 'args', 'extra_env', 'words'),
                         [c[1:] for c in _CASES], ids=[c[0] for c in _CASES])
def test_bad_start_up_input_is_one_line_and_exit_2(ros_domain, executable, args, extra_env, words):
    env = {**ros_domain, **extra_env}
    result = rosutil.run_script(executable, *args, env=env, timeout=60)
    line = _one_error_line(result)
    assert result.returncode == 2, (result.returncode, result.stderr)
    for word in words:
        assert word in line, f'{word!r} not in {line!r}'
    assert not Path('/tmp/never-written.mcap').exists()


@contextlib.contextmanager
def _mounted_tmpfs(path: Path, options: str):
    """A tmpfs at *path* (root only); yields False where mounting is not allowed."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        yield False
        return
    done = subprocess.run(['mount', '-t', 'tmpfs', '-o', options, 'tmpfs', os.fspath(path)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(['umount', '-l', os.fspath(path)], capture_output=True)


def test_flm_run_bag_under_a_read_only_folder_is_one_line(ros_domain, tmp_path):
    folder = tmp_path / 'readonly'
    with _mounted_tmpfs(folder, 'ro,size=1m') as mounted:
        if not mounted:  # not root: a folder without write permission does the same
            folder.chmod(0o555)
        bag = folder / 'missing' / 'run.mcap'
        result = rosutil.run_script('flm', 'run', '--duration', '0.1', '--bag', bag, env=ros_domain,
                                    timeout=120)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert 'Traceback' not in result.stderr, result.stderr
        assert result.returncode == 2, result.stderr
        assert len(lines) == 1 and lines[0].startswith('flm run: error: '), result.stderr
        assert str(bag) in lines[0]
        assert ('Read-only file system' in lines[0] or 'Permission denied' in lines[0]), lines[0]
        assert not (folder / 'missing').exists()
        if not mounted:
            folder.chmod(0o755)  # so that pytest can remove tmp_path


@pytest.mark.parametrize('kind', ['directory', 'file'])
def test_flm_run_bag_that_exists_is_one_line_and_nothing_is_written(ros_domain, tmp_path, kind):
    # A directory used to be taken as the stem of DIR.mcap, written beside it with exit 0.
    existing = tmp_path / ('runs' if kind == 'directory' else 'run.mcap')
    if kind == 'directory':
        existing.mkdir()
        (existing / 'old.mcap').write_bytes(b'old')
    else:
        existing.write_bytes(b'old')
    before = sorted(tmp_path.rglob('*'))
    result = rosutil.run_script('flm', 'run', '--duration', '0.1', '--bag', existing, env=ros_domain,
                                timeout=120)
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert 'Traceback' not in result.stderr, result.stderr
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and lines[0].startswith('flm run: error: bag '), result.stderr
    assert (f'{existing} is a directory: give the path of a new file' if kind == 'directory'
            else 'already exists (a bag is never overwritten)') in lines[0], lines[0]
    assert result.stdout == ''
    assert sorted(tmp_path.rglob('*')) == before  # no DIR.mcap, nothing else either
    assert (existing / 'old.mcap' if kind == 'directory' else existing).read_bytes() == b'old'


def test_recorder_on_a_full_disk_says_so_in_one_line_and_keeps_what_it_wrote(ros_context, processes,
                                                                             tmp_path):
    disk = tmp_path / 'disk'
    with _mounted_tmpfs(disk, 'size=512k') as mounted:
        if not mounted:
            pytest.skip('needs root to mount a small tmpfs (a full disk is made as a 512 KiB tmpfs)')
        bag = disk / 'run.mcap'
        probe = Probe(ros_context, topics=('joint_states',))
        recorder = processes.start('recorder', *ros_args(bag=str(bag), chunk_interval=0.2, sample_tap=True))
        plant = start_plant(processes, stop_time=120.0, start_paused=True, sample_tap=True)
        controller = start_controller(processes, 'ismc')
        probe.start_rig(system.rig('ismc'), [recorder, plant, controller])
        probe.wait_sim_time(0.05, timeout=120)
        # 512 KiB holds a few seconds of the rig's topics: the recorder must stop on its own.
        code = recorder.wait(timeout=240)
        stderr = recorder.stderr()
        assert 'Traceback' not in stderr, stderr
        errors = [line for line in stderr.splitlines() if not line.startswith('[')]
        assert errors == [line for line in errors if line.strip()] and len(errors) == 1, stderr
        assert errors[0].startswith(f'recorder: error: cannot write {bag}: No space left on device')
        assert code == 2
        # What it wrote before the disk filled is readable: an unbroken run of samples from the start.
        contents = read_bag(bag)
        states = [m for m in contents.messages if m.topic == '/flm/joint_states']
        assert len(states) > 100, f'only {len(states)} samples kept'
        for process in processes.processes[1:]:
            process.send_signal(signal.SIGINT)
