"""Layer 1: the robust multi-objective gain tuning, :mod:`flm_core.tune_problem` (the problem) and
:mod:`flm_core.tune` (its search): no rclpy, no Dask."""

from __future__ import annotations

import numpy as np
import pytest

from flm_core.errors import FlmParameterError
from flm_core.metrics import METRIC_NAMES
from flm_core.simulation import all_specs, simulate
from flm_core.sweep import MODEL_PARAMETERS, draw_factors, simulate_batch
from flm_core.tune import compare_to_paper, grid_search, hypervolume, non_dominated, tune
from flm_core.tune_problem import (
    SEARCH_BOXES,
    InProcessEvaluator,
    TunePoint,
    _tasks,
    evaluate,
    make_problem,
    node_parameters,
)

#: Short horizon: every test here simulates a few hundred plants.
SHORT = {'duration': 1.0, 'disturbance.enabled': True}


def _problem(**kwargs):
    kwargs.setdefault('settings', SHORT)
    kwargs.setdefault('draws', 6)
    return make_problem('ismc', **kwargs)


def test_defaults_come_from_the_specs_and_the_preset():
    problem = make_problem('ismc', settings={'preset': 'bench'})
    assert problem.names == ('switching_gain', 'lambda', 'exponent')
    assert problem.objectives == ('rms_error', 'chattering', 'peak_deflection')
    assert problem.statistic == 'p90' and problem.draws == 32 and problem.uncertainty == 0.2
    assert [(v.low, v.high) for v in problem.variables] == [SEARCH_BOXES[n] for n in problem.names]
    assert [(c.metric, c.limit) for c in problem.constraints] == [('peak_voltage', 10.0),
                                                                  ('peak_deflection', 0.5)]
    assert problem.settings['duration'] == 10.0
    np.testing.assert_array_equal(problem.factors, draw_factors(32, 0.2, 0, MODEL_PARAMETERS))
    assert problem.paper_gains() == {'switching_gain': 5.0, 'lambda': 2.0, 'exponent': 0.5}
    paper = make_problem('ismc')
    assert [c.limit for c in paper.constraints] == [1000.0, 1.5]


@pytest.mark.parametrize(('kwargs', 'message'), [
    ({'bounds': {'switching_gain': (-1.0, 30.0)}},
     "bounds of 'switching_gain' = -1:30 leave its allowed range [0, 10000]"),
    ({'bounds': {'exponent': (0.0, 0.5)}}, "bounds of 'exponent' = 0:0.5 leave its allowed range (0, 1)"),
    ({'bounds': {'lambda': (5.0, 2.0)}}, "bounds of 'lambda' = 5:2 must be finite with low < high"),
    ({'variables': ['j_eq']}, "'j_eq' is not a tunable parameter of ismc"),
    ({'variables': ['damping.link_damping']}, "'damping.link_damping' is not a tunable parameter"),
    ({'objectives': ['rms']}, "objective 'rms' is not a metric"),
    ({'statistic': 'median'}, "statistic 'median' is not one of p90, worst, mean"),
    ({'draws': 0}, 'draws = 0 must be an integer >= 1'),
    ({'uncertainty': 0.95}, 'uncertainty = 0.95 must be in [0, 0.9]'),
    ({'batch_runs': 4}, 'batch_runs = 4 must be at least draws = 6'),
    ({'settings': {'switching_gain': 3.0}}, "'switching_gain' is a decision variable"),
    ({'settings': {'uncertainty.k_stiff': 1.1}}, 'uncertainty.k_stiff is drawn by tune'),
], ids=['gain-below-spec', 'open-bound', 'reversed', 'physical', 'damping-on-ismc', 'objective',
        'statistic', 'draws', 'uncertainty', 'batch', 'fixed-and-tuned', 'uncertainty-set'])
def test_bad_problems_are_refused_in_one_line(kwargs, message):
    kwargs.setdefault('draws', 6)
    with pytest.raises(FlmParameterError) as caught:
        make_problem('ismc', **kwargs)
    text = str(caught.value)
    assert message in text and '\n' not in text


