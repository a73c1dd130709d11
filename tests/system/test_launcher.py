"""The launcher's modules without a ROS graph: parameter files, domains, executables, argv, stopping."""

from __future__ import annotations

import io
import os
import signal
import sys
import textwrap
import threading
import time
import types
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from flm_bringup import domains, errors, executables, params, processes, runner, tables
from flm_ros_common.scheduling import RIG_REALTIME_PRIORITY


def _write(path: Path, text: str) -> Path:
    path.write_text(textwrap.dedent(text))
    return path


# -- parameter files ---------------------------------------------------------------------------

def test_params_file_names_are_checked_per_node(tmp_path):
    pytest.importorskip('rclpy')
    good = _write(tmp_path / 'good.yaml', """\
        /**:
          ros__parameters:
            use_sim_time: false
        plant_node:
          ros__parameters:
            disturbance:
              enabled: true
            amplifier.voltage_limit: 10.0
        csmc_node:
          ros__parameters:
            switching_gain: 8.0
        ismc_node:
          ros__parameters:
            reference: {type: step}
        """)
    sections = params.check_params_file(good, ('recorder', 'plant_node', 'ismc_node'))
    assert sections['plant_node'] == {'disturbance.enabled': True, 'amplifier.voltage_limit': 10.0}
    assert sections['ismc_node'] == {'reference.type': 'step'}


@pytest.mark.parametrize('text, message', [
    ('plant_node:\n  ros__parameters:\n    stop_tim: 1.0\n', "plant_node has no parameter 'stop_tim'"),
    ('ismc_node:\n  ros__parameters:\n    disturbance.enabled: true\n',
     "ismc_node has no parameter 'disturbance.enabled'"),
    ('/**:\n  ros__parameters:\n    swiching_gain: 8.0\n',
     "recorder or plant_node or ismc_node has no parameter 'swiching_gain'"),
    ('ismc_nod:\n  ros__parameters:\n    lambda: 3.0\n', "section 'ismc_nod' is not a node of this run"),
    ('plant_node:\n  stop_time: 1.0\n', "section 'plant_node' needs a ros__parameters: mapping"),
    ('plant_node: [1, 2\n', 'is not valid YAML (line 2)'),
    ('- 1\n- 2\n', 'must map node names to'),
], ids=['plant-typo', 'wrong-node', 'wildcard-typo', 'unknown-node', 'no-ros-parameters', 'bad-yaml',
        'not-a-mapping'])
def test_bad_params_files_are_refused_with_one_line(tmp_path, text, message):
    pytest.importorskip('rclpy')
    path = _write(tmp_path / 'bad.yaml', text)
    with pytest.raises(errors.RunError) as error:
        params.check_params_file(path, ('recorder', 'plant_node', 'ismc_node'))
    assert message in str(error.value)
    assert '\n' not in str(error.value)


def test_missing_params_file(tmp_path):
    with pytest.raises(errors.RunError, match=r'cannot read parameter file .*nothere.yaml'):
        params.load_params_file(tmp_path / 'nothere.yaml')


# -- domains -----------------------------------------------------------------------------------

@pytest.mark.parametrize('text, ids', [('', domains.DOMAIN_IDS), ('180-182', (180, 181, 182)),
                                       ('5,7, 9-10', (5, 7, 9, 10))])
def test_domain_ids_from_environ(text, ids):
    assert processes.domain_ids_from_environ({'FLM_DOMAIN_IDS': text}) == ids


@pytest.mark.parametrize('text', ['abc', '0-3', '230-240', '5-'])
def test_domain_ids_from_environ_refuses_bad_text(text):
    with pytest.raises(errors.RunError, match='FLM_DOMAIN_IDS'):
        processes.domain_ids_from_environ({'FLM_DOMAIN_IDS': text})


def test_domain_leases_are_exclusive(tmp_path):
    with processes.acquire_domain((40, 41), tmp_path) as first:
        with processes.acquire_domain((40, 41), tmp_path) as second:
            assert {first.domain_id, second.domain_id} == {40, 41}
            with pytest.raises(errors.RunError, match='no free ROS_DOMAIN_ID'):
                processes.acquire_domain((40, 41), tmp_path)
    assert not first.held and not second.held
    with processes.acquire_domain((40,), tmp_path) as again:
        assert again.domain_id == 40


