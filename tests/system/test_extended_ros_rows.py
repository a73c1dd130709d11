"""The pieces of ``flm table --extended --ros`` that need no ROS graph: each row's node parameters,
the row filters and the comparison of recorded rows against the offline ones."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from flm_bringup.tables import node_parameters
from flm_core.errors import FlmParameterError
from flm_core.extended import (
    EXTENDED_CONDITIONS,
    EXTENDED_METRICS,
    FEEDBACKS,
    VARIANTS,
    ExtendedRow,
    check_feedbacks,
    comparison_from_rows,
    extended_comparison,
    render_extended_markdown,
    row_settings,
    select_variants,
)
from flm_core.simulation import simulate

ROWS = [(v, f) for v in VARIANTS for f in FEEDBACKS]
ROW_IDS = [f'{v.controller}-{f}' for v, f in ROWS]


@pytest.mark.parametrize('variant, feedback', ROWS, ids=ROW_IDS)
def test_node_parameters_are_the_offline_row(variant, feedback):
    nodes = node_parameters(variant, feedback)
    observed = FEEDBACKS[feedback]['feedback'] == 'observer'
    controller = f'{variant.controller}_node'
    assert list(nodes) == ['plant_node', *(['observer_node'] if observed else []), controller]
    assert nodes[controller]['state_topic'] == (
        'flm/observer/joint_states' if observed else 'flm/joint_states')
    plant = nodes['plant_node']
    assert {k: plant[k] for k in EXTENDED_CONDITIONS if k in plant} == {
        'preset': 'bench', 'disturbance.enabled': True, 'uncertainty.k_stiff': 1.2,
        'uncertainty.j_eq': 0.8}
    assert (plant['encoder.counts_per_rev'], plant['strain_gauge.noise_std'],
            plant['amplifier.voltage_limit'], plant['noise_seed'], plant['rate']) == (
        4096, 5e-4, 10.0, 0, 1000.0)
    # The controllers and the observer keep Table 1: the uncertainty is the plant's alone.
    assert not any(name.startswith(('uncertainty.', 'disturbance.')) for name in nodes[controller])
    assert nodes[controller]['voltage_limit'] == 10.0
    for name, value in variant.settings.items():
        assert nodes[controller][name] == value
    if observed:
        assert nodes['observer_node']['observer.type'] == FEEDBACKS[feedback]['observer.type']
        assert nodes['observer_node']['j_eq'] == nodes[controller]['j_eq'] == 0.0026
    # Every value together is the offline row's setting: simulating from them gives the same run.
    merged = {k: v for node in nodes.values() for k, v in node.items() if k != 'state_topic'}
    merged['feedback'] = FEEDBACKS[feedback]['feedback']
    short = 0.05
    expected = simulate(variant.controller, row_settings(variant, feedback, short))
    again = simulate(variant.controller, {**merged, 'duration': short})
    assert_array_equal(again.states, expected.states)
    assert_array_equal(again.voltage, expected.voltage)


@pytest.mark.parametrize('variant, feedback', ROWS, ids=ROW_IDS)
def test_every_node_parameter_is_declared_by_its_node(variant, feedback):
    pytest.importorskip('rclpy')
    from flm_bringup.params import node_parameter_names

    for node, values in node_parameters(variant, feedback).items():
        undeclared = set(values) - node_parameter_names(node)
        assert not undeclared, (node, undeclared)


def test_conditions_reach_every_node():
    variant = select_variants(['dismc'])[0]
    nodes = node_parameters(variant, 'kalman', {**EXTENDED_CONDITIONS, 'rate': 500.0,
                                                 'uncertainty.k_stiff': 1.0})
    assert nodes['plant_node']['rate'] == nodes['observer_node']['rate'] == 500.0
    assert nodes['plant_node']['uncertainty.k_stiff'] == 1.0
    with pytest.raises(FlmParameterError, match="'uncertainty.k_stiff' = 20.0"):
        node_parameters(variant, 'kalman', {**EXTENDED_CONDITIONS, 'uncertainty.k_stiff': 20.0})
    with pytest.raises(FlmParameterError, match="feedback 'luenberger' is not one of"):
        node_parameters(variant, 'luenberger')


def test_row_filters():
    assert select_variants() == VARIANTS
    assert [v.label for v in select_variants(['dismc', 'csmc'])] == ['C-SMC', 'D-ISMC']
    with pytest.raises(FlmParameterError, match="controller 'smc' is not one of csmc, ismc, dcsmc, "
                                                'dismc'):
        select_variants(['smc'])
    assert check_feedbacks(['kalman', 'true_state']) == ('true_state', 'kalman')
    with pytest.raises(FlmParameterError, match="feedback 'ekf'"):
        check_feedbacks(['ekf'])


@pytest.fixture(scope='module')
def offline():
    return extended_comparison(0.2, feedbacks=('true_state', 'kalman'),
                               variants=select_variants(['ismc', 'dismc']), keep_results=True)


def _recorded(offline, shift=0.0):
    """Rows as if read back from bags: the offline ones, rms_error of the first moved by ``shift``."""
    rows = []
    for index, row in enumerate(offline.rows):
        metrics = dict(row.metrics)
        if index == 0:
            metrics['rms_error'] += shift
        rows.append(ExtendedRow(row.label, row.controller, row.feedback, metrics, row.result))
    return rows


def test_rows_from_bags_beside_the_offline_ones(offline):
    variants, feedbacks = select_variants(['ismc', 'dismc']), ('true_state', 'kalman')
    ros = comparison_from_rows(_recorded(offline, shift=1e-3), 0.2, None, variants, feedbacks,
                               source='ros', offline=offline)
    # Goals and floor are computed as offline (from the rows given).
    assert [(g.label, g.feedback, g.metric) for g in ros.goals] == [
        (g.label, g.feedback, g.metric) for g in offline.goals]
    assert ros.deflection_floor == offline.deflection_floor
    differences = ros.differences()
    first = (offline.rows[0].label, offline.rows[0].feedback)
    assert math.isclose(differences[first]['rms_error'], 1e-3, rel_tol=1e-9)
    assert all(v == 0 for key, row in differences.items() for name, v in row.items()
               if (key, name) != (first, 'rms_error') and not math.isnan(v))
    assert math.isclose(ros.largest_difference(), 1e-3, rel_tol=1e-9)

    lines = ros.text_rows()
    assert lines[:len(offline.text_rows())] != offline.text_rows()  # the first row differs
    start = lines.index('ros - offline (the same runs simulated offline, '
                        'flm table --extended --duration 0.2):')
    assert lines[start + 1].split() == ['controller', 'feedback', 'offline', 'rms_error',
                                        *EXTENDED_METRICS]
    cells = lines[start + 2].split()
    assert cells[:2] == ['I-SMC', 'true_state']
    assert float(cells[2]) == pytest.approx(offline.rows[0].metrics['rms_error'], rel=1e-5)
    assert float(cells[3]) == pytest.approx(1e-3, rel=1e-2)
    assert lines[-1] == 'largest |ros - offline| over every run and metric: 0.001'

    data = json.loads(json.dumps(ros.as_dict()))
    assert data['source'] == 'ros' and data['largest_difference'] == pytest.approx(1e-3)
    assert data['rows'][0]['offline']['rms_error'] == offline.rows[0].metrics['rms_error']
    assert data['rows'][0]['difference']['rms_error'] == pytest.approx(1e-3)
    assert data['rows'][1]['difference']['rms_error'] == 0.0

    text = render_extended_markdown(ros)
    assert 'metrics from the MCAP bags of the ROS nodes in lockstep' in text.splitlines()[0]
    assert '| controller | feedback | offline rms_error | ' + ' | '.join(EXTENDED_METRICS) + ' |' in text


def test_an_offline_comparison_has_no_difference_section(offline):
    assert offline.source == 'offline' and offline.differences() == {}
    assert math.isnan(offline.largest_difference())
    assert not any(line.startswith('offline - offline') for line in offline.text_rows())
    assert 'largest_difference' not in offline.as_dict()
    assert 'offline rms_error' not in render_extended_markdown(offline)


def test_rows_without_goals_say_so():
    alone = extended_comparison(0.05, feedbacks=('true_state',), variants=select_variants(['dcsmc']))
    assert alone.goals == []
    text = render_extended_markdown(alone)
    assert 'No goals checked: they need the I-SMC rows and a new law with an observer.' in text
    assert '| goal: law, observer |' not in text
    assert np.isfinite(alone.rows[0].metrics['rms_error'])


def test_a_metric_nan_on_one_side_only_is_an_infinite_difference(offline):
    variants, feedbacks = select_variants(['ismc', 'dismc']), ('true_state', 'kalman')
    rows = _recorded(offline)
    assert ros_largest(rows, offline, variants, feedbacks) == 0.0
    rows[1].metrics['ringing_tail'] = math.nan
    assert ros_largest(rows, offline, variants, feedbacks) == math.inf


def ros_largest(rows, offline, variants, feedbacks):
    return comparison_from_rows(rows, 0.2, None, variants, feedbacks, source='ros',
                                offline=offline).largest_difference()