def test_robust_objectives_are_the_statistic_of_a_plain_sweep():
    problem = _problem(statistic='p90')
    x = np.array([[8.0, 3.0, 0.7], [20.0, 10.0, 0.4]])
    scored = evaluate(problem, x)
    for row, (gain, lam, exponent) in enumerate(x):
        batch = simulate_batch('ismc', problem.factors, {**SHORT, 'switching_gain': gain,
                                                        'lambda': lam, 'exponent': exponent})
        for name in METRIC_NAMES:
            values = batch.metrics[name]
            assert scored.robust[name][row] == pytest.approx(np.percentile(values, 90.0), rel=1e-12)
            assert scored.worst[name][row] == pytest.approx(values.max(), rel=1e-12)
    np.testing.assert_array_equal(scored.f, np.column_stack(
        [scored.robust[n] for n in ('rms_error', 'chattering', 'peak_deflection')]))
    assert scored.feasible.all()
    worst = evaluate(_problem(statistic='worst'), x)
    mean = evaluate(_problem(statistic='mean'), x)
    assert np.all(worst.robust['rms_error'] >= scored.robust['rms_error'])
    assert np.all(scored.robust['rms_error'] >= mean.robust['rms_error'] * 0.9)
    np.testing.assert_array_equal(worst.robust['rms_error'], worst.worst['rms_error'])


def test_the_batches_depend_on_the_problem_not_on_the_evaluator():
    problem = _problem(batch_runs=12)      # two candidates of six draws per batch
    x = np.array([[2.0 + i, 1.0 + 0.5 * i, 0.3 + 0.05 * i] for i in range(5)])
    tasks, rows = _tasks(problem, x)
    assert [t.candidates for t in tasks] == [2, 2, 1]
    assert [r.tolist() for r in rows] == [[0, 1], [2, 3], [4]]
    np.testing.assert_array_equal(tasks[0].gains['lambda'], np.repeat([1.0, 1.5], 6))

    class Backwards(InProcessEvaluator):
        def map(self, function, items):
            return [function(t) for t in reversed(items)][::-1]

    a, b = evaluate(problem, x), evaluate(problem, x, Backwards())
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(a.robust[name], b.robust[name])


def test_a_saturated_amplifier_or_a_tripped_interlock_is_infeasible():
    problem = make_problem('ismc', draws=4, settings={'preset': 'bench', 'duration': 1.0})
    scored = evaluate(problem, np.array([[5.0, 2.0, 0.5], [200.0, 30.0, 0.9]]))
    assert scored.worst['peak_voltage'][0] < 10.0
    assert scored.worst['peak_voltage'][1] == 10.0      # clamped: at the limit exactly
    assert scored.feasible.tolist() == [True, False]
    assert scored.g[1, 0] > 0.0


def test_tune_is_deterministic_and_its_front_is_non_dominated():
    problem = _problem()
    first = tune(problem, population=8, generations=3)
    again = tune(problem, population=8, generations=3)
    assert first.as_dict() == again.as_dict()
    assert first.evaluations == 24 and [h['generation'] for h in first.history] == [1, 2, 3]
    f = np.array([[p.robust[n] for n in problem.objectives] for p in first.front])
    for i, row in enumerate(f):
        dominated = np.all(f <= row, axis=1) & np.any(f < row, axis=1)
        assert not dominated.any(), f'front point {i} is dominated'
    assert all(p.feasible for p in first.front)
    # nominal metrics are the offline run that flm run repeats (batch sums: to ~1e-15)
    point = first.front[0]
    single = simulate('ismc', {**SHORT, **point.gains}).metrics
    assert point.nominal == pytest.approx(single, rel=1e-12)
    assert point.nominal['peak_voltage'] == single['peak_voltage']     # a maximum: no sum
    assert first.paper.gains == {'switching_gain': 5.0, 'lambda': 2.0, 'exponent': 0.5}
    labels = {label for p in first.front for label in p.labels}
    assert {'knee', 'best_rms_error', 'best_chattering', 'best_peak_deflection'} <= labels
    assert first.history[-1]['front_size'] == len(first.front)


def test_the_paper_point_is_scored_outside_a_narrowed_box():
    problem = _problem(bounds={'switching_gain': (10.0, 20.0)})
    result = tune(problem, population=4, generations=1)
    assert result.paper.gains['switching_gain'] == 5.0
    assert all(10.0 <= p.gains['switching_gain'] <= 20.0 for p in result.front)


