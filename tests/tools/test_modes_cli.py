"""``flm modes`` through the installed console script: the table, --json and one-line refusals."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import rosutil

from flm_core.beam import exact_hub_beam_frequencies, natural_frequencies
from flm_core.model import FlexibleLinkParameters


def flm_modes(*argv):
    return subprocess.run([str(rosutil.venv_executable('flm')), 'modes', *argv], capture_output=True,
                          text=True, timeout=120, check=False)


def test_table_has_a_row_per_mode_with_the_frequencies():
    done = flm_modes('--modes', '6')
    assert done.returncode == 0 and done.stderr == ''
    lines = done.stdout.splitlines()
    assert lines[0].startswith('beam link, N = 6 modes')
    assert lines[1] == 'lumped model: hub locked 18.8638, hub free 29.5959'
    assert lines[2].split() == ['mode', 'hub', 'locked', 'hub', 'free', 'exact', 'free', 'rel.', 'error',
                                'damped', 'zeta', 'gauge/q']
    rows = [line.split() for line in lines[3:]]
    assert [int(row[0]) for row in rows] == list(range(1, 7))
    locked = [float(row[1]) for row in rows]
    free = [float(row[2]) for row in rows]
    exact = [float(row[3]) for row in rows]
    np.testing.assert_allclose(locked[:4], [18.863778, 118.217276, 331.011797, 648.651010], atol=1e-6)
    np.testing.assert_allclose(exact[:4], [28.962903, 120.394457, 331.779044, 649.041142], atol=1e-6)
    assert all(f >= e for f, e in zip(free, exact))
    assert all(float(row[4]) < 1e-4 for row in rows[:4])


def test_json_is_the_core_functions_numbers():
    done = flm_modes('--modes', '4', '--modal-damping', '0.02', '--gauge-position', '0.1',
                     '--set', 'k_stiff=2.0', '--json')
    assert done.returncode == 0 and done.stderr == ''
    data = json.loads(done.stdout)
    assert (data['link_modes'], data['modal_damping'], data['gauge_position']) == (4, 0.02, 0.1)
    params = FlexibleLinkParameters(k_stiff=2.0)
    modes = data['modes']
    assert [row['mode'] for row in modes] == [1, 2, 3, 4]
    np.testing.assert_allclose([row['hub_free'] for row in modes], natural_frequencies(params, 4),
                               rtol=1e-15)
    np.testing.assert_allclose([row['hub_locked'] for row in modes],
                               natural_frequencies(params, 4, hub='locked'), rtol=1e-15)
    np.testing.assert_allclose([row['hub_free_exact'] for row in modes],
                               exact_hub_beam_frequencies(params, 4), rtol=1e-15)
    assert data['lumped_hub_locked'] == pytest.approx((2.0 / params.j_link) ** 0.5, rel=1e-15)
    # the higher modes carry the modal damping; the first is the motor's (back-emf) much more
    assert all(abs(row['damping_ratio'] - 0.02) < 2e-3 for row in modes[2:])
    assert modes[0]['damping_ratio'] > 0.2


@pytest.mark.parametrize('argv, message', [
    (['--modes', '0'], "--modes 0: parameter 'link_modes' = 0 is outside the allowed range [1, 8]"),
    (['--modes', '9'], "--modes 9: parameter 'link_modes' = 9 is outside the allowed range [1, 8]"),
    (['--modes', 'x'], "--modes x: parameter 'link_modes' = 'x' does not parse; allowed [1, 8]"),
    (['--gauge-position', '-1'], "parameter 'gauge_position' = -1.0 is outside the allowed range "
                                 "[0, 0.42) (below link_length: the free tip has no curvature to read)"),
    (['--gauge-position', 'abc'], '--gauge-position abc: is not a number'),
    (['--modal-damping', '-0.5'], "--modal-damping -0.5: parameter 'modal_damping' = -0.5 is outside"),
    (['--set', 'k_stiff=0'], "parameter 'k_stiff' = 0.0 is outside the allowed range"),
    (['--set', 'switching_gain=3'], "unknown parameter 'switching_gain'"),
], ids=['zero', 'nine', 'text', 'negative-gauge', 'text-gauge', 'negative-zeta', 'k-stiff', 'not-physical'])
def test_bad_input_is_one_line_and_exit_2(argv, message):
    done = flm_modes(*argv)
    assert done.returncode == 2 and done.stdout == ''
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith('flm modes: error: ') and message in lines[0]


@pytest.mark.parametrize('argv', [['--modes', '8', '--markdown'], ['--convergence', '--markdown']],
                         ids=['modes8', 'convergence'])
def test_docs_frequency_tables_are_the_commands_output(argv):
    done = flm_modes(*argv)
    assert done.returncode == 0
    table = ''.join(line + '\n' for line in done.stdout.splitlines() if line.startswith('|'))
    assert table.count('\n') >= 10
    assert table in (Path(__file__).resolve().parents[2] / 'docs' / 'beam.md').read_text(encoding='utf-8')


def test_convergence_json_falls_from_above_to_the_exact_values():
    done = flm_modes('--convergence', '--json')
    assert done.returncode == 0
    data = json.loads(done.stdout)
    exact = np.array(data['exact'])
    np.testing.assert_allclose(exact, exact_hub_beam_frequencies(FlexibleLinkParameters(), 4), rtol=1e-15)
    previous = np.full(4, np.inf)
    for n in range(1, 9):
        values = np.array(data['hub_free'][str(n)])
        assert values.size == min(n, 4)
        assert np.all(values >= exact[:values.size]) and np.all(values <= previous[:values.size])
        previous = np.concatenate([values, previous[values.size:]])
    assert np.all(np.array(data['hub_free']['6']) / exact - 1 < 1e-4)