# -- executables and argv ------------------------------------------------------------------------

def test_find_executable_prefers_our_console_script(tmp_path, monkeypatch):
    fake_bin = tmp_path / 'venv' / 'bin'
    fake_bin.mkdir(parents=True)
    python = fake_bin / 'python'
    python.symlink_to(sys.executable)
    namesake = fake_bin / 'recorder'
    _write(namesake, '#!/bin/sh\necho a sound recorder\n')
    namesake.chmod(0o755)
    monkeypatch.setattr(sys, 'executable', str(python))
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'none'))
    monkeypatch.setattr(sys, 'prefix', str(tmp_path / 'none'))
    # A namesake that is not ours is skipped: the module is run with this interpreter instead.
    assert executables.find_executable('recorder') == [str(python), '-m', 'flm_tools.recorder']
    _write(namesake, '#!/x/python\nimport sys\nfrom flm_tools.recorder import main\n')
    assert executables.find_executable('recorder') == [str(namesake)]
    # colcon layout: <prefix>/lib/<package>/<exe>
    namesake.unlink()
    lib = tmp_path / 'install' / 'lib' / 'flm_plant'
    lib.mkdir(parents=True)
    (lib / 'plant_node').write_text('#!/bin/sh\n')
    (lib / 'plant_node').chmod(0o755)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path / 'install'))
    assert executables.find_executable('plant_node') == [str(lib / 'plant_node')]
    with pytest.raises(errors.RunError, match='unknown node executable'):
        executables.find_executable('talker')


def test_node_argv_applies_the_options_after_the_files(tmp_path, monkeypatch):
    monkeypatch.setattr(runner, 'find_executable', lambda name: [f'/bin/{name}'])
    extra = _write(tmp_path / 'extra.yaml', 'plant_node:\n  ros__parameters:\n    stop_time: 9.0\n')
    spec = runner.RunSpec('csmc', 2.5, tmp_path / 'a.mcap', disturbance=True, mode='realtime',
                        params_file=extra)
    plant = runner._node_argv(spec, 'plant_node')
    assert plant[:2] == ['/bin/plant_node', '--ros-args']
    files = [plant[i + 1] for i, a in enumerate(plant) if a == '--params-file']
    assert files == [str(params.config_file('plant_node.yaml')), str(extra)]
    overrides = [plant[i + 1] for i, a in enumerate(plant) if a == '-p']
    # in real time the loop nodes run under SCHED_FIFO (flm_ros_common.scheduling)
    assert RIG_REALTIME_PRIORITY == 50
    # and a recorded rig's plant hands its samples to the recorder (flm_ros_common.sample_tap)
    assert overrides == ['stop_time:=2.5', 'start_paused:=true', 'mode:=realtime',
                         'disturbance.enabled:=true', 'realtime_priority:=50', 'sample_tap:=true']
    # rcl applies them in order: every -p comes after every file.
    assert max(i for i, a in enumerate(plant) if a == '--params-file') < plant.index('-p')
    recorder = runner._node_argv(spec, 'recorder')
    assert recorder[-4:] == ['-p', f'bag:={tmp_path / "a.mcap"}', '-p', 'sample_tap:=true']
    controller = runner._node_argv(spec, 'csmc_node')
    assert [controller[i + 1] for i, a in enumerate(controller) if a == '-p'] == ['realtime_priority:=50']
    assert str(params.config_file('csmc_node.yaml')) in controller
    # in lockstep the controller's parameters are its files' alone
    lockstep = runner._node_argv(runner.RunSpec('csmc', 2.5, tmp_path / 'd.mcap'), 'csmc_node')
    assert '-p' not in lockstep and str(params.config_file('csmc_node.yaml')) in lockstep
    timed = runner._node_argv(runner.RunSpec('ismc', 1.0, tmp_path / 'c.mcap',
                                         plant_parameters={'command_timeout': 10.0}), 'plant_node')
    assert timed[-4:] == ['-p', 'command_timeout:=10.0', '-p', 'sample_tap:=true']
    # Unset options are left to the files.
    quiet = runner._node_argv(runner.RunSpec('ismc', 1.0, tmp_path / 'b.mcap'), 'plant_node')
    assert [quiet[i + 1] for i, a in enumerate(quiet) if a == '-p'] == ['stop_time:=1.0',
                                                                         'start_paused:=true',
                                                                         'sample_tap:=true']


