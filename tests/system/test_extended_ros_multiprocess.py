"""Layer 3: ``flm table --extended --ros`` runs rows of issue 8's table as node processes.

A short horizon and two rows (D-ISMC with the true state, and through observer_node with the Kalman
filter) keep it to about a minute; the numbers from the bags must be the offline table's exactly.
``flm`` is started through the ``processes`` fixture, so "no process left" is checked the moment it
has exited (as in test_run_multiprocess.py).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import rosutil
from numpy.testing import assert_allclose, assert_array_equal

pytest.importorskip('rclpy')

from flm_bringup.runner import sample_problems  # noqa: E402
from flm_bringup.tables import observer_problems  # noqa: E402
from flm_core.extended import (  # noqa: E402
    EXTENDED_CONDITIONS,
    EXTENDED_METRICS,
    FIGURE_KINDS,
    extended_comparison,
    row_settings,
    select_variants,
)
from flm_core.simulation import simulate  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402

pytestmark = [pytest.mark.slow]

#: Wall-clock budget of the command on a loaded 2-core machine (lockstep at 100-300 samples/s).
BUDGET = 900
DURATION = 2.0
FEEDBACKS = ('true_state', 'kalman')


def _finish(process, processes, timeout=BUDGET):
    status = process.wait(timeout=timeout)
    left = rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, processes.token)
    assert left == [], 'processes left running after flm exited'
    return status


def test_extended_rows_through_the_ros_graph_equal_the_offline_rows(processes, tmp_path):
    out = tmp_path / 'extended'
    table = processes.start('flm', 'table', '--extended', '--ros', '--out', out, '--duration',
                            str(DURATION), '--controllers', 'dismc', '--feedbacks', ','.join(FEEDBACKS),
                            '--json')
    assert _finish(table, processes) == 0, table.describe()
    printed = json.loads(table.stdout())
    variants = select_variants(['dismc'])
    offline = extended_comparison(DURATION, FEEDBACKS, variants)
    assert printed['source'] == 'ros' and printed['duration'] == DURATION
    assert printed['conditions'] == EXTENDED_CONDITIONS
    assert [(r['label'], r['feedback']) for r in printed['rows']] == [('D-ISMC', f) for f in FEEDBACKS]
    # The samples are the offline ones bit for bit (below); a metric may still differ in its last
    # bit: the bag's times are stamp / 1e9, the simulator's k * period * 1e-9, and the chattering
    # divides by the horizon taken from them (1e-16 seen over 30 s).
    names = list(EXTENDED_METRICS)
    for ours, expected in zip(printed['rows'], offline.rows):
        assert_allclose([ours['metrics'][n] for n in names], [expected.metrics[n] for n in names],
                        rtol=1e-12, atol=0)
        assert ours['offline'] == {n: expected.metrics[n] for n in names}
        assert all(abs(ours['difference'][n]) <= 1e-12 * abs(expected.metrics[n]) for n in names)
    assert printed['largest_difference'] <= 1e-15

    # The bags alone hold each run, sample for sample the offline one.
    variant = variants[0]
    for feedback in FEEDBACKS:
        bag = out / f'dismc_{feedback}.mcap'
        record = analyze_bag(bag)
        assert sample_problems(record, DURATION) == ''
        assert record.counters.get('watchdog_trips') == 0
        expected = simulate('dismc', row_settings(variant, feedback, DURATION))
        assert_array_equal(record.states, expected.states)
        assert_array_equal(record.voltage, expected.voltage)
        assert record.parameters['/plant_node']['preset'] == 'bench'
        assert record.parameters['/plant_node']['uncertainty.k_stiff'] == 1.2
        observed = '/observer_node' in record.parameters
        assert observed == (feedback == 'kalman')
        assert record.parameters['/dismc_node']['state_topic'] == (
            'flm/observer/joint_states' if observed else 'flm/joint_states')
        if observed:
            assert observer_problems(bag) == ''
    # The run moved: the hub follows the reference away from x(0) = [0.1, 0, 0, 0].
    assert np.ptp(record.states[:, 0]) > 0.1

    pngs = sorted(p.name for p in (out / 'figures').glob('*.png'))
    assert pngs == sorted(f'extended_dismc_{f}_{kind}.png' for f in FEEDBACKS for kind in FIGURE_KINDS)
    report = (out / 'report.md').read_text()
    for png in pngs:
        assert f'](figures/{png})' in report
    assert '## Extended comparison' in report and '| D-ISMC | kalman |' in report
    assert 'The offline simulator (flm table --extended --duration 2) gives the same rows' in report
    assert json.loads((out / 'extended.json').read_text()) == printed
    assert '| D-ISMC | kalman | ' in (out / 'extended.md').read_text()
    err = table.stderr()
    assert 'flm table --extended --ros: 2 runs of 2 s through the ROS graph' in err
    assert '[2/2] D-ISMC kalman [' in err and 'Traceback' not in err
