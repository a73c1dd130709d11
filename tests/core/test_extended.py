"""The extended comparison (issue 8): the goals with the observer, the table and the figures."""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flm_core.errors import FlmParameterError
from flm_core.extended import (
    EXTENDED_CONDITIONS,
    EXTENDED_METRICS,
    GOALS,
    VARIANTS,
    extended_comparison,
    extended_table,
    tail_metrics,
)
from flm_core.simulation import simulate

NEW = [v for v in VARIANTS if v.new]


@pytest.fixture(scope='module')
def comparison():
    """The whole comparison at the 30 s the goals are stated for (every law, every feedback)."""
    return extended_comparison()


def test_conditions_are_the_documented_draw():
    assert EXTENDED_CONDITIONS == {'preset': 'bench', 'disturbance.enabled': True,
                                   'voltage_limit': 10.0, 'uncertainty.k_stiff': 1.2,
                                   'uncertainty.j_eq': 0.8}
    assert GOALS == {'rms_error': ('absolute', 0.0098), 'rms_deflection_tail': ('ratio', 0.1),
                     'chattering': ('ratio', 0.2)}


@pytest.mark.parametrize('label', [v.label for v in NEW])
def test_new_laws_with_the_observer_reach_the_goals(comparison, label):
    goals = [g for g in comparison.goals if g.label == label and g.feedback == 'kalman']
    assert {g.metric for g in goals} == set(GOALS)
    for goal in goals:
        assert goal.met, goal
    paper = comparison.row('I-SMC', 'kalman').metrics
    row = comparison.row(label, 'kalman').metrics
    assert row['rms_error'] <= 0.0098
    assert row['rms_deflection_tail'] <= 0.1 * paper['rms_deflection_tail']
    assert row['chattering'] <= 0.2 * paper['chattering']


def test_reached_numbers(comparison):
    expected = {
        'I-SMC': (0.009538, 0.00237, 0.9828),
        'D-CSMC': (0.008859, 0.0002, 0.05552),
        'D-ISMC': (0.008672, 0.0001985, 0.06075),
    }
    for label, numbers in expected.items():
        m = comparison.row(label, 'kalman').metrics
        assert_allclose([m['rms_error'], m['rms_deflection_tail'], m['chattering']], numbers,
                        rtol=2e-3)


def test_new_laws_sit_on_the_deflection_floor(comparison):
    # Exact hub tracking forces alpha = (d3 + d4 + d1' + d2' - y_d'')/(D - A): the new laws leave
    # only that, the paper's I-SMC with the same observer still rings after 20 s.
    floor = comparison.deflection_floor
    assert_allclose(floor, 1.967e-4, rtol=2e-3)
    for variant in NEW:
        m = comparison.row(variant.label, 'kalman').metrics
        assert_allclose(m['rms_deflection_tail'], floor, rtol=0.03)
        assert m['ringing_tail'] < 0.1 * floor
    assert comparison.row('I-SMC', 'kalman').metrics['ringing_tail'] > 10 * floor


def test_tail_metrics_match_their_definitions():
    result = simulate('dismc', {**EXTENDED_CONDITIONS, 'duration': 12.0, 'lambda': 10.0})
    m = tail_metrics(result)
    assert list(m) == list(EXTENDED_METRICS)
    tail = result.time >= 2.0 - 1e-9
    assert tail.sum() == 10000
    assert_allclose(m['rms_deflection_tail'], np.sqrt(np.mean(result.states[tail, 1] ** 2)))
    for name in ('rms_error', 'peak_deflection', 'chattering', 'rms_voltage'):
        assert m[name] == result.metrics[name]
    short = tail_metrics(simulate('csmc', {'duration': 0.5}))
    assert_allclose(short['rms_deflection_tail'],
                    np.sqrt(np.mean(simulate('csmc', {'duration': 0.5}).states[:, 1] ** 2)))


def test_text_rows():
    comparison = extended_comparison(0.5, feedbacks=('true_state', 'kalman'))
    lines = comparison.text_rows()
    assert lines[0].split() == ['controller', 'feedback', *EXTENDED_METRICS]
    assert len(lines) == 1 + 2 * len(VARIANTS) + 1 + 3 * len(NEW)
    first = lines[1].split()
    assert first[:2] == ['C-SMC', 'true_state']
    assert_allclose(float(first[2]), comparison.rows[0].metrics['rms_error'], rtol=1e-3)
    assert lines[1 + 2 * len(VARIANTS)].startswith('deflection floor')
    assert lines[-1].startswith('goal D-ISMC kalman chattering <= ')
    assert extended_table(0.2, feedbacks=('true_state',))[0] == lines[0]


def test_bad_requests_are_refused():
    with pytest.raises(FlmParameterError, match="feedback 'luenberger' is not one of true_state"):
        extended_comparison(1.0, feedbacks=('luenberger',))


@pytest.mark.slow
def test_full_comparison_numbers(comparison):
    assert len(comparison.rows) == 12
    expected = {
        ('C-SMC', 'true_state'): (0.01279, 0.0002009, 0.1282),
        ('I-SMC', 'true_state'): (0.00995, 0.000201, 0.1186),
        ('I-SMC', 'super_twisting'): (0.009564, 0.0002919, 0.6223),
        ('D-ISMC', 'true_state'): (0.008666, 0.000198, 0.04642),
        ('D-ISMC', 'super_twisting'): (0.008735, 0.0002, 0.1644),
        ('D-CSMC', 'super_twisting'): (0.009321, 0.0002015, 0.1758),
    }
    for (label, feedback), numbers in expected.items():
        m = comparison.row(label, feedback).metrics
        assert_allclose([m['rms_error'], m['rms_deflection_tail'], m['chattering']], numbers,
                        rtol=3e-3)
    # With the super-twisting observer the paper's I-SMC does not ring either: both sit near the
    # floor, so the tenth-of-the-deflection goal cannot be met there (docs/observers.md).
    unmet = {(g.label, g.metric) for g in comparison.goals
             if g.feedback == 'super_twisting' and not g.met}
    assert unmet == {('D-CSMC', 'rms_deflection_tail'), ('D-CSMC', 'chattering'),
                     ('D-ISMC', 'rms_deflection_tail'), ('D-ISMC', 'chattering')}
    assert all(g.met for g in comparison.goals if g.feedback == 'kalman')