def test_switching_kind_as_a_choice_splits_the_batches():
    problem = _problem(variables=['switching_gain', 'switching'])
    x = np.array([[5.0, 0.2], [5.0, 1.5], [6.0, 0.9]])
    tasks, rows = _tasks(problem, x)
    assert sorted(t.settings['switching'] for t in tasks) == ['boundary_layer', 'power']
    scored = evaluate(problem, x)
    alone = simulate_batch('ismc', problem.factors, {**SHORT, 'switching_gain': 5.0,
                                                     'switching': 'boundary_layer'})
    assert scored.worst['rms_error'][1] == pytest.approx(alone.metrics['rms_error'].max(), rel=1e-12)


def test_grid_search_spends_the_budget_on_a_regular_grid():
    result = grid_search(_problem(), budget=30)
    assert result.evaluations == 27      # 3 per axis
    assert sorted({p['gains']['exponent'] for p in result.as_dict()['front']}) <= [0.05, 0.5, 0.95]


def test_non_dominated_and_hypervolume():
    f = np.array([[1.0, 2.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0], [0.5, 3.0]])
    assert non_dominated(f).tolist() == [0, 1, 4]
    assert non_dominated(f, np.array([False, True, True, True, True])).tolist() == [1, 3, 4]
    assert hypervolume(f[:2], [3.0, 3.0]) == pytest.approx(3.0)
    assert hypervolume(np.array([[4.0, 0.0]]), [3.0, 3.0]) == 0.0


def _point(index, rms, chattering, voltage=1.0, deflection=0.1):
    robust = {'rms_error': rms, 'chattering': chattering, 'peak_voltage': voltage,
              'peak_deflection': deflection}
    return TunePoint(index, {}, robust, robust, robust)


def test_compare_to_paper_takes_the_best_rms_within_the_paper_budget():
    paper = _point(-1, 0.010, 2.0)
    front = [_point(0, 0.004, 5.0), _point(1, 0.006, 1.9), _point(2, 0.008, 1.0)]
    found = compare_to_paper(front, paper)
    assert found['point'] == 1 and found['goal_met'] and found['rms_reduction'] == pytest.approx(0.4)
    near = compare_to_paper([_point(0, 0.009, 1.0)], paper)
    assert near['point'] == 0 and not near['goal_met'] and 'not reached' in near['reason']
    none = compare_to_paper([_point(0, 0.004, 5.0)], paper)
    assert none['point'] is None and not none['goal_met']


def test_node_parameters_reproduce_the_offline_run():
    problem = make_problem('ismc', draws=2, settings={'preset': 'bench', 'duration': 1.0,
                                                      'disturbance.enabled': True})
    gains = {'switching_gain': 7.5, 'lambda': 3.25, 'exponent': 0.65}
    nodes = node_parameters(problem, gains)
    assert set(nodes) == {'plant_node', 'ismc_node'}
    plant, controller = nodes['plant_node'], nodes['ismc_node']
    assert plant['preset'] == 'bench' and plant['amplifier.voltage_limit'] == 10.0
    assert plant['deflection_limit'] == 0.5 and plant['disturbance.enabled'] is True
    assert {k: controller[k] for k in gains} == gains
    # everything the nodes get, given back to simulate, is the tuned run
    specs = all_specs('bench')
    rebuilt = {k: v for k, v in {**plant, **controller}.items() if k in specs and k != 'rate'}
    assert simulate('ismc', {**rebuilt, 'duration': 1.0}).metrics == \
        simulate('ismc', {**problem.settings, **gains}).metrics


@pytest.mark.parametrize(('controller', 'variables', 'x', 'settings'), [
    ('ismc', None, [6.0, 2.5, 0.6], {'feedback': 'observer', 'preset': 'bench'}),
    ('dismc', ['lambda', 'damping.link_damping'], [10.0, 0.9],
     {'switching': 'boundary_layer', 'boundary_layer': 1.0}),
], ids=['observer-feedback', 'damped-law'])
def test_observer_feedback_and_damped_laws_score_as_their_batch(controller, variables, x, settings):
    settings = {**SHORT, **settings}
    problem = make_problem(controller, variables, draws=4, settings=settings)
    scored = evaluate(problem, np.array([x]))
    gains = dict(zip(problem.names, x))
    batch = simulate_batch(controller, problem.factors, {**settings, **gains})
    for name in METRIC_NAMES:
        assert scored.worst[name][0] == pytest.approx(batch.metrics[name].max(), rel=1e-12)
