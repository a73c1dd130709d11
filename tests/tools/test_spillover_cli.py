"""``flm table --spillover`` through the installed console script: --json rows, one-line refusals."""
from __future__ import annotations

import json
import subprocess

import pytest
import rosutil

from flm_core.spillover import SPILLOVER_METRICS, VERDICTS, spillover_cases, spillover_study


def flm_table(*argv):
    return subprocess.run([str(rosutil.venv_executable('flm')), 'table', *argv], capture_output=True,
                          text=True, timeout=300, check=False)


def test_json_has_the_rows_and_the_library_numbers():
    done = flm_table('--spillover', '--plants', 'lumped,beam N=1 z=0', '--controllers', 'ismc',
                     '--feedbacks', 'true_state', '--duration', '2', '--json')
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document['duration'] == 2.0 and document['source'] == 'offline'
    keys = [row['key'] for row in document['rows']]
    assert keys == ['ismc_true_state_lumped_nodist', 'ismc_true_state_lumped_dist',
                    'ismc_true_state_beam1_z0_nodist', 'ismc_true_state_beam1_z0_dist']
    study = spillover_study(2.0, spillover_cases(['ismc'], ['true_state'],
                                                 ['lumped', 'beam N=1 z=0']))
    for row, ours in zip(document['rows'], study.rows):
        assert row['verdict'] in VERDICTS and row['verdict'] == ours.verdict
        assert set(row['metrics']) == set(SPILLOVER_METRICS)
        for name, value in row['metrics'].items():
            assert value == pytest.approx(ours.metrics[name], rel=1e-12, abs=0.0)
    # no goal rows: the goals are stated for the beam with N = 5
    assert document['goals'] == []


@pytest.mark.parametrize('argv, message', [
    (['--spillover', '--plants', 'beam N=2 z=0'], "plant 'beam N=2 z=0' is not one of lumped, "),
    (['--spillover', '--disturbance', 'x'], "--disturbance 'x' is not one of both, on, off"),
    (['--spillover', '--extended'], '--spillover and --extended are two different tables'),
    (['--spillover', '--set', 'link_model=beam'], '--set link_model=... is set per row'),
], ids=['plant-outside-the-study', 'disturbance', 'with-extended', 'set-link-model'])
def test_bad_input_is_one_line_and_exit_2(argv, message):
    done = flm_table(*argv, '--duration', '0.1')
    assert done.returncode == 2 and done.stdout == ''
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith('flm table: error: ') and message in lines[0], lines[0]