def test_a_composed_process_gives_each_node_its_own_overrides(tmp_path, monkeypatch):
    """One process, several nodes: a ``-p`` would reach all of them (the plant's true model and the
    controller's nominal one share names), so their overrides go in a file keyed by node name."""
    import yaml

    monkeypatch.setattr(runner, 'find_executable', lambda name: [f'/bin/{name}'])
    spec = runner.RunSpec('csmc', 2.5, tmp_path / 'a.mcap', mode='realtime', compose=True,
                          node_parameters={'plant_node': {'mass': 0.2},
                                           'csmc_node': {'mass': 0.1, 'law': 'y', 'label': '1e3'}})
    recorder, loop = runner._processes(spec)
    assert runner._process_argv(recorder) == runner._node_argv(spec, 'recorder')
    path = runner._overrides_file(loop, tmp_path)
    assert path == tmp_path / 'composed_loop.params.yaml'
    argv = runner._process_argv(loop, path)
    assert argv[:4] == ['/bin/composed_loop', '--controller', 'csmc', '--ros-args']
    assert '-p' not in argv
    files = [argv[i + 1] for i, a in enumerate(argv) if a == '--params-file']
    assert files == [str(params.config_file('plant_node.yaml')),
                     str(params.config_file('csmc_node.yaml')), str(path)]  # the overrides last
    assert yaml.safe_load(path.read_text()) == {
        'plant_node': {'ros__parameters': {'stop_time': 2.5, 'start_paused': True, 'mode': 'realtime',
                                           'realtime_priority': 50, 'mass': 0.2, 'sample_tap': True}},
        'csmc_node': {'ros__parameters': {'realtime_priority': 50, 'mass': 0.1, 'law': 'y',
                                          'label': '1e3'}}}
    # every string quoted: rcl takes an unquoted y for a bool and 1e3 for a double
    assert "law: 'y'" in path.read_text() and "label: '1e3'" in path.read_text()
    assert "mode: 'realtime'" in path.read_text() and 'mass: 0.1' in path.read_text()
    with pytest.raises(ValueError, match='give their file'):
        runner._process_argv(loop)  # its nodes' overrides would be lost
    blocked = tmp_path / 'a_file'
    blocked.write_text('')
    with pytest.raises(errors.RunError, match='cannot write the parameters of composed_loop to '):
        runner._overrides_file(loop, blocked / 'logs')
    # a process of one node takes its overrides on the command line, and writes no file
    assert runner._overrides_file(recorder, tmp_path / 'none') is None


# -- stopping ------------------------------------------------------------------------------------

STUBBORN = textwrap.dedent("""\
    import signal, sys, time
    ignore = sys.argv[1].split(',')
    for name in ignore:
        if name:
            signal.signal(getattr(signal, name), lambda *a: print('ignored', a[0], flush=True))
    print('ready', flush=True)
    while True:
        time.sleep(0.05)
    """)


def _stubborn(tmp_path, name, ignore):
    tmp_path.mkdir(parents=True, exist_ok=True)
    script = tmp_path / 'stubborn.py'
    script.write_text(STUBBORN)
    process = processes.NodeProcess(name, [sys.executable, str(script), ignore], dict(os.environ),
                               tmp_path / 'logs')
    deadline = time.monotonic() + 30
    while 'ready' not in process.output():
        assert time.monotonic() < deadline and process.returncode is None, process.output()
        time.sleep(0.05)
    return process


