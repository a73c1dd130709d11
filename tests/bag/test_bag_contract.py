"""Layer 1 and the flm executable: a bag of the three-message contract (issue 24) analyses as a bag
of the earlier contract of the same run does, its reference and internals recomputed bit for bit.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip('rclpy')

import bagkit  # noqa: E402
import rosutil  # noqa: E402

from flm_core.law_replay import INTERNAL_NAMES  # noqa: E402
from flm_core.metrics import METRIC_NAMES  # noqa: E402
from flm_core.simulation import PAPER_CASES, simulate  # noqa: E402
from flm_ros_common.interface import CONTROLLER_STATE_NAMES  # noqa: E402
from flm_tools.analysis import RunRecord, analyze_bag  # noqa: E402

DURATION = 0.3
CASES = [c[:2] for c in PAPER_CASES]
IDS = [f"{c}-{'disturbed' if d else 'nominal'}" for c, d, _ in PAPER_CASES]


@pytest.fixture(scope='module')
def runs():
    return {(c, d): simulate(c, {'duration': DURATION, 'disturbance.enabled': d})
            for c, d, _ in PAPER_CASES}


def assert_same_analysis(new: RunRecord, old: RunRecord) -> None:
    """Every sample, internal, count and metric of ``new`` is ``old``'s, bit for bit."""
    for name in ('time', 'states', 'voltage', 'command', 'reference', 'error', 'sliding',
                 'final_state', 'internals'):
        np.testing.assert_array_equal(getattr(new, name), getattr(old, name), err_msg=name)
    for name in METRIC_NAMES:
        assert new.metrics[name] == old.metrics[name], name
    for name in ('controller', 'controller_node', 'label', 'disturbance', 'missing_samples',
                 'incomplete_samples', 'unanswered_samples', 'leading_missing_samples',
                 'duplicate_samples', 'runs_in_bag'):
        assert getattr(new, name) == getattr(old, name), name


def test_the_internals_names_are_one_list():
    assert tuple(CONTROLLER_STATE_NAMES) == INTERNAL_NAMES


@pytest.mark.parametrize(('controller', 'disturbance'), CASES, ids=IDS)
def test_a_new_contract_bag_analyses_as_the_old_contract_bag_of_the_run(tmp_path, runs,
                                                                        controller, disturbance):
    result = runs[(controller, disturbance)]
    old = analyze_bag(bagkit.write_run_bag(tmp_path / 'old.mcap', result))
    new = analyze_bag(bagkit.write_run_bag(tmp_path / 'new.mcap', result, contract='new'))
    assert_same_analysis(new, old)
    np.testing.assert_array_equal(new.voltage, result.voltage)
    np.testing.assert_array_equal(new.sliding, result.sliding)
    assert (old.internals_source, old.applied_source) == ('recorded', 'topic')
    assert (new.internals_source, new.applied_source) == ('recomputed', 'effort')
    assert new.replay.exact and new.replay.samples == len(result.time), new.replay.describe()
    assert new.warning is None and new.incomplete_samples == 0
    internals = dict(zip(INTERNAL_NAMES, new.internals.T))
    np.testing.assert_array_equal(internals['voltage'], result.command)
    # With publish_internals the controller's own topics are read, not recomputed.
    published = analyze_bag(bagkit.write_run_bag(tmp_path / 'published.mcap', result,
                                                 contract='new', publish_internals=True))
    assert_same_analysis(published, old)
    assert (published.internals_source, published.replay) == ('recorded', None)


