"""Table 3: the offline four cases, the horizon fit, and the renderers."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flm_core.simulation import simulate
from flm_core.table3 import (
    DEFAULT_HORIZON,
    Table3,
    TableRow,
    cumulative_rms,
    fit_horizon,
    offline_table,
    render_fit_text,
    render_markdown,
    render_text,
)

PAPER = (0.0099, 0.0129, 0.0082, 0.0098)


@pytest.fixture(scope='module')
def short_table() -> Table3:
    return offline_table(3.0)


def test_offline_table_has_the_four_cases_in_paper_order(short_table):
    assert [(r.controller, r.disturbance) for r in short_table.rows] == [
        ('csmc', False), ('csmc', True), ('ismc', False), ('ismc', True)]
    assert tuple(r.paper_rms for r in short_table.rows) == PAPER
    assert short_table.horizon == 3.0 and short_table.rate == 1000.0
    assert short_table.settings['law'] == 'model'
    assert short_table.settings['initial_state'] == [0.1, 0.0, 0.0, 0.0]
    for row in short_table.rows:
        assert_allclose(row.ratio, row.rms_error / row.paper_rms, rtol=1e-15)


def test_offline_rows_are_the_simulated_runs(short_table):
    result = simulate('ismc', {'disturbance.enabled': True, 'duration': 3.0})
    assert short_table.row('ismc', True).rms_error == result.metrics['rms_error']
    with pytest.raises(KeyError, match="no row for controller 'dcsmc'"):
        short_table.row('dcsmc', False)


def test_settings_apply_to_all_cases():
    table = offline_table(2.0, {'law': 'paper'})
    assert table.settings['law'] == 'paper'
    assert table.row('csmc', False).rms_error == simulate(
        'csmc', {'law': 'paper', 'duration': 2.0}).metrics['rms_error']


def test_cumulative_rms_entry_is_the_rms_of_the_shorter_run():
    long = simulate('csmc', {'disturbance.enabled': True, 'duration': 4.0})
    short = simulate('csmc', {'disturbance.enabled': True, 'duration': 2.5})
    assert_allclose(cumulative_rms(long.error)[2499], short.metrics['rms_error'], rtol=1e-12)
    assert_allclose(cumulative_rms([3.0, 4.0]), [3.0, math.sqrt(12.5)], rtol=1e-15)


def test_rms_without_disturbance_falls_as_one_over_root_horizon():
    """The error decays to ~0, so sum e^2 is fixed after the transient and RMS(T) ~ T^(-1/2)."""
    curve = cumulative_rms(simulate('csmc', {'duration': 40.0}).error)
    assert_allclose(curve[39_999] / curve[9_999], 0.5, rtol=2e-3)


def test_default_horizon_is_the_best_single_fit():
    fit = fit_horizon(max_duration=45.0, min_duration=20.0)
    assert abs(fit.horizon - DEFAULT_HORIZON) < 1.0
    assert_allclose(fit.horizon, 35.4, atol=0.05)
    assert fit.cost < 0.02
    assert fit.paper == PAPER
    # No single horizon fits all four: the cases without disturbance want ~39 s, those with ~30 s.
    assert_allclose(fit.pair_horizons['without'], 39.3, atol=0.1)
    assert_allclose(fit.pair_horizons['with'], 29.9, atol=0.1)
    assert_allclose(fit.case_horizons, [40.1, 29.0, 38.4, 30.3], atol=0.1)
    i = int(np.argmin(fit.costs))
    assert fit.costs[i] == fit.cost and fit.grid[i] == fit.horizon
    text = render_fit_text(fit)
    assert 'best single horizon T = 35.4' in text
    assert json.loads(json.dumps(fit.as_dict()))['horizon'] == fit.horizon


def test_fit_refuses_an_empty_range():
    with pytest.raises(ValueError, match="'min_duration' = 5.0 must be in"):
        fit_horizon(max_duration=5.0, min_duration=5.0)


SAMPLE = Table3(rows=(TableRow('csmc', False, 0.0106, 0.0099, {'rms_error': 0.0106}),
                      TableRow('ismc', True, 0.0092, 0.0098),
                      TableRow('dismc', True, 0.0050, None, label='damped')),
                horizon=35.0, rate=1000.0, settings={'law': 'model', 'preset': 'paper'})


def test_text_renderer():
    lines = render_text(SAMPLE).splitlines()
    assert lines[0] == ('Table 3, RMS of theta - y_d (rad): offline, law=model, preset=paper, '
                        'horizon 35 s at 1000 Hz')
    assert lines[2].split() == ['C-SMC', 'without', '0.0106', '0.0099', '1.071']
    assert lines[3].split() == ['I-SMC', 'with', '0.0092', '0.0098', '0.939']
    assert lines[4].split() == ['D-ISMC', 'damped', 'with', '0.0050', '-', '-']


def test_markdown_renderer():
    lines = render_markdown(SAMPLE).splitlines()
    assert lines[2] == '| controller | disturbance | ours (rad) | paper (rad) | ours / paper |'
    assert lines[4] == '| C-SMC | without | 0.0106 | 0.0099 | 1.071 |'
    assert lines[6] == '| D-ISMC damped | with | 0.0050 | - | - |'


def test_json_round_trip():
    data = json.loads(json.dumps(SAMPLE.as_dict()))
    assert data['horizon'] == 35.0 and data['source'] == 'offline'
    assert data['rows'][0] == {'controller': 'csmc', 'label': '', 'disturbance': False,
                               'rms_error': 0.0106, 'paper_rms': 0.0099,
                               'ratio': 0.0106 / 0.0099, 'metrics': {'rms_error': 0.0106}}
    assert data['rows'][2]['ratio'] is None