@pytest.mark.parametrize('ignore, signals, status', [
    ('', ['SIGINT'], -signal.SIGINT),  # an uncaught KeyboardInterrupt ends Python by SIGINT
    ('SIGINT', ['SIGINT', 'SIGTERM'], -signal.SIGTERM),
    ('SIGINT,SIGTERM', ['SIGINT', 'SIGTERM', 'SIGKILL'], -signal.SIGKILL),
], ids=['sigint', 'needs-sigterm', 'needs-sigkill'])
def test_stop_escalates_and_says_so(tmp_path, capsys, ignore, signals, status):
    process = _stubborn(tmp_path, 'stubborn_node', ignore)
    assert process.stop(sigint_timeout=1.0, sigterm_timeout=1.0, label='flm test') == status
    assert process.stop_signals == signals
    err = capsys.readouterr().err
    if len(signals) > 1:
        assert 'flm test: stubborn_node did not stop 1 s after SIGINT: sending SIGTERM' in err
    if len(signals) > 2:
        assert 'flm test: stubborn_node did not stop 1 s after SIGTERM: sending SIGKILL' in err
    if len(signals) == 1:
        assert err == ''


def test_stop_processes_stops_them_together(tmp_path):
    first = _stubborn(tmp_path / 'a', 'a', 'SIGINT')
    second = _stubborn(tmp_path / 'b', 'b', 'SIGINT')
    started = time.monotonic()
    processes.stop_processes([first, second], sigint_timeout=2.0, sigterm_timeout=2.0, label='t')
    # Both got SIGINT at once and waited out the same 2 s, not 2 s each.
    assert time.monotonic() - started < 3.9
    assert first.stop_signals == second.stop_signals == ['SIGINT', 'SIGTERM']


def test_failure_line_prefers_the_error_line(tmp_path):
    process = processes.NodeProcess('n', [sys.executable, '-c', (
        "import sys; print('[INFO] [1] [n]: hello', file=sys.stderr); "
        "print('n: error: parameter x = 1 is outside [2, 3]'); sys.exit(2)")], dict(os.environ), tmp_path)
    assert process.popen.wait(timeout=30) == 2
    assert process.failure_line() == 'n: error: parameter x = 1 is outside [2, 3]'


# -- progress, output directory, sample check -------------------------------------------------------

def test_progress_bar_without_a_terminal_prints_a_line_per_tenth():
    stream = io.StringIO()
    bar = runner.ProgressBar(stream, width=10)
    for k in range(101):
        bar.update('[1/4] C-SMC', k * 0.3, 30.0, k * 0.1)
    bar.done('finished')
    lines = stream.getvalue().splitlines()
    assert len(lines) == 12
    assert lines[0].startswith('[1/4] C-SMC [..........]   0.00/30 s sim')
    assert lines[10].startswith('[1/4] C-SMC [##########]  30.00/30 s sim   10.0 s wall  (3.00x)')
    assert lines[-1] == 'finished'


def test_the_bar_is_full_only_at_the_end_of_the_horizon():
    # flm table's tests (and a user) read a full bar as 'the case has run': 29.9 of 30 s is not.
    stream = io.StringIO()
    bar = runner.ProgressBar(stream, width=30)
    bar.update('[1/4] C-SMC', 29.9, 30.0, 5.0)
    bar.update('[1/4] C-SMC', 30.0, 30.0, 5.1)
    first, last = stream.getvalue().splitlines()
    assert first.startswith('[1/4] C-SMC [' + '#' * 29 + '.]  29.90/30 s sim'), first
    assert last.startswith('[1/4] C-SMC [' + '#' * 30 + ']  30.00/30 s sim'), last


def test_prepare_out_dir_moves_old_results_aside(tmp_path):
    out = tmp_path / 'runs' / 'latest'
    assert tables.prepare_out_dir(out) is None and out.is_dir()
    (out / 'report.md').write_text('old')
    moved = tables.prepare_out_dir(out)
    assert moved.parent == out.parent and moved.name.startswith('latest-')
    assert (moved / 'report.md').read_text() == 'old'
    assert out.is_dir() and not any(out.iterdir())
    (tmp_path / 'file').write_text('x')
    with pytest.raises(errors.RunError, match='is not a directory'):
        tables.prepare_out_dir(tmp_path / 'file')


