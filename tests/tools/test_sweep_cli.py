"""``flm sweep`` on the command line: output, JSON, one-line errors with exit code 2, and the
estimates it says on stderr (one line per stage) without changing what it prints."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import rosutil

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


def test_the_console_script_says_its_estimates_and_prints_the_same_result():
    # Through the real executable, stderr not a terminal: one estimate line per stage, no bar,
    # and stdout the JSON it always was (the library's result, bit for bit).
    result = rosutil.run_script('flm', 'sweep', '--runs', '300', '--duration', '1.5', '--seed', '4',
                                '--json', timeout=300, check=True)
    out = json.loads(result.stdout)
    expected = sweep('ismc', 300, 0.2, 4, {'duration': 1.5})
    assert out['metrics'] == expected.summary and out['worst']['run'] == expected.worst
    lines = result.stderr.splitlines()
    assert '\r' not in result.stderr and len(lines) == 2, result.stderr
    plants = re.fullmatch(r'flm sweep: building 300 plants, about ([0-9.]+) (s|min|h) \(measured: '
                          r'the first (\d+) plants in ([0-9.]+) s\)', lines[0])
    samples = re.fullmatch(r'flm sweep: 300 runs x 1500 samples, about ([0-9.]+) (s|min|h) '
                           r'\(measured: the first (\d+) samples in ([0-9.]+) s\)', lines[1])
    assert plants and samples, lines
    # Measured on whole steps of each stage: plants every 1 % (3), samples in blocks of
    # 262144 // 300 = 873 (the first block is already past 5 % of 1500).
    assert int(plants.group(3)) % 3 == 0 and 0 < int(plants.group(3)) <= 300
    assert int(samples.group(3)) == 873
    # The estimate is the measured pace scaled to the whole stage.
    seconds = float(samples.group(1)) * {'s': 1, 'min': 60, 'h': 3600}[samples.group(2)]
    assert seconds == pytest.approx(float(samples.group(4)) * 1500 / 873, abs=0.06, rel=0.06)


def test_text_output_is_unchanged_by_the_estimates(capsys):
    assert main(['sweep', '--runs', '4', '--duration', '0.5', '--seed', '9']) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith('ismc  4 plants')
    assert not any(line.startswith('flm sweep: ') for line in captured.out.splitlines())
    assert [line.split(',')[0] for line in captured.err.splitlines()] == [
        'flm sweep: building 4 plants', 'flm sweep: 4 runs x 500 samples']
