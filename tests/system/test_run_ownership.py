"""Layer 3: a run owns its processes, its domain and its bag, through the real ``flm run``.

Issue 13 items 1 (SIGKILL of the launcher; its nodes on UDP over the loopback, no shared
memory), 2 (two runs on one bag), 9 (split recordings) and 11
(started in the background with SIGINT ignored); issue 15 item 3 (every realtime sample from k = 0
in the bag). Each test starts ``flm`` through the ``processes`` fixture, whose token every
descendant inherits, so the run's node processes are found in /proc by that token.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import rosutil

pytest.importorskip('rclpy')

from flm_bringup.runner import sample_problems  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402
from flm_tools.bag import BagReader, decode  # noqa: E402
from flm_tools.recorder_status import split_path  # noqa: E402

pytestmark = [pytest.mark.slow]

METRICS = ('rms_error', 'max_abs_error', 'peak_voltage', 'peak_deflection', 'rms_voltage', 'chattering')
#: Wall-clock budget of one flm command on a loaded 2-core machine.
BUDGET = 900


def _ours(processes, but=()):
    return sorted(set(rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, processes.token))
                  - set(but))


def _described(pids):
    named = []
    for pid in pids:
        argv = rosutil.process_argv(pid) or [b'(gone)']
        named.append(f'{pid} {Path(argv[0].decode()).name} {b" ".join(argv[1:4]).decode()}')
    return ', '.join(named)


def _gone_within(processes, seconds):
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if not _ours(processes):
            return True
        time.sleep(0.02)
    return not _ours(processes)


def _just_released_domain():
    # Leased and given back at once: the least-recently-leased rule keeps others off it for a while.
    with rosutil.acquire_domain() as lease:
        return lease.domain_id


def _stamps(files, topic):
    """Header stamps (integer ms) of ``topic`` across ``files``, in order."""
    stamps = []
    for path in files:
        for message in BagReader(path).messages(lambda name: name == topic):
            stamp = decode(message).header.stamp
            stamps.append(round((stamp.sec * 1_000_000_000 + stamp.nanosec) / 1e6))
    return stamps


def _assert_offline(printed, duration, samples):
    offline = simulate('ismc', {'duration': duration})
    for name in METRICS:
        assert abs(printed[name] - offline.metrics[name]) <= 1e-9, name
    assert printed['samples'] == samples
    return offline


def _one_error_line(process):
    lines = [line for line in process.stderr().splitlines() if line.startswith('flm run:')]
    assert len(lines) == 1, process.describe()
    assert lines[0].startswith('flm run: error: ') and 'Traceback' not in process.stderr()
    return lines[0]


def test_sigkill_takes_the_nodes_and_the_domain_is_free_only_then(processes, tmp_path):
    domain = _just_released_domain()
    only_that = {'FLM_DOMAIN_IDS': str(domain)}
    killed_bag = tmp_path / 'killed.mcap'
    first = processes.start('flm', 'run', '--duration', '120', '--bag', killed_bag,
                            extra_env=only_that, name='killed')
    first.wait_for_output(r'ismc \[', timeout=BUDGET, stream='stderr')  # the plant is running
    nodes = _ours(processes, but=[first.pid])
    assert len(nodes) == 3, first.describe()  # recorder, plant_node, ismc_node
    recorder, = (pid for pid in nodes if rosutil.process_argv(pid)[1].endswith(b'/recorder'))
    # flm run's nodes talk as every flm node does (flm_ros_common.transport), though they inherit
    # the launcher's profile with LOCALHOST: shared memory would be added to it (found 2026-12-24).
    for pid in nodes:
        assert rosutil.shared_memory_ports(pid) == set(), _described([pid])
        assert rosutil.udp_addresses(pid) == {'127.0.0.1'}, _described([pid])
    recorder_log = Path(os.readlink(f'/proc/{recorder}/fd/2'))  # flm run's log of its stderr
    os.kill(first.pid, signal.SIGKILL)
    assert first.wait(timeout=30) == -signal.SIGKILL
    assert _gone_within(processes, 2.0), f'nodes {_described(_ours(processes))} outlived the killed flm run'
    # It finished the bag and left without tearing DDS down (the killed peers may hold its
    # shared-memory port's lock: flm_tools.recorder.main).
    said = recorder_log.read_text()
    assert f'recorder: wrote {killed_bag} (' in said and 'leaving without tearing down DDS' in said, said
    # The same single domain: leased again only now that nothing of the old run lives, and the
    # new run is the offline run sample for sample (no orphan answering, no shared bag).
    bag = tmp_path / 'next.mcap'
    second = processes.start('flm', 'run', '--duration', '1', '--bag', bag, '--json',
                             extra_env=only_that, name='next')
    assert second.wait(timeout=BUDGET) == 0, second.describe()
    printed = json.loads(second.stdout())
    assert printed['ros_domain_id'] == domain
    offline = _assert_offline(printed, 1.0, 1000)
    record = analyze_bag(bag)
    np.testing.assert_array_equal(record.states, offline.states)
    # The killed run's recorder got SIGTERM from the kernel and finished its bag.
    killed = analyze_bag(killed_bag)
    assert killed.complete and 0 < len(killed.time) < 120_000


def test_two_runs_on_one_bag(processes, tmp_path):
    bag = tmp_path / 'shared.mcap'
    runs = [processes.start('flm', 'run', '--duration', '2', '--bag', bag, '--json', name=name)
            for name in ('a', 'b')]
    codes = [run.wait(timeout=BUDGET) for run in runs]
    assert sorted(codes) == [0, 2], '\n'.join(run.describe() for run in runs)
    winner, loser = runs if codes[0] == 0 else runs[::-1]
    line = _one_error_line(loser)
    # (the pid is there once the winner has written it into the lock file, just after taking it)
    assert (f'bag {bag} is being written by another run' in line
            or f'bag {bag} already exists' in line), line
    # The first run's bag is intact and complete.
    offline = _assert_offline(json.loads(winner.stdout()), 2.0, 2000)
    record = analyze_bag(bag)
    assert sample_problems(record, 2.0) == '' and record.complete
    np.testing.assert_array_equal(record.states, offline.states)


def test_a_background_run_stops_on_sigint(processes, tmp_path):
    bag = tmp_path / 'background.mcap'
    flm = rosutil.venv_executable('flm')
    # What a shell does to `flm run ... &` in a script: SIGINT ignored, kept across exec.
    ignore = 'trap "" INT; exec "$0" "$@"'
    status = subprocess.run(['/bin/sh', '-c', ignore, 'cat', '/proc/self/status'], check=True,
                            capture_output=True, text=True).stdout
    ignored = int(next(line for line in status.splitlines() if line.startswith('SigIgn:')).split()[1], 16)
    assert ignored & (1 << (signal.SIGINT - 1)), 'the test must start flm with SIGINT ignored'
    run = processes.start('/bin/sh', '-c', ignore, flm, 'run', '--duration', '120', '--bag', bag,
                          name='background')
    run.wait_for_output(r'ismc \[', timeout=BUDGET, stream='stderr')
    os.kill(run.pid, signal.SIGINT)
    assert run.wait(timeout=120) == 130, run.describe()
    # Said once: the command's own line, not the command line's generic one after it.
    said = [line for line in run.stderr().splitlines() if 'interrupted' in line]
    assert said == [f'flm run: interrupted; every node stopped, partial bag kept: {bag}'], run.describe()
    assert not _ours(processes)
    assert analyze_bag(bag).complete


def test_a_background_run_stops_on_sigint_during_its_analysis(processes, tmp_path):
    bag = tmp_path / 'analysed.mcap'
    # stdout is a FIFO already full that nobody reads: the run can end only by the signal, after
    # its analysis has started (the result is printed once the analysis is done, and that write
    # blocks), so the signal always lands in the analysis or in the result's print after it.
    fifo = tmp_path / 'stdout.fifo'
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    writer = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
    try:
        with contextlib.suppress(BlockingIOError):
            os.write(writer, b'x' * 65536)
            while True:
                os.write(writer, b'x')
        # As a shell starts `flm run ... > FILE &` from a script: SIGINT ignored, kept across exec.
        run = processes.start('/bin/sh', '-c', 'trap "" INT; exec "$0" "$@" > "$FLM_TEST_FIFO"',
                              rosutil.venv_executable('flm'), 'run', '--duration', '1', '--bag', bag,
                              extra_env={'FLM_TEST_FIFO': os.fspath(fifo)}, name='analysed')
        run.wait_for_output(rf'flm run: 1 s of sim in .* s wall; bag {re.escape(str(bag))}',
                            timeout=BUDGET, stream='stderr')
        os.kill(run.pid, signal.SIGINT)
        assert run.wait(timeout=120) == 130, run.describe()
    finally:
        os.close(writer)
        os.close(reader)
    said = [line for line in run.stderr().splitlines() if 'interrupted' in line]
    assert said == [f'flm run: interrupted during the analysis; the bag is complete: {bag}'], run.describe()
    assert 'Traceback' not in run.stderr()
    assert not _ours(processes)
    # The bag is the whole run, untouched by the interrupt: every sample, the offline loop's.
    record = analyze_bag(bag)
    assert record.complete and sample_problems(record, 1.0) == ''
    np.testing.assert_array_equal(record.states, simulate('ismc', {'duration': 1.0}).states)


def test_every_realtime_sample_from_k0_is_in_the_bag(processes, tmp_path):
    bag = tmp_path / 'realtime.mcap'
    run = processes.start('flm', 'run', '--mode', 'realtime', '--duration', '1', '--bag', bag)
    assert run.wait(timeout=BUDGET) == 0, run.describe()
    # The plant's clock started only once the recorder had matched every per-sample topic, and
    # each sample is there once (t = 0 is published when the plant comes up paused and re-sent
    # on resume: the recorder leaves the copy out).
    for topic in ('/flm/joint_states', '/flm/measured_joint_states'):
        assert _stamps([bag], topic) == list(range(1001)), topic
    # ...and so is every step's applied voltage: state k+1's effort[0] holds step k's (0 V at
    # the run's first state, which ended no step).
    efforts = [decode(m).effort[0] for m in BagReader(bag).messages(lambda name: name == '/flm/joint_states')]
    assert len(efforts) == 1001 and efforts[0] == 0.0
    assert np.all(np.isfinite(efforts)) and np.count_nonzero(efforts[1:]) > 0
    # Commands: a realtime controller answers the newest state it holds, so one that wakes late
    # skips a state (the first after the resume too: cores that idled through the pause wake
    # slowly); the plant counted each sample it stepped without that sample's command.
    commands = set(_stamps([bag], '/flm/voltage_command'))
    assert commands and commands <= set(range(1001))
    record = analyze_bag(bag)
    counters = record.counters
    assert 1000 - len(commands & set(range(1000))) <= counters['late_commands'] + counters['missing_commands']
    # flm run's line about the bag says what is true: every state is there, the skipped ones are
    # states the controller did not answer (it said "holds 6289 of the 10000 samples ... (0
    # missing in between)" of such a bag).
    unanswered = 1000 - len(commands & set(range(1000)))
    assert record.unanswered_samples == unanswered
    warnings = [line for line in run.stderr().splitlines() if 'flm run: warning' in line]
    if unanswered:
        first = min(commands & set(range(1000))) * 1e-3
        assert warnings == [f'flm run: warning: the bag holds {1000 - unanswered} of the 1000 '
                            f'samples of [0, 1) s (first at {first:g} s): every state is in it; '
                            f'{unanswered} states the controller did not answer are not samples'], \
            run.stderr()
    else:
        assert warnings == [], run.stderr()


def test_a_split_recording_is_one_run(processes, tmp_path):
    params = tmp_path / 'split.yaml'
    params.write_text(textwrap.dedent("""\
        recorder:
          ros__parameters:
            max_size: 20000
        """))
    bag = tmp_path / 'split.mcap'
    started = time.monotonic()
    run = processes.start('flm', 'run', '--duration', '2', '--bag', bag, '--params', params, '--json')
    run.wait(timeout=BUDGET)
    assert 'did not receive the parameters' not in run.stderr()
    assert 'flm run: 2 s of sim in' in run.stderr(), run.describe()
    files = []
    while split_path(bag, len(files)).is_file():
        files.append(split_path(bag, len(files)))
    assert len(files) >= 2 and not bag.exists()
    assert list(dict.fromkeys(_stamps(files, '/flm/joint_states'))) == list(range(2001))
    assert time.monotonic() - started < BUDGET
    record = analyze_bag(files)
    assert run.returncode == 0, run.describe()
    assert sample_problems(record, 2.0) == ''
    _assert_offline(json.loads(run.stdout()), 2.0, 2000)
    # `flm analyze split_*.mcap`: the shell lists split_10 before split_2; the recorder's file
    # index in each file puts them back in order (issue 25: refused, or analysed in pieces).
    shell = sorted(files, key=str)
    assert len(files) > 10 and shell != files
    result = rosutil.run_script('flm', 'analyze', '--json', *shell, timeout=120)
    assert result.returncode == 0, result.stderr
    (analysed,) = json.loads(result.stdout)['runs']
    assert (analysed['samples'], analysed['runs_in_bag'], analysed['missing_samples']) == (2000, 1, 0)
    assert analysed['rms_error'] == record.metrics['rms_error']


def test_a_killed_composed_loop_ends_the_run_naming_it_and_the_bag_is_kept(processes, tmp_path):
    """``flm run --compose``: the loop's nodes share one process; killed, the run ends with one
    line naming that process, the recorder (a process of its own) finishes the bag of what ran."""
    bag = tmp_path / 'composed.mcap'
    run = processes.start('flm', 'run', '--compose', '--duration', '120', '--bag', bag)
    run.wait_for_output(r'ismc \[', timeout=BUDGET, stream='stderr')  # the plant is running
    nodes = _ours(processes, but=[run.pid])
    names = sorted(Path(os.fsdecode(rosutil.process_argv(pid)[1])).name for pid in nodes)
    assert names == ['composed_loop', 'recorder'], _described(nodes)
    loop, = (pid for pid in nodes if rosutil.process_argv(pid)[1].endswith(b'/composed_loop'))
    os.kill(loop, signal.SIGKILL)
    assert run.wait(timeout=120) == 2, run.describe()
    line = _one_error_line(run)
    assert line.startswith(f'flm run: error: composed_loop exited with status {-signal.SIGKILL} '
                           'during the run'), line
    assert _gone_within(processes, 2.0), _described(_ours(processes))
    record = analyze_bag(bag)
    assert record.complete and 0 < len(record.time) < 120_000
    # every sample in the bag is the offline run's
    offline = simulate('ismc', {'duration': len(record.time) / 1000})
    np.testing.assert_array_equal(record.states, offline.states)