def test_sample_problems():
    def record(time, leading=0, missing=0, incomplete=0, unanswered=0):
        return SimpleNamespace(time=np.asarray(time), settings={'rate': 1000.0},
                               missing_samples=missing, leading_missing_samples=leading,
                               incomplete_samples=incomplete, unanswered_samples=unanswered)

    assert runner.sample_problems(record(np.arange(2000) * 1e-3), 2.0) == ''
    assert runner.sample_problems(record(np.arange(83, 2000) * 1e-3, leading=83), 2.0) == (
        'holds 1917 of the 2000 samples of [0, 2) s (first at 0.083 s): 83 states are missing '
        '(the first 83, 0 in between)')
    kept = np.setdiff1d(np.arange(1990), [500, 501]) * 1e-3
    assert runner.sample_problems(record(kept, missing=2), 2.0) == (
        'holds 1988 of the 2000 samples of [0, 2) s (first at 0 s): 12 states are missing '
        '(2 in between, 10 after the last)')
    # Every state in the bag, 700 not answered by a realtime controller, 5 without a voltage.
    assert runner.sample_problems(record(np.arange(1295) * 1e-3, incomplete=705, unanswered=700),
                                2.0) == (
        'holds 1295 of the 2000 samples of [0, 2) s (first at 0 s): every state is in it; 700 '
        'states the controller did not answer are not samples; 5 states without their applied '
        'voltage are not samples')
    assert 'holds 0 of the 2000' in runner.sample_problems(record([]), 2.0)


def test_run_refuses_an_existing_bag_before_starting_anything(tmp_path):
    bag = tmp_path / 'old.mcap'
    bag.write_bytes(b'precious')
    with pytest.raises(errors.RunError, match='already exists'):
        runner.run_system(runner.RunSpec('ismc', 1.0, bag))
    assert bag.read_bytes() == b'precious'
    with pytest.raises(errors.RunError, match='positive number'):
        runner.run_system(runner.RunSpec('ismc', float('nan'), tmp_path / 'new.mcap'))


def test_sigterm_becomes_keyboard_interrupt_inside_the_block():
    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt, match='SIGTERM'):
        with processes.terminate_as_interrupt():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) is previous


def test_a_ctrl_c_while_the_nodes_stop_waits_for_them_and_is_not_lost(capsys):
    # A finished run's nodes being stopped: the Ctrl-C says to wait, the stop goes on, and the
    # interrupt comes once they are stopped (a swallowed one let `flm table` run its next case).
    previous = signal.getsignal(signal.SIGINT)
    stopped = []
    with pytest.raises(KeyboardInterrupt):
        with processes.patient_interrupts('flm run'):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
            stopped.append(True)
    assert stopped == [True]
    assert capsys.readouterr().err == 'flm run: stopping the nodes, please wait\n'
    assert signal.getsignal(signal.SIGINT) is previous
    # Without a Ctrl-C nothing is raised; an error on its way out stays that error.
    with processes.patient_interrupts('flm run'):
        pass
    with pytest.raises(RuntimeError, match='the stop failed'):
        with processes.patient_interrupts('flm run'):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
            raise RuntimeError('the stop failed')


# -- flm table --extended --ros: observer runs, the recorder wait, reruns ---------------------------

