"""``flm sweep`` on the command line: output, JSON and one-line errors with exit code 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flm_core.metrics import METRIC_NAMES
from flm_core.sweep import MODEL_PARAMETERS, sweep
from flm_tools.cli import main


@pytest.mark.parametrize(('argv', 'message'), [
    (['--runs', '0'], '--runs must be at least 1, got 0'),
    (['--runs', '-4'], '--runs must be at least 1, got -4'),
    (['--uncertainty', '-0.01'], '--uncertainty must be in [0, 0.9], got -0.01'),
    (['--uncertainty', '0.95'], '--uncertainty must be in [0, 0.9], got 0.95'),
    (['--uncertainty', 'nan'], '--uncertainty must be in [0, 0.9], got nan'),
    (['--seed', '-1'], '--seed must be >= 0, got -1'),
    (['--set', 'uncertainty.k_stiff=1.2'], '--set uncertainty.k_stiff is drawn by the sweep'),
    (['--set', 'switching_gain=-1'], "parameter 'switching_gain' = -1.0 is outside the allowed range"),
    (['--set', 'no_such=1'], "unknown parameter 'no_such'"),
], ids=['runs-0', 'runs-negative', 'u-negative', 'u-large', 'u-nan', 'seed', 'set-uncertainty',
        'bad-gain', 'unknown'])
def test_bad_arguments_exit_2_with_one_line(argv, message, capsys):
    assert main(['sweep', *argv]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith('flm sweep: error: ')
    assert message in lines[0]
    assert captured.out == ''


def test_json_output_matches_the_library(capsys):
    argv = ['sweep', '--controller', 'csmc', '--runs', '6', '--uncertainty', '0.25', '--seed', '3',
            '--duration', '1.0', '--disturbance', '--json']
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    expected = sweep('csmc', 6, 0.25, 3, {'duration': 1.0, 'disturbance.enabled': True, 'preset': 'paper'})
    assert out['controller'] == 'csmc' and out['runs'] == 6 and out['seed'] == 3
    assert out['disturbance'] is True and out['duration'] == 1.0
    assert out['parameters'] == list(MODEL_PARAMETERS)
    assert set(out['metrics']) == set(METRIC_NAMES)
    assert out['rms_error'] == expected.summary['rms_error']
    assert out['worst']['run'] == expected.worst
    np.testing.assert_allclose(out['worst']['metrics']['rms_error'], expected.summary['rms_error']['max'])
    assert set(out['worst']['parameters']) == set(MODEL_PARAMETERS)


@pytest.mark.parametrize('controller', ['dcsmc', 'dismc'])
def test_the_damped_laws_sweep_too(capsys, controller):
    argv = ['sweep', '--controller', controller, '--runs', '3', '--duration', '0.5', '--seed', '2', '--json']
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    expected = sweep(controller, 3, 0.2, 2, {'duration': 0.5, 'preset': 'paper'})
    assert out['controller'] == controller and out['rms_error'] == expected.summary['rms_error']


def test_text_output_names_the_distribution_and_worst_run(capsys):
    assert main(['sweep', '--runs', '4', '--duration', '0.5', '--seed', '9']) == 0
    out = capsys.readouterr().out
    expected = sweep('ismc', 4, 0.2, 9, {'duration': 0.5})
    assert 'ismc  4 plants' in out and '+/- 20 % of nominal (efficiencies at most 1; seed 9)' in out
    row = next(line for line in out.splitlines() if line.strip().startswith('rms_error'))
    numbers = [float(v) for v in row.split()[1:]]
    summary = expected.summary['rms_error']
    np.testing.assert_allclose(numbers, [summary[k] for k in ('mean', 'p50', 'p95', 'max')], rtol=1e-4)
    assert f'worst run {expected.worst}:' in out
