"""The beam through the ROS graph: lockstep bags equal the offline runs, sample for sample.

``flm table --spillover --ros`` runs rows of the spillover study through the graph (recorder,
plant_node with ``link_model: beam``, observer_node for the Kalman rows, the controller), in
lockstep, each on a domain of its own, and reads the table back from the bags; the same rows are
simulated offline beside them. Issue 26's goal: bit for bit, as for the lumped model.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import rosutil

from flm_core.simulation import simulate
from flm_core.spillover import spillover_cases
from flm_tools.analysis import analyze_bag

pytestmark = pytest.mark.slow

PLANTS = ('beam N=1 z=0', 'beam N=5 z=0.02')


def test_beam_rows_through_the_graph_equal_the_offline_rows(ros_domain, tmp_path):
    duration = 1.0
    out = tmp_path / 'spill'
    result = rosutil.run_script(
        'flm', 'table', '--spillover', '--ros', '--out', out, '--duration', str(duration),
        '--controllers', 'dismc', '--feedbacks', 'true_state,kalman', '--plants', ','.join(PLANTS),
        '--disturbance', 'on', '--json', env=ros_domain, timeout=600)
    assert result.returncode == 0, result.stderr
    table = json.loads(result.stdout)
    assert table['source'] == 'ros' and len(table['rows']) == 4
    assert table['largest_difference'] == 0.0
    for case in spillover_cases(['dismc'], None, PLANTS, [True]):
        record = analyze_bag(out / f'{case.key}.mcap')
        offline = simulate('dismc', case.settings(duration))
        assert record.missing_samples == 0
        np.testing.assert_allclose(record.time, offline.time, rtol=0, atol=1e-12)  # stamp / 1e9 vs k * dt
        np.testing.assert_array_equal(record.states, offline.states)
        np.testing.assert_array_equal(record.voltage, offline.voltage)
    assert (out / 'report.md').is_file() and (out / 'figures').is_dir()


@pytest.mark.parametrize('args, message', [
    (['--link-modes', '9'], "parameter 'link_modes' = 9 is outside the allowed range [1, 8]"),
    (['--modal-damping', '-0.1'], "parameter 'modal_damping' = -0.1 is outside the allowed range"),
    (['--link-model', 'rigid'], "argument --link-model: invalid choice: 'rigid'"),
], ids=['modes', 'damping', 'model'])
def test_flm_run_refuses_a_bad_link_setting_before_anything_starts(args, message, tmp_path):
    bag = tmp_path / 'never.mcap'
    result = rosutil.run_script('flm', 'run', *args, '--duration', '0.1', '--bag', bag, timeout=60)
    assert result.returncode == 2, result
    assert message in result.stderr.strip().splitlines()[-1], result.stderr
    assert not bag.exists()