def test_observer_run_argv(tmp_path, monkeypatch):
    from flm_core.extended import VARIANTS

    monkeypatch.setattr(runner, 'find_executable', lambda name: [f'/bin/{name}'])
    variant = next(v for v in VARIANTS if v.controller == 'dismc')
    parameters = tables.node_parameters(variant, 'kalman')
    spec = runner.RunSpec('dismc', 2.0, tmp_path / 'a.mcap', mode='lockstep', observer=True,
                        node_parameters=parameters, plant_parameters={'command_timeout': 10.0})
    assert spec.nodes == ('recorder', 'plant_node', 'observer_node', 'dismc_node')
    assert spec.state_topic == '/flm/observer/joint_states'

    def overrides(argv):
        return [argv[i + 1] for i, a in enumerate(argv) if a == '-p']

    def files(argv):
        return [argv[i + 1] for i, a in enumerate(argv) if a == '--params-file']

    plant = runner._node_argv(spec, 'plant_node')
    assert files(plant) == [str(params.config_file('plant_node.yaml'))]
    given = overrides(plant)
    assert given[:4] == ['stop_time:=2.0', 'start_paused:=true', 'mode:=lockstep',
                         'command_timeout:=10.0']
    # The row's values after the run's: the config file's paper values are all overridden.
    for expected in ('preset:=bench', 'encoder.counts_per_rev:=4096', 'rate:=1000.0',
                     'initial_state:=[0.1, 0.0, 0.0, 0.0]', 'uncertainty.k_stiff:=1.2',
                     'disturbance.enabled:=true', 'amplifier.voltage_limit:=10.0'):
        assert expected in given
    assert given[-1] == 'sample_tap:=true'  # last: a recorded rig's readiness needs the tap
    assert len(given) == 5 + len(parameters['plant_node'])
    # Every node reads its config file, then the row's values.
    observer = runner._node_argv(spec, 'observer_node')
    assert files(observer) == [str(params.config_file('observer_node.yaml'))]
    assert 'observer.type:=kalman' in overrides(observer)
    assert 'observer.process_noise:=[0.001, 0.001]' in overrides(observer)
    controller = runner._node_argv(spec, 'dismc_node')
    assert files(controller) == [str(params.config_file('dismc_node.yaml'))]
    assert overrides(controller)[0] == 'state_topic:=flm/observer/joint_states'
    assert 'lambda:=10.0' in overrides(controller) and 'switching:=boundary_layer' in overrides(controller)
    # Without an observer the controller reads the true state; csmc still gets its config file.
    plain = runner.RunSpec('csmc', 1.0, tmp_path / 'b.mcap')
    assert plain.nodes == ('recorder', 'plant_node', 'csmc_node')
    assert plain.state_topic == '/flm/joint_states'
    assert runner._plant_rate(plain) == 1000.0
    assert runner._plant_rate(spec) == 1000.0


def test_the_link_damping_and_observer_nodes_are_known():
    pytest.importorskip('rclpy')
    for node in ('dcsmc_node', 'dismc_node'):
        names = params.node_parameter_names(node)
        assert {'damping.link_damping', 'state_topic', 'switching_gain'} <= names
    assert {'observer.type', 'rate', 'j_eq'} <= params.node_parameter_names('observer_node')
    assert 'damping.link_damping' not in params.node_parameter_names('ismc_node')


def _diagnostics_bag(path, reports):
    diagnostic_msgs = pytest.importorskip('diagnostic_msgs.msg')
    from flm_tools.bag import BagWriter

    with BagWriter(path) as writer:
        for index, (name, values) in enumerate(reports):
            status = diagnostic_msgs.DiagnosticStatus(name=name, values=[
                diagnostic_msgs.KeyValue(key=k, value=str(v)) for k, v in values.items()])
            writer.write_message('/diagnostics', diagnostic_msgs.DiagnosticArray(status=[status]),
                                 1_000_000 * (index + 1))
    return path


CLEAN = {'samples': 2000, 'duplicates': 3, 'missing_voltages': 0, 'bad_measurements': 0,
         'irregular_samples': 0, 'resets': 0}