def test_lockstep_resends_and_a_plant_reset_in_a_new_contract_bag(tmp_path, runs):
    first, second = runs[('ismc', True)], runs[('ismc', False)]
    records = {}
    for contract in ('old', 'new'):
        bag = bagkit.RunBag(tmp_path / f'{contract}.mcap')
        bag.run(first, contract=contract, resend=1, duplicate_garbage=True)
        bag.run(second, contract=contract, resend=1)
        bag.close()
        records[contract] = analyze_bag(tmp_path / f'{contract}.mcap')
    new, old = records['new'], records['old']
    assert new.runs_in_bag == 2 and new.controller == 'ismc' and not new.disturbance
    np.testing.assert_array_equal(new.states, second.states)
    # The last run's re-sent states (one per stamp) are what both count.
    assert new.duplicate_samples == old.duplicate_samples == len(second.time) + 1
    assert_same_analysis(new, old)
    assert new.replay.exact, new.replay.describe()
    # The first run, asked for: its own states, parameters and recomputed internals.
    earlier = {contract: analyze_bag(tmp_path / f'{contract}.mcap', run=0) for contract in records}
    assert earlier['new'].run_index == 0 and earlier['new'].disturbance
    np.testing.assert_array_equal(earlier['new'].states, first.states)
    np.testing.assert_array_equal(earlier['old'].states, first.states)
    for name in ('voltage', 'command', 'reference', 'error', 'sliding'):
        np.testing.assert_array_equal(getattr(earlier['new'], name), getattr(earlier['old'], name),
                                      err_msg=name)
    assert earlier['new'].metrics == earlier['old'].metrics
    np.testing.assert_array_equal(earlier['new'].voltage, first.voltage)
    np.testing.assert_array_equal(earlier['new'].sliding, first.sliding)
    assert earlier['new'].internals_source == 'recomputed'
    assert earlier['new'].replay.exact and earlier['new'].replay.samples == len(first.time), \
        earlier['new'].replay.describe()
    np.testing.assert_array_equal(dict(zip(INTERNAL_NAMES, earlier['new'].internals.T))['voltage'],
                                  first.command)


