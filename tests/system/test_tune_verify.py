"""Layer 3: ``flm tune --verify POINT`` runs a tuned point through the ROS graph (``flm run`` in
lockstep: recorder, plant_node and ismc_node processes loading the point's params YAML) and checks
the bag's metrics against the offline run."""

from __future__ import annotations

import json

import pytest
import rosutil

pytest.importorskip('rclpy')

from flm_core.simulation import simulate  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402

pytestmark = [pytest.mark.slow]

BUDGET = 900


def _finish(process, processes, timeout=BUDGET):
    status = process.wait(timeout=timeout)
    left = rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, processes.token)
    assert left == [], 'processes left running after flm exited'
    return status


@pytest.mark.parametrize(('controller', 'extra'), [
    ('ismc', ()),
    # a damped law fed back by the observer: flm run --controller dismc --observer
    ('dismc', ('--controller', 'dismc', '--feedback', 'observer')),
], ids=['ismc', 'dismc-observer'])
def test_verify_runs_the_knee_through_ros_and_matches_offline(processes, tmp_path, controller, extra):
    out = tmp_path / 'front'
    tuned = processes.start('flm', 'tune', '--draws', '4', '--population', '6', '--generations', '2',
                            '--duration', '1', '--disturbance', '--preset', 'bench', *extra,
                            '--out', out)
    assert _finish(tuned, processes) == 0, tuned.describe()
    document = json.loads((out / 'front.json').read_text())
    knee = next(p for p in document['front'] if 'knee' in p['labels'])
    assert knee['gains'] != document['paper']['gains']

    verify = processes.start('flm', 'tune', '--verify', 'knee', '--out', out, '--json')
    assert _finish(verify, processes) == 0, verify.describe()
    printed = json.loads(verify.stdout().strip().splitlines()[-1])
    assert printed['point'] == knee['index'] and printed['equal'] is True
    assert printed['largest_relative_difference'] <= 1e-9
    offline = simulate(controller, {**document['settings'], **knee['gains']})
    for row in printed['metrics']:
        assert row['offline'] == offline.metrics[row['metric']]
        assert row['offline'] == pytest.approx(knee['nominal'][row['metric']], rel=1e-12)
        assert abs(row['ros'] - row['offline']) <= 1e-9 * abs(row['offline'])
    # the bag holds the tuned run: the nodes loaded the YAML (bench amplifier, tuned gains)
    record = analyze_bag(printed['bag'])
    assert record.settings['preset'] == 'bench'
    assert record.settings['switching_gain'] == knee['gains']['switching_gain']
    assert len(record.time) == 1000 and record.controller == controller
    if controller == 'dismc':
        assert '/observer_node' in record.parameters