def test_observer_problems_come_from_its_last_report(tmp_path):
    fine = _diagnostics_bag(tmp_path / 'fine.mcap', [
        ('observer_node: observer', {**CLEAN, 'missing_voltages': 0}),
        ('plant_node: plant', {'watchdog_trips': 0}),
        ('observer_node: observer', CLEAN)])
    assert tables.observer_problems(fine) == ''  # re-sent samples (duplicates) are normal
    missed = _diagnostics_bag(tmp_path / 'missed.mcap', [
        ('observer_node: observer', CLEAN),
        ('observer_node: observer', {**CLEAN, 'missing_voltages': 1, 'irregular_samples': 2})])
    assert tables.observer_problems(missed) == ('shows observer_node missing_voltages = 1, '
                                              'irregular_samples = 2')
    silent = _diagnostics_bag(tmp_path / 'silent.mcap', [('plant_node: plant', {'watchdog_trips': 0})])
    assert tables.observer_problems(silent) == 'holds no /diagnostics report of observer_node'
    (tmp_path / 'junk.mcap').write_bytes(b'not a bag')
    with pytest.raises(errors.RunError, match='cannot read'):
        tables.observer_problems(tmp_path / 'junk.mcap')


class _FakeMonitor:
    """Recorder statuses as the graph monitor collects them: a settled count, messages arriving late."""

    def __init__(self, held_by_spin, reported_by_spin=()):
        # An old report: the count has not grown over the last second (settled).
        self.status_history = [(time.monotonic() - 2.0, 6000)]
        self.status = types.SimpleNamespace(topic_samples={}, reported_sim_time={})
        self._held = list(held_by_spin)
        self._reported = list(reported_by_spin)
        self.spins = 0

    def spin(self):
        self.spins += 1
        self.status_history.append((time.monotonic(), 6000 + self.spins))  # settled: +1 a report
        if self._held:
            self.status.topic_samples = self._held.pop(0)
        if self._reported:
            self.status.reported_sim_time = self._reported.pop(0)


STATES, COMMANDS = '/flm/joint_states', '/flm/voltage_command'


def test_recorder_wait_goes_on_until_every_expected_sample_is_in(tmp_path, capsys):
    # A reliable sample lost on the way comes back with the writer's next heartbeat: the count
    # settles first, the last states arrive later.
    expected = {STATES: 1001, COMMANDS: 1000}
    monitor = _FakeMonitor([{STATES: 880, COMMANDS: 1000}] * 4 + [{STATES: 1001, COMMANDS: 1000}])
    runner._wait_for_recorder(monitor, [], tmp_path, 'flm table', timeout=10.0, expected=expected)
    assert monitor.spins == 5
    assert capsys.readouterr().err == ''
    # Every state in but not every command (a recorder starved of CPU sends no report for a
    # second, which looked settled): still waiting.
    monitor = _FakeMonitor([{STATES: 1001, COMMANDS: 750}] * 3 + [{STATES: 1001, COMMANDS: 1000}])
    runner._wait_for_recorder(monitor, [], tmp_path, 'flm table', timeout=10.0, expected=expected)
    assert monitor.spins == 4
    # Never there: give up after the timeout and say what is missing (the bag check then reruns).
    monitor = _FakeMonitor([{STATES: 880, COMMANDS: 1000}])
    runner._wait_for_recorder(monitor, [], tmp_path, 'flm table', timeout=0.5, expected=expected)
    assert capsys.readouterr().err.strip() == (
        'flm table: 0.5 s after the run ended the recorder holds 880 of the 1001 samples on '
        '/flm/joint_states; stopping it')


