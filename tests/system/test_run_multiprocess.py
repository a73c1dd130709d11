"""Layer 3: ``flm run`` and ``flm table --ros`` start the real executables as processes.

Each test starts ``flm`` through the ``processes`` fixture, whose token every descendant inherits,
so "no process left" is checked by looking for that token in /proc the moment ``flm`` has exited.
``flm`` leases its own ROS domains (the lock files the fixture uses too).
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import re
import signal
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import rosutil

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from flm_bringup import system  # noqa: E402
from flm_bringup.runner import sample_problems  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_core.table3 import offline_table  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402
from flm_tools.bag import read_bag, stamp_from_cdr  # noqa: E402

pytestmark = [pytest.mark.slow]

METRICS = ('rms_error', 'max_abs_error', 'peak_voltage', 'peak_deflection', 'rms_voltage', 'chattering')
#: Wall-clock budget of one flm command on a loaded 2-core machine (lockstep runs at ~100-1000
#: samples/s there); a hang fails the test instead of the suite.
BUDGET = 900


def _left_behind(processes):
    return rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, processes.token)


def _finish(process, processes, timeout=BUDGET):
    status = process.wait(timeout=timeout)
    assert _left_behind(processes) == [], 'processes left running after flm exited'
    return status


def test_flm_run_prints_the_rms_of_flm_sim(processes, tmp_path):
    bag = tmp_path / 'run.mcap'
    run = processes.start('flm', 'run', '--controller', 'ismc', '--duration', '2', '--bag', bag, '--json')
    assert _finish(run, processes) == 0, run.describe()
    printed = json.loads(run.stdout())
    offline = simulate('ismc', {'duration': 2.0})
    for name in METRICS:
        assert abs(printed[name] - offline.metrics[name]) <= 1e-9, name
    assert printed['samples'] == 2000 and printed['controller'] == 'ismc'
    assert printed['disturbance'] is False and printed['mode'] == 'lockstep'
    # The bag alone holds the whole run, sample for sample.
    record = analyze_bag(bag)
    assert sample_problems(record, 2.0) == ''
    np.testing.assert_array_equal(record.states, offline.states)
    np.testing.assert_array_equal(record.voltage, offline.voltage)
    assert record.complete
    assert 'flm run: 2 s of sim in' in run.stderr()
    # And the 3D view of it: the rig drawn at the states of the 50 ms grid (the recorder's
    # scene_rate, 20 a sim second), each as the states say: hub turned by theta.
    states = {stamp_from_cdr(m.data): m for m in read_bag(bag).messages if m.topic == '/flm/joint_states'}
    drawings = [deserialize_message(m.data, MarkerArray) for m in read_bag(bag).messages
                if m.topic == '/flm/rig_markers']
    stamps = [d.markers[0].header.stamp.sec * 10**9 + d.markers[0].header.stamp.nanosec for d in drawings]
    assert stamps == list(range(0, 2_000_000_001, 50_000_000))
    for stamp, drawing in zip(stamps, drawings):
        theta = deserialize_message(states[stamp].data, JointState).position[0]
        hub = next(m for m in drawing.markers if m.ns == 'hub_link').pose.orientation
        assert 2 * np.arctan2(hub.z, hub.w) == pytest.approx(theta, abs=1e-12)


def test_a_lockstep_bag_holds_each_sample_once_for_any_reader(processes, tmp_path):
    """Read with the plain mcap reader (mcap_ros2's decoder, as a foreign tool would), not the
    project's de-duplicating reader: one message per stamp on every per-sample topic and /clock."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    # A re-send every 1 ms (the shortest) while the plant waits on an answer: copies for the
    # recorder to leave out on every sample the controller is slow to answer (and the answers to
    # them). How many there are depends on the machine's speed (a paused plant sends nothing, so
    # there is no start-up copy any more); the recorder's own rule is tested copy by copy in
    # tests/bag/test_bag_recorder_inprocess.py.
    params = tmp_path / 'resend.yaml'
    params.write_text('plant_node:\n  ros__parameters:\n    resend_period: 0.001\n')
    bag = tmp_path / 'once.mcap'
    run = processes.start('flm', 'run', '--duration', '1', '--bag', bag, '--params', params, '--json')
    assert _finish(run, processes) == 0, run.describe()
    stamps: dict[str, list[int]] = {}
    efforts: list[float] = []  # effort[0] of each flm/joint_states, in the bag's order
    topics: set[str] = set()
    with open(bag, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            topics.add(channel.topic)
            if schema.name == 'sensor_msgs/msg/JointState':
                stamp = decoded.header.stamp
                if channel.topic == '/flm/joint_states':
                    efforts.append(decoded.effort[0])
            elif schema.name == 'rosgraph_msgs/msg/Clock':
                stamp = decoded.clock
            else:
                continue
            stamps.setdefault(channel.topic, []).append(stamp.sec * 10**9 + stamp.nanosec)
        summary = dict(next(m.metadata for m in reader.iter_metadata() if m.name == 'flm_recorder_summary'))
    grid = [k * 1_000_000 for k in range(1001)]  # the samples of t = 0 .. 1 s
    assert system.TAP_TOPIC not in topics
    # every topic the rig publishes per sample (or every clock_decimation samples), nothing else
    # of these types: the controller's internals are not published without publish_internals
    # (the recorder wrote the first three from the plant's tap, which is not a topic of the bag)
    assert set(stamps) == {topic for node in system.rig('ismc') for topic in node.publishes
                           if topic != system.TAP_TOPIC}
    assert set(stamps) == {'/flm/joint_states', '/flm/measured_joint_states', '/flm/voltage_command',
                           '/clock'}
    assert stamps['/flm/joint_states'] == stamps['/flm/measured_joint_states'] == grid
    # flm run waits for an answer to every step; the answer to the final state may come in too
    assert stamps['/flm/voltage_command'] in (grid, grid[:-1])
    # /clock is recorded from its discovery on (not awaited as the data topics are): a stretch of
    # every 10th sample of the grid (clock_decimation's default) up to the stop at 1 s, each
    # stamp once
    clock = stamps['/clock']
    assert clock and clock[-1] == grid[-1] and clock[0] % 10_000_000 == 0
    assert clock == grid[clock[0] // 1_000_000::10]
    # The run is the offline run all the same (a re-send carries the same reading): each state
    # carries the voltage applied over the step that ended at it, 0 at the first.
    offline = simulate('ismc', {'duration': 1.0})
    assert efforts == [0.0] + offline.voltage.tolist()
    # Whatever copies came were told apart: not one written, none taken for a second writer.
    assert int(summary['duplicate_stamps']) == 0, summary
    printed = json.loads(run.stdout())
    for name in METRICS:
        assert abs(printed[name] - offline.metrics[name]) <= 1e-9, name


def _one_error_line(process, command='flm run'):
    lines = [line for line in process.stderr().splitlines() if line.startswith(f'{command}:')]
    assert len(lines) == 1, process.describe()
    assert lines[0].startswith(f'{command}: error: ')
    assert 'Traceback' not in process.stderr()
    return lines[0]


def test_flm_run_node_failing_to_start(processes, tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text(textwrap.dedent("""\
        ismc_node:
          ros__parameters:
            switching_gain: -1.0
        """))
    bag = tmp_path / 'never.mcap'
    run = processes.start('flm', 'run', '--duration', '1', '--bag', bag, '--params', params)
    assert _finish(run, processes) == 2, run.describe()
    line = _one_error_line(run)
    # Checked against the node's spec before any process starts (the node would refuse it too).
    assert f'parameter file {params}: ismc_node: ' in line
    assert 'switching_gain' in line and '-1' in line
    assert not bag.exists(), 'a bag without a single sample is not left behind'


def test_flm_run_type_mismatch_is_one_line_too(processes, tmp_path):
    params = tmp_path / 'str.yaml'
    params.write_text('plant_node:\n  ros__parameters:\n    rate: fast\n')  # a string for a double
    run = processes.start('flm', 'run', '--duration', '1', '--bag', tmp_path / 'b.mcap', '--params', params)
    assert _finish(run, processes) == 2, run.describe()
    line = _one_error_line(run)
    # Caught before anything starts: rcl would keep config/plant_node.yaml's 1000.0 silently.
    assert f"parameter file {params}: plant_node: parameter 'rate' = 'fast' must be a number" in line
    assert not (tmp_path / 'b.mcap').exists()


def test_flm_run_takes_an_integer_for_a_float_parameter(processes, tmp_path):
    params = tmp_path / 'int.yaml'
    params.write_text('plant_node:\n  ros__parameters:\n    rate: 500\n')  # what people write
    run = processes.start('flm', 'run', '--duration', '1', '--bag', tmp_path / 'b.mcap', '--params', params)
    assert _finish(run, processes) == 0, run.describe()
    assert 'at 500 Hz' in run.stdout() and '500 samples' in run.stdout()


def test_flm_run_unknown_parameter_starts_nothing(processes, tmp_path):
    params = tmp_path / 'typo.yaml'
    params.write_text('plant_node:\n  ros__parameters:\n    stop_tim: 1.0\n')
    run = processes.start('flm', 'run', '--duration', '1', '--bag', tmp_path / 'b.mcap', '--params', params)
    assert _finish(run, processes, timeout=120) == 2, run.describe()
    line = _one_error_line(run)
    assert line.endswith(f"parameter file {params}: plant_node has no parameter 'stop_tim'")
    assert not (tmp_path / 'b.mcap').exists()


def test_flm_table_ros_writes_bags_figures_and_report(processes, tmp_path):
    out = tmp_path / 'runs' / 'short'
    table = processes.start('flm', 'table', '--ros', '--out', out, '--duration', '0.5', '--json')
    assert _finish(table, processes) == 0, table.describe()
    printed = json.loads(table.stdout())
    offline = offline_table(0.5)
    assert printed['source'] == 'ros' and printed['horizon'] == 0.5
    for ours, expected in zip(printed['rows'], offline.rows):
        assert (ours['controller'], ours['disturbance']) == (expected.controller, expected.disturbance)
        assert abs(ours['rms_error'] - expected.rms_error) <= 1e-9
        assert ours['paper_rms'] == expected.paper_rms
    stems = [f'{c}_{d}' for c in ('csmc', 'ismc') for d in ('nominal', 'disturbance')]
    for stem in stems:
        assert sample_problems(analyze_bag(out / f'{stem}.mcap'), 0.5) == ''
    pngs = sorted(p.name for p in (out / 'figures').glob('*.png'))
    assert len(pngs) == 16
    report = (out / 'report.md').read_text()
    for png in pngs:
        assert f'](figures/{png})' in report
    assert '| C-SMC | without |' in report and '| I-SMC | with |' in report
    assert 'largest difference' in report
    # Composed, as a batch runs by default: the same bags from the loop in one process.
    assert ('two processes, the recorder and composed_loop (plant_node and csmc_node or ismc_node '
            'in one process' in ' '.join(report.split()))
    # The watchdog the nodes used, from the bags, and what the config file sets (issue 13 item 11).
    assert ('command_timeout, was 10 s for this batch run; config/plant_node.yaml sets 2 s'
            in ' '.join(report.split()))
    assert json.loads((out / 'table3.json').read_text())['source'] == 'ros'
    # Progress went to stderr, one line per tenth of each case without a terminal.
    assert '[4/4] I-SMC with disturbance [' in table.stderr()


def test_ctrl_c_keeps_the_completed_bags(processes, tmp_path):
    out = tmp_path / 'interrupted'
    table = processes.start('flm', 'table', '--ros', '--out', out, '--duration', '0.5')
    table.wait_for_output(r'\[1/4\] C-SMC without disturbance: 0\.5 s of sim in', timeout=BUDGET,
                          stream='stderr')
    table.send_signal(signal.SIGINT)
    assert _finish(table, processes, timeout=120) == 130, table.describe()
    err = table.stderr()
    assert 'flm table: interrupted; every node stopped; 1 complete bag(s) kept: ' in err
    assert err.count('flm table: interrupted') == 1, err  # said once, not again by the command line
    assert str(out / 'csmc_nominal.mcap') in err
    assert sample_problems(analyze_bag(out / 'csmc_nominal.mcap'), 0.5) == ''
    assert not (out / 'report.md').exists()
    assert 'Traceback' not in err


def _read_fifo(reader, until, deadline):
    """Bytes read from the non-blocking ``reader`` until ``until`` matches them (or EOF)."""
    data = b''
    while (until is None or not re.search(until, data)) and time.monotonic() < deadline:
        try:
            chunk = os.read(reader, 65536)
        except BlockingIOError:
            time.sleep(0.05)
            continue
        if not chunk:
            return data
        data += chunk.replace(b'\0', b'')
    return data


def test_a_background_table_stops_on_sigint_between_cases(processes, tmp_path):
    # As a shell starts `flm table ... 2> FIFO &` from a script: SIGINT ignored, kept across exec.
    # Between two cases (and while a case's bag is analysed) run_system had given back that
    # ignored handler, so a SIGINT there was lost and the table ran on to exit 0.
    out = tmp_path / 'background'
    fifo = tmp_path / 'stderr.fifo'
    os.mkfifo(fifo)
    reader = os.open(fifo, os.O_RDONLY | os.O_NONBLOCK)
    filler = os.open(fifo, os.O_WRONLY | os.O_NONBLOCK)
    deadline = time.monotonic() + BUDGET
    try:
        table = processes.start('/bin/sh', '-c', 'trap "" INT; exec "$0" "$@" 2> "$FLM_TEST_FIFO"',
                                rosutil.venv_executable('flm'), 'table', '--ros', '--out', out,
                                '--duration', '0.5', extra_env={'FLM_TEST_FIFO': os.fspath(fifo)},
                                name='background_table')
        err = _read_fifo(reader, rb'\[1/4\] C-SMC without disturbance \[#{30}\]', deadline)
        # Case 1 has run its horizon: flm's next write on stderr is the line saying the case is
        # done, once its nodes are stopped and its bag analysed, outside run_system. A full pipe
        # holds flm in that write; the signal then lands after case 1, before case 2 starts.
        with contextlib.suppress(BlockingIOError):
            while True:
                os.write(filler, b'\0' * 4096)
        os.close(filler)
        filler = None
        write = {'x86_64': 1, 'aarch64': 64}[platform.machine()]
        syscall = Path(f'/proc/{table.pid}/syscall')
        while not syscall.read_text().startswith(f'{write} 0x2 '):
            assert table.returncode is None and time.monotonic() < deadline, err.decode()
            time.sleep(0.05)
        os.kill(table.pid, signal.SIGINT)
        err = (err + _read_fifo(reader, None, deadline)).decode(errors='replace')
        status = _finish(table, processes, timeout=120)
    finally:
        os.close(reader)
        if filler is not None:
            os.close(filler)
    assert status == 130, err
    said = [line for line in err.splitlines() if 'interrupted' in line]
    assert said == ['flm table: interrupted; every node stopped; 1 complete bag(s) kept: '
                    f"{out / 'csmc_nominal.mcap'}"], err
    assert sorted(path.name for path in out.glob('*.mcap')) == ['csmc_nominal.mcap']
    assert sample_problems(analyze_bag(out / 'csmc_nominal.mcap'), 0.5) == ''
    assert 'Traceback' not in err