def test_a_lost_state_costs_its_sample_and_stops_the_internals_never_guessed(tmp_path, runs):
    """State 100 is not in the bag: sample 99 has no applied voltage (state 100 carried it),
    sample 100 no state; the controller answered state 100, so the law's memory after it is
    unknown and the internals are NaN from there. The reference is the time's: still known.
    """
    result = runs[('ismc', True)]
    record = analyze_bag(bagkit.write_run_bag(tmp_path / 'lost.mcap', result, contract='new',
                                              lost_states=(100,)))
    kept = [k for k in range(len(result.time)) if k not in (99, 100)]
    np.testing.assert_allclose(record.time, result.time[kept], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(record.voltage, result.voltage[kept])
    np.testing.assert_array_equal(record.error, result.error[kept])
    assert record.incomplete_samples == 1 and record.missing_samples == 1
    assert record.replay.first_unmatched == 100 and record.replay.replayed == 100
    assert not np.isnan(record.internals[:99]).any() and np.isnan(record.internals[99:]).all()
    assert 'internals not recomputed from 0.1 s on (answered state 100)' in record.warning
    assert 'the state the controller answered there is not in the bag' in record.warning


def test_a_renamed_controller_gives_nan_internals_and_says_so(tmp_path, runs):
    result = runs[('csmc', False)]
    path = bagkit.write_run_bag(tmp_path / 'renamed.mcap', result, contract='new',
                                controller_node='/my_controller')
    record = analyze_bag(path)
    assert np.isnan(record.internals).all() and np.isnan(record.sliding).all()
    np.testing.assert_array_equal(record.reference, result.reference)
    np.testing.assert_array_equal(record.error, result.error)
    assert record.metrics['rms_error'] == result.metrics['rms_error']
    assert ('/my_controller: my_controller internals not recomputed from 0 s on (answered state '
            "0): the controller 'my_controller' is not one of csmc, ismc, dcsmc, dismc"
            ) in record.warning


def test_a_retune_stamped_by_the_controller_is_replayed_at_its_sample(tmp_path, runs):
    """A gain change the controller made after answering sample 149 (its snapshot stamped
    t_149 + 1 ns): the replay applies it at sample 150 and still matches every command.
    """
    settings = {'duration': DURATION}
    before = simulate('ismc', settings)
    # The recorded run: the law retuned at sample 150 (the states are the plant's under it).
    retuned = bagkit.retuned_run('ismc', settings, 150, {'switching_gain': 9.0, 'lambda': 3.0})
    bag = bagkit.RunBag(tmp_path / 'retune.mcap')
    bag.run(retuned, contract='new')
    bag.write('node_parameters', bagkit.snapshot('/ismc_node', bagkit.controller_parameters(
        retuned.settings, publish_internals=False, switching_gain=9.0, **{'lambda': 3.0}),
        stamp_ns=149 * bagkit.PERIOD_NS + 1))
    bag.close()
    record = analyze_bag(tmp_path / 'retune.mcap')
    assert record.replay.exact and record.replay.retunes == 1, record.replay.describe()
    np.testing.assert_array_equal(record.sliding, retuned.sliding)
    assert not np.array_equal(record.sliding[150:], before.sliding[150:])
    assert [(c.name, c.new) for c in record.parameter_changes] == [('lambda', 3.0),
                                                                   ('switching_gain', 9.0)]


def test_a_new_contract_bag_with_states_only_is_refused_in_one_line(tmp_path, runs):
    """States but no command (a bag cut before the controller's first answer was written)."""
    from flm_core.errors import BagError

    bag = bagkit.RunBag(tmp_path / 'states.mcap')
    for topic, message in bagkit.run_messages(runs[('ismc', False)], contract='new'):
        if not topic.endswith(('/voltage_command', '/node_parameters')):
            bag.write(topic, message)
    bag.close()
    with pytest.raises(BagError, match='has no complete sample'):
        analyze_bag(tmp_path / 'states.mcap')
    result = rosutil.run_script('flm', 'analyze', tmp_path / 'states.mcap', timeout=120)
    assert result.returncode == 2 and 'Traceback' not in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def _table_lines(stdout: str) -> list[str]:
    lines = stdout.splitlines()
    return lines[next(i for i, line in enumerate(lines) if line.startswith('Table 3')):]


def test_flm_analyze_prints_the_same_table3_for_new_contract_bags(tmp_path, runs):
    """Through the flm executable: the four cases' bags of each contract give one Table 3."""
    bags = {contract: [bagkit.write_run_bag(tmp_path / f'{contract}_{c}_{d}.mcap', runs[(c, d)],
                                            contract=contract) for c, d in CASES]
            for contract in ('old', 'new')}
    printed = {contract: rosutil.run_script('flm', 'analyze', *paths, timeout=180, check=True)
               for contract, paths in bags.items()}
    old, new = (_table_lines(printed[c].stdout) for c in ('old', 'new'))
    assert new == old and len(old) >= 6, printed['new'].stdout
    for (c, d), line in zip(CASES, (line for line in old if line.split()[:1] in (['C-SMC'],
                                                                              ['I-SMC']))):
        assert f"{runs[(c, d)].metrics['rms_error']:.4f}" in line, line
    assert printed['new'].stdout.count('internals recomputed: 300 answered states replayed') == 4
    assert printed['new'].stderr == ''
    as_json = rosutil.run_script('flm', 'analyze', *bags['new'], '--json', timeout=180,
                                 check=True)
    rows = json.loads(as_json.stdout)['runs']
    assert [row['internals_source'] for row in rows] == ['recomputed'] * 4
    assert all(math.isclose(row['rms_error'], runs[(c, d)].metrics['rms_error'], rel_tol=0,
                            abs_tol=0) for row, (c, d) in zip(rows, CASES))


@pytest.mark.parametrize('crossing', ['late_answer', 'early_answer'])
def test_the_runs_of_each_topic_are_split_by_its_stamps_not_by_the_states_log_times(tmp_path, runs,
                                                                                   crossing):
    """At a reset the recorder, which logs each topic in its own order, can log the old run's last
    command after the new run's first state, or the new run's first command before it. Each run
    still gets its own commands: both runs analysed are their offline runs, every sample
    complete, the law replayed exactly, and the replay recomputes every sample of both.
    """
    from flm_tools.replay import plan_replay

    first, second = runs[('ismc', True)], runs[('ismc', False)]
    old, new = (bagkit.run_messages(result, contract='new') for result in (first, second))
    command, states = '/flm/voltage_command', '/flm/joint_states'
    first_state = next(i for i, (topic, _) in enumerate(new) if topic == states)
    if crossing == 'late_answer':
        late = old.pop(max(i for i, (topic, _) in enumerate(old) if topic == command))
        new.insert(first_state + 1, late)
    else:
        early = new.pop(next(i for i, (topic, _) in enumerate(new) if topic == command))
        new.insert(first_state, early)
    bag = bagkit.RunBag(tmp_path / 'crossed.mcap')
    for topic, message in old + new:
        bag.write(topic, message)
    bag.close()
    path = tmp_path / 'crossed.mcap'
    for index, result in ((0, first), (None, second)):
        record = analyze_bag(path, run=index)
        assert (record.incomplete_samples, record.missing_samples) == (0, 0), index
        for name in ('states', 'voltage', 'command', 'reference', 'sliding'):
            np.testing.assert_array_equal(getattr(record, name), getattr(result, name),
                                          err_msg=f'{name} of run {index}')
        assert record.replay.exact, record.replay.describe()
    plan = plan_replay(path, topics=['flm/voltage_command'], clock=False)
    assert sum(m.topic == '/flm/reference' for m in plan.messages) == len(first.time) + len(second.time)