def test_a_row_whose_bag_fails_its_check_runs_again(tmp_path, monkeypatch, capsys):
    from flm_tools import analysis

    calls = []

    def fake_run(spec, *, progress=None, log_dir=None, label=''):
        calls.append((spec.bag, Path(log_dir).name))
        Path(log_dir).mkdir(parents=True)  # as the node processes' logs do
        spec.bag.parent.mkdir(parents=True, exist_ok=True)
        spec.bag.write_bytes(b'bag %d' % len(calls))
        return runner.RunOutcome(spec, spec.bag, 102, 1.0, spec.duration)

    def fake_analyze(path):
        return SimpleNamespace(time=np.arange(1000) * 1e-3, settings={'rate': 1000.0},
                               missing_samples=0, counters={'watchdog_trips': 0})

    checks = iter(['shows observer_node missing_voltages = 1', ''])
    monkeypatch.setattr(tables, 'run_system', fake_run)
    monkeypatch.setattr(analysis, 'analyze_bag', fake_analyze)
    case = tables._Case('dismc_kalman', '[1/1] D-ISMC kalman',
                      lambda bag: runner.RunSpec('dismc', 1.0, bag, observer=True),
                      lambda bag: next(checks))
    outcomes, records = tables._run_cases([case], tmp_path, 1.0, runner.ProgressBar(io.StringIO()))
    assert [name for _, name in calls] == ['dismc_kalman', 'dismc_kalman-2']
    rejected = tmp_path / 'logs' / 'dismc_kalman' / 'dismc_kalman.rejected.mcap'
    assert rejected.read_bytes() == b'bag 1'
    assert (tmp_path / 'dismc_kalman.mcap').read_bytes() == b'bag 2'
    assert len(outcomes) == len(records) == 1
    # Twice wrong: an error naming the problem and the kept bag.
    checks = iter(['shows observer_node resets = 1'] * 2)
    with pytest.raises(errors.RunError, match=r'\[1/1\] D-ISMC kalman: the bag shows observer_node '
                                            r'resets = 1 twice \(kept as .*rejected.mcap\)'):
        tables._run_cases([case], tmp_path / 'again', 1.0, runner.ProgressBar(io.StringIO()))


@pytest.mark.parametrize('other_thread', [False, True], ids=['main-thread-only', 'with-another-thread'])
def test_a_ctrl_c_while_a_node_starts_finds_it_in_the_list(tmp_path, monkeypatch, other_thread):
    # The worst moment: the child is forked, the launcher has not listed it yet. Held back
    # until it is listed, the interrupt then stops a run that knows every process it started.
    # With another thread alive (flm run has the middleware's), the kernel hands the signal to
    # it when the main thread blocks it, and Python still runs the handler in the main thread
    # (ci-g: a signal mask alone let the interrupt land before the listing).
    stop = threading.Event()
    if other_thread:
        threading.Thread(target=stop.wait, daemon=True).start()
    started = []
    real_init = processes.NodeProcess.__init__

    def init_then_interrupted(self, *args, **kwargs):
        real_init(self, *args, **kwargs)
        started.append(self)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.1)  # time for another thread to take it: Python's handler is then due at once

    monkeypatch.setattr(processes.NodeProcess, '__init__', init_then_interrupted)
    listed = []
    with pytest.raises(KeyboardInterrupt):
        processes.start_node(listed, 'sleeper', [sys.executable, '-c', 'import time; time.sleep(30)'],
                             os.environ, tmp_path)
    try:
        assert listed == started and len(listed) == 1
        # and the child does not inherit the held-back signals: SIGINT stops it
        listed[0].popen.send_signal(signal.SIGINT)
        assert listed[0].popen.wait(timeout=30) != 0
    finally:
        stop.set()
        for process in started:
            process.popen.kill()
            process.popen.wait()


def test_recorder_wait_goes_on_until_the_plant_report_from_the_end_is_in(tmp_path, capsys):
    # Every sample is in, but the plant's last reports were lost on the way and come back with
    # the writer's next heartbeat, seconds later (ci-k: a bag whose last plant report was from
    # 0.041 s of a 2 s run, so flm analyze printed interlock_trips=0 for a rig that tripped).
    expected = {STATES: 1001}
    plant = '/plant_node: plant'
    held = [{STATES: 1001}] * 5
    monitor = _FakeMonitor(held, [{plant: 0.041}] * 3 + [{plant: 1.0}])
    runner._wait_for_recorder(monitor, [], tmp_path, 'flm run', timeout=10.0, expected=expected,
                            reports={plant: 0.9995})
    assert monitor.spins == 4
    assert capsys.readouterr().err == ''
    monitor = _FakeMonitor(held, [{plant: 0.041}])
    runner._wait_for_recorder(monitor, [], tmp_path, 'flm run', timeout=0.5, expected=expected,
                            reports={plant: 0.9995})
    assert capsys.readouterr().err.strip() == (
        'flm run: 0.5 s after the run ended the recorder holds no report of /plant_node: plant '
        'from the end of the run; stopping it')
