"""Layer 1: a bag of a run analyses to the offline simulator's samples and metrics, whatever its quirks."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip('rclpy')

import bagkit  # noqa: E402
import rosutil  # noqa: E402

from flm_core.errors import BagError  # noqa: E402
from flm_core.metrics import METRIC_NAMES, compute_metrics  # noqa: E402
from flm_core.simulation import PAPER_CASES, SimulationResult, simulate  # noqa: E402
from flm_tools import cli  # noqa: E402
from flm_tools.analysis import ParameterChange, RunRecord, analyze_bag, analyze_runs  # noqa: E402

DURATION = 0.3


@pytest.fixture(scope='module')
def runs():
    return {(c, d): simulate(c, {'duration': DURATION, 'disturbance.enabled': d})
            for c, d, _ in PAPER_CASES}


def assert_same_run(record: RunRecord, result: SimulationResult) -> None:
    assert isinstance(record, SimulationResult)
    np.testing.assert_allclose(record.time, result.time, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(record.states, result.states)
    np.testing.assert_array_equal(record.voltage, result.voltage)
    np.testing.assert_array_equal(record.command, result.command)
    np.testing.assert_array_equal(record.reference, result.reference)
    np.testing.assert_array_equal(record.error, result.error)
    np.testing.assert_array_equal(record.sliding, result.sliding)
    np.testing.assert_array_equal(record.final_state, result.final_state)
    for name in METRIC_NAMES:
        np.testing.assert_allclose(record.metrics[name], result.metrics[name], rtol=1e-12, atol=0,
                                   err_msg=name)


@pytest.mark.parametrize(('controller', 'disturbance'), [c[:2] for c in PAPER_CASES],
                         ids=[f"{c}-{'disturbed' if d else 'nominal'}" for c, d, _ in PAPER_CASES])
def test_bag_of_a_run_gives_the_simulators_samples_and_metrics(tmp_path, runs, controller,
                                                               disturbance):
    result = runs[(controller, disturbance)]
    path = bagkit.write_run_bag(tmp_path / 'run.mcap', result, controller_node=f'/{controller}_node')
    record = analyze_bag(path)
    assert_same_run(record, result)
    assert record.controller == controller and record.controller_node == f'/{controller}_node'
    assert record.disturbance is disturbance
    assert record.label == f"{controller}, {'disturbance' if disturbance else 'no disturbance'}"
    assert record.settings['disturbance.enabled'] is disturbance
    assert record.settings['rate'] == 1000.0 and record.settings['duration'] == DURATION
    assert record.settings['law'] == 'model' and record.settings['preset'] == 'paper'
    assert record.settings['switching_gain'] == result.settings['switching_gain']
    assert set(record.parameters) == {'/plant_node', f'/{controller}_node'}
    assert (record.missing_samples, record.incomplete_samples, record.runs_in_bag) == (0, 0, 1)
    assert record.complete and record.warning is None and record.parameter_changes == []


def test_resends_are_deduplicated_keeping_the_last(tmp_path, runs):
    result = runs[('ismc', True)]
    path = bagkit.write_run_bag(tmp_path / 'resent.mcap', result, resend=2, duplicate_garbage=True)
    record = analyze_bag(path)
    assert_same_run(record, result)
    n = len(result.time)
    # Per state stamp: 2 re-sends and 3 garbage copies; per answered stamp one garbage copy on
    # each of voltage_command, reference and applied_voltage.
    assert record.duplicate_samples == (n + 1) * 5 + n * 3
    # A bag the recorder wrote before it left re-sends out is such a bag: `flm analyze` (the
    # console script) still reads it as the one run, one row per stamp.
    analyzed = rosutil.run_script('flm', 'analyze', path, '--json', timeout=120, check=True)
    (printed,) = json.loads(analyzed.stdout)['runs']
    assert printed['duplicate_samples'] == record.duplicate_samples
    assert (printed['samples'], printed['runs_in_bag'], printed['complete']) == (n, 1, True)
    for name in METRIC_NAMES:
        assert printed[name] == record.metrics[name], name


def test_stop_time_zero_uses_every_sample_with_an_applied_voltage(tmp_path, runs):
    result = runs[('csmc', False)]
    path = bagkit.write_run_bag(tmp_path / 'forever.mcap', result,
                                plant_values={'stop_time': 0.0})
    record = analyze_bag(path)
    assert_same_run(record, result)  # the state at t_N has no applied voltage: not a sample
    assert record.incomplete_samples == 1


def test_later_stop_time_change_is_applied(tmp_path, runs):
    result = runs[('ismc', False)]
    bag = bagkit.RunBag(tmp_path / 'stop.mcap')
    bag.run(result, plant_values={'stop_time': 0.0})
    bag.write('node_parameters', bagkit.snapshot('/plant_node', {
        **bagkit.plant_parameters(result.settings), 'stop_time': 0.1}, stamp_ns=100))
    bag.close()
    record = analyze_bag(tmp_path / 'stop.mcap')
    assert len(record.time) == 100
    np.testing.assert_array_equal(record.final_state, result.states[100])
    assert ParameterChange(record.parameter_changes[0].log_time, 100, '/plant_node', 'stop_time',
                           0.0, 0.1) == record.parameter_changes[0]


def test_metrics_from_t0(tmp_path, runs):
    result = runs[('ismc', True)]
    path = bagkit.write_run_bag(tmp_path / 't0.mcap', result)
    record = analyze_bag(path, t0=0.1)
    keep = result.time >= 0.1 - 1e-12
    expected = compute_metrics(result.time[keep], result.error[keep], result.voltage[keep],
                               result.states[keep, 1])
    for name in METRIC_NAMES:
        np.testing.assert_allclose(record.metrics[name], expected[name], rtol=1e-12)
    assert len(record.time) == len(result.time) and record.t0 == 0.1
    with pytest.raises(BagError, match='leaves no sample'):
        analyze_bag(path, t0=DURATION)


def test_gain_change_is_reported(tmp_path, runs):
    result = runs[('ismc', False)]
    bag = bagkit.RunBag(tmp_path / 'gain.mcap')
    bag.run(result)
    values = bagkit.controller_parameters(result.settings)
    bag.write('node_parameters', bagkit.snapshot('/ismc_node', {**values, 'switching_gain': 8.0},
                                                 stamp_ns=250_000_000))
    bag.close()
    record = analyze_bag(tmp_path / 'gain.mcap')
    assert [(c.node, c.name, c.old, c.new, c.stamp) for c in record.parameter_changes] == [
        ('/ismc_node', 'switching_gain', 5.0, 8.0, 250_000_000)]
    assert record.settings['switching_gain'] == 5.0  # the value the run started with


def _two_run_bag(tmp_path, runs):
    """A bag of two runs, a plant reset between: I-SMC with the disturbance, then without."""
    first, second = runs[('ismc', True)], runs[('ismc', False)]
    bag = bagkit.RunBag(tmp_path / 'reset.mcap')
    bag.run(first)
    bag.run(second)
    bag.close()
    return tmp_path / 'reset.mcap', first, second


def test_plant_reset_starts_a_new_run_and_the_last_is_analysed(tmp_path, runs):
    path, _, second = _two_run_bag(tmp_path, runs)
    record = analyze_bag(path)
    assert record.runs_in_bag == 2 and record.run_index == 1
    assert_same_run(record, second)
    assert record.disturbance is False


def test_each_run_of_a_bag_with_resets_can_be_analysed(tmp_path, runs):
    """``run=k`` analyses the k-th run alone: its states, each topic's k-th run of stamps, the
    parameters in force then (the first run here had the disturbance on)."""
    path, first, second = _two_run_bag(tmp_path, runs)
    last = analyze_bag(path)
    one, two = analyze_bag(path, run=0), analyze_bag(path, run=1)
    assert (one.runs_in_bag, one.run_index, two.run_index) == (2, 0, 1)
    assert_same_run(one, first)
    assert one.disturbance is True and one.settings['disturbance.enabled'] is True
    assert_same_run(two, second)
    np.testing.assert_array_equal(two.states, last.states)
    assert one.run_window[1] == two.run_window[0] == last.run_window[0]
    assert one.run_window[0] < one.run_window[1] and two.run_window[1] is None
    # All runs from one read: the same records.
    every = analyze_runs(path)
    assert [r.run_index for r in every] == [0, 1]
    for got, expected in zip(every, (one, two)):
        for name in ('time', 'states', 'voltage', 'command', 'reference', 'sliding', 'internals'):
            np.testing.assert_array_equal(getattr(got, name), getattr(expected, name), err_msg=name)
        assert (got.metrics, got.run_window, got.settings) == (expected.metrics, expected.run_window,
                                                               expected.settings)
    with pytest.raises(BagError, match=r'holds 2 runs \(plant resets\), no run 2'):
        analyze_bag(path, run=2)
    for bad in (-1, 1.0, True):
        with pytest.raises(ValueError, match='run must be a run index'):
            analyze_bag(path, run=bad)


def test_flm_analyze_run_picks_a_run_and_refuses_one_the_bag_does_not_hold(tmp_path, runs, capsys):
    path, first, _ = _two_run_bag(tmp_path, runs)
    path = str(path)
    assert cli.main(['analyze', path, '--run', '0', '--json']) == 0
    (printed,) = json.loads(capsys.readouterr().out)['runs']
    assert (printed['run_index'], printed['runs_in_bag'], printed['samples']) == (0, 2, len(first.time))
    assert printed['disturbance'] is True
    assert cli.main(['analyze', path]) == 0
    assert 'the bag holds 2 runs (plant resets): the last is analysed' in capsys.readouterr().out
    for bad, said in (('2', 'holds 2 runs (plant resets), no run 2 (0 is the first)'),
                      ('-1', '--run -1 must be a run index >= 0 (0 for the first)')):
        result = rosutil.run_script('flm', 'analyze', path, '--run', bad, timeout=120)
        assert result.returncode == 2, result.stdout + result.stderr
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith('flm analyze: error: ') and said in lines[0], \
            result.stderr


def _stamp_ms(message) -> int | None:
    header = getattr(message, 'header', None)
    return None if header is None else (header.stamp.sec * 10**9 + header.stamp.nanosec) // 10**6


def _states_stamp_ms(topic: str, message) -> int | None:
    return _stamp_ms(message) if topic == '/flm/joint_states' else None


@pytest.mark.parametrize(('first_duration', 'lost'), [(DURATION, range(290, 300)), (0.003, (3,))],
                         ids=['lost-burst-where-it-passes-the-old-end', 'reset-after-3-samples'])
def test_a_reset_that_passes_the_old_end_with_lost_states_is_still_a_reset(tmp_path, first_duration,
                                                                          lost):
    """Growth after a reset reaches the old run's end a sample at a time; states lost just there
    (a 10-sample burst after a 300-sample run, one after a 3-sample run) make a forward jump that
    must not be taken for a second plant's timeline.
    """
    first = simulate('ismc', {'duration': first_duration})
    second = simulate('ismc', {'duration': 0.5})
    bag = bagkit.RunBag(tmp_path / 'lossy_reset.mcap')
    bag.run(first)
    for topic, message in bagkit.run_messages(second):
        if _states_stamp_ms(topic, message) not in lost:
            bag.write(topic, message)
    bag.close()
    record = analyze_bag(tmp_path / 'lossy_reset.mcap')
    assert record.runs_in_bag == 2
    assert record.missing_samples == len(lost)
    kept = [k for k in range(len(second.time)) if k not in lost]
    np.testing.assert_array_equal(record.states, second.states[kept])


def test_two_plants_interleaved_on_one_topic_are_refused_not_taken_for_resets(tmp_path, runs):
    """Two plant_nodes without namespaces on one graph: the second's samples (from t = 0) come in
    bursts between the first's (100 samples ahead); the stamps go back and forth, which no
    sequence of plant resets does. Refused in one line, exit 2, through the flm executable.
    """
    import rosutil

    path = bagkit.write_interleaved_bag(tmp_path / 'two_plants.mcap', runs[('ismc', False)],
                                        runs[('csmc', False)], lead=800, burst=40)
    with pytest.raises(BagError) as caught:
        analyze_bag(path)
    text = str(caught.value)
    assert '/flm/joint_states interleaves two timelines' in text, text
    assert 'two plants published on one graph, not plant resets; not analysed' in text
    # Each burst of ~5 states of the second plant sends time back, the first's next burst
    # returns it: one return per pair of bursts while both run (0.2 s of 5-sample bursts).
    returns = int(text.split('came forward again ')[1].split(' times')[0])
    assert 30 <= returns <= 45, text
    result = rosutil.run_script('flm', 'analyze', str(path), timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('flm analyze: error: '), result.stderr
    assert 'interleaves two timelines' in lines[0] and result.stdout == ''


def test_another_clock_publisher_in_the_plants_report_is_a_warning(tmp_path, runs, capsys):
    result = runs[('ismc', False)]
    path = bagkit.write_run_bag(tmp_path / 'clocks.mcap', result,
                                counters={'controller_conflicts': 0, 'clock_publishers': 2})
    record = analyze_bag(path)
    assert record.warning == ('the plant reported 2 /clock publishers on its graph (another plant '
                              'or a replay): the run did not own its sim time')
    assert_same_run(record, result)
    assert cli.main(['analyze', str(path)]) == 0
    assert f'flm analyze: warning: {record.warning}\n' == capsys.readouterr().err
    path = bagkit.write_run_bag(tmp_path / 'one_clock.mcap', result,
                                counters={'controller_conflicts': 0, 'clock_publishers': 1})
    assert analyze_bag(path).warning is None


@pytest.mark.parametrize('late_topics', [('/flm/joint_states',), None],
                         ids=['states-only', 'every-topic'])
def test_states_that_start_after_sample_0_are_one_warning_and_the_analysis_goes_on(
        tmp_path, runs, late_topics):
    """States from k = 50 on while the commands are there from k = 0 (a recorder that matched the
    plant's writer late), or every topic from k = 50 (a recorder started late): one warning line
    says how many leading samples are missing; the samples from k = 50 on are analysed. Through
    the flm executable.
    """
    import rosutil

    result = runs[('ismc', False)]
    bag = bagkit.RunBag(tmp_path / 'late.mcap')
    for topic, message in bagkit.run_messages(result):
        stamp = getattr(getattr(message, 'header', None), 'stamp', None)
        late = late_topics is None or topic in late_topics
        if late and stamp is not None and stamp.sec == 0 and stamp.nanosec < 50_000_000:
            continue
        bag.write(topic, message)
    bag.close()
    record = analyze_bag(tmp_path / 'late.mcap')
    assert record.leading_missing_samples == 50 and record.missing_samples == 0
    np.testing.assert_array_equal(record.states, result.states[50:])
    expected = "the run's states start at sample 50 (0.05 s), not 0: 50 leading samples are missing"
    if late_topics is not None:
        expected += ' (/flm/applied_voltage has samples from 0 on)'
    assert record.warning == expected
    run = rosutil.run_script('flm', 'analyze', '--json', str(tmp_path / 'late.mcap'), timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stderr.splitlines() == [f'flm analyze: warning: {expected}']
    (analysed,) = json.loads(run.stdout)['runs']
    assert analysed['leading_missing_samples'] == 50 and analysed['samples'] == len(result.time) - 50


def test_a_bag_with_every_state_and_skipped_answers_says_so(tmp_path):
    """A realtime controller that falls behind answers the newest state and skips the others: the
    bag holds every state and applied voltage but no reference or controller state for the
    skipped ones. flm run's line says every state is there and how many were not answered (it
    said "holds 629 of the 1000 samples ... (0 missing in between)").
    """
    from flm_bringup.runner import sample_problems

    result = simulate('ismc', {'duration': 1.0})
    skipped = set(range(629, 1000)) | {100, 101, 102}
    answers = {'/flm/reference', '/flm/controller_state', '/flm/voltage_command'}
    bag = bagkit.RunBag(tmp_path / 'skipped.mcap')
    for topic, message in bagkit.run_messages(result):
        if topic in answers and _stamp_ms(message) in skipped:
            continue
        bag.write(topic, message)
    bag.close()
    record = analyze_bag(tmp_path / 'skipped.mcap')
    assert len(record.time) == 1000 - len(skipped)
    assert (record.incomplete_samples, record.unanswered_samples) == (len(skipped), len(skipped))
    assert (record.missing_samples, record.leading_missing_samples) == (0, 0)  # states: all there
    assert sample_problems(record, 1.0) == (
        'holds 626 of the 1000 samples of [0, 1) s (first at 0 s): every state is in it; 374 '
        'states the controller did not answer are not samples')


def test_counters_come_from_the_plant_and_the_recorder(tmp_path, runs):
    result = runs[('csmc', True)]
    bag = bagkit.RunBag(tmp_path / 'counters.mcap')
    bag.run(result, counters={'watchdog_trips': 2, 'late_commands': 17, 'missing_commands': 1,
                              'sim_time': 0.3, 'interlock_latched': 'False'})
    bag.writer.add_metadata('flm_recorder_summary', {'lost_events': 3, 'stamp_gaps': 4})
    bag.close()
    record = analyze_bag(tmp_path / 'counters.mcap')
    assert record.counters['watchdog_trips'] == 2 and record.counters['late_commands'] == 17
    assert record.counters['missing_commands'] == 1
    assert record.counters['interlock_latched'] is False
    assert 'sim_time' not in record.counters
    assert (record.counters['recorder_lost_events'], record.counters['recorder_stamp_gaps']) == (3, 4)


def test_lost_messages_are_counted_not_guessed(tmp_path, runs):
    result = runs[('ismc', False)]
    path = tmp_path / 'full.mcap'
    bagkit.write_run_bag(path, result)
    from flm_tools.bag import BagWriter, read_bag

    full = read_bag(path)
    lossy = tmp_path / 'lossy.mcap'
    dropped_states = {10, 11, 12}
    dropped_voltages = {20}
    with BagWriter(lossy) as writer:
        for message in full.messages:
            topic = message.channel.topic
            stamp_k = None
            if topic in ('/flm/joint_states', '/flm/applied_voltage'):
                from flm_tools.bag import stamp_from_cdr
                stamp_k = stamp_from_cdr(message.data) // 1_000_000
            if topic == '/flm/joint_states' and stamp_k in dropped_states:
                continue
            if topic == '/flm/applied_voltage' and stamp_k in dropped_voltages:
                continue
            channel = writer.channel_id(topic) or writer.add_topic(topic, message.channel.schema_name)
            writer.write(channel, message.log_time, message.publish_time, message.data)
    record = analyze_bag(lossy)
    assert record.missing_samples == 3
    assert record.incomplete_samples == 1
    kept = [k for k in range(len(result.time)) if k not in dropped_states | dropped_voltages]
    np.testing.assert_array_equal(record.states, result.states[kept])


def test_namespaced_rig(tmp_path, runs):
    result = runs[('csmc', False)]
    path = bagkit.write_run_bag(tmp_path / 'rig2.mcap', result, namespace='/rig2',
                                controller_node='/rig2/csmc_node')
    record = analyze_bag(path)
    assert_same_run(record, result)
    assert record.controller == 'csmc'


def test_flm_analyze_prints_table3_for_the_four_cases(tmp_path, runs, capsys):
    paths = []
    for (controller, disturbance), result in runs.items():
        name = f"{controller}{'_d' if disturbance else ''}.mcap"
        paths.append(str(bagkit.write_run_bag(tmp_path / name, result,
                                              controller_node=f'/{controller}_node')))
    assert cli.main(['analyze', *paths]) == 0
    out = capsys.readouterr().out
    assert 'Table 3' in out and 'ros' in out
    for row in ('C-SMC         without', 'C-SMC         with', 'I-SMC         without',
                'I-SMC         with'):
        assert row in out
    for result in runs.values():
        assert f"{result.metrics['rms_error']:>10.4f}" in out
    assert cli.main(['analyze', *paths, '--json', '--plots', str(tmp_path / 'figs')]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [r['controller'] for r in report['runs']] == [c for c, _ in runs]
    rows = {(r['controller'], r['disturbance']): r for r in report['table3']['rows']}
    for (controller, disturbance), result in runs.items():
        assert rows[(controller, disturbance)]['rms_error'] == result.metrics['rms_error']
        assert rows[(controller, disturbance)]['paper_rms'] is not None
    assert report['table3']['horizon'] == DURATION and report['table3']['source'] == 'ros'
    pngs = sorted(p.name for p in (tmp_path / 'figs').glob('*.png'))
    assert len(pngs) == 16 and 'ismc_disturbance_tracking.png' in pngs
    assert len(report['figures']) == 16


def test_flm_analyze_one_bag_has_no_table(tmp_path, runs, capsys):
    path = bagkit.write_run_bag(tmp_path / 'one.mcap', runs[('ismc', False)],
                                counters={'watchdog_trips': 0, 'late_commands': 0})
    assert cli.main(['analyze', str(path), '--json']) == 0
    report = json.loads(capsys.readouterr().out)
    assert report['table3'] is None
    (run,) = report['runs']
    assert run['rms_error'] == runs[('ismc', False)].metrics['rms_error']
    assert run['samples'] == len(runs[('ismc', False)].time)
    assert run['counters']['watchdog_trips'] == 0
    assert cli.main(['analyze', str(path), '--t0', '-1']) == 2
