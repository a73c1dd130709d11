"""``flm tune`` through the real ``flm`` executable: outputs, and one-line errors with exit code 2."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from flm_core.simulation import all_specs, simulate
from flm_core.tune import tune
from flm_core.tune_problem import make_problem

FLM = Path(sys.executable).parent / 'flm'
#: A small budget on a short horizon: the outputs, not the optimum, are under test.
SMALL = ['--draws', '4', '--population', '6', '--generations', '2', '--duration', '0.5',
         '--disturbance', '--seed', '3']


def _flm(*argv, timeout=300):
    return subprocess.run([str(FLM), 'tune', *map(str, argv)], capture_output=True, text=True,
                          timeout=timeout, check=False)


@pytest.fixture(scope='module')
def small_front(tmp_path_factory):
    """One ``flm tune`` front of the SMALL budget in batches of 8 runs (3 batches of 2 candidates
    a generation), written once for the tests that only read it."""
    out = tmp_path_factory.mktemp('small') / 'front'
    done = _flm(*SMALL, '--batch-runs', '8', '--out', out)
    assert done.returncode == 0, done.stderr
    return out


def _copy(front: Path, tmp_path: Path) -> Path:
    """A test's own copy of a front, to change or to verify into."""
    return Path(shutil.copytree(front, tmp_path / 'front'))


def _flatten(tree, prefix=''):
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat


def test_outputs_front_json_plot_and_loadable_params(tmp_path):
    out = tmp_path / 'front'
    done = _flm(*SMALL, '--preset', 'bench', '--out', out)
    assert done.returncode == 0, done.stderr
    assert 'front of' in done.stdout and "vs the paper's gains" in done.stdout
    assert 'flm tune' not in done.stderr        # no progress bar when stderr is not a terminal
    document = json.loads((out / 'front.json').read_text())
    # the same problem through the library gives the same front, number for number
    problem = make_problem('ismc', draws=4, seed=3,
                           settings={'preset': 'bench', 'duration': 0.5, 'disturbance.enabled': True})
    expected = tune(problem, population=6, generations=2).as_dict()
    assert [p['robust'] for p in document['front']] == [p['robust'] for p in expected['front']]
    assert document['paper']['gains'] == {'switching_gain': 5.0, 'lambda': 2.0, 'exponent': 0.5}
    assert document['constraints'][0] == {'metric': 'peak_voltage', 'below': 10.0, 'on': 'worst draw',
                                          'why': document['constraints'][0]['why']}
    assert (out / 'front.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    chosen = [p for p in document['front'] if p['labels']]
    assert chosen and all(p['yaml'] == f"point_{p['index']}.yaml" for p in chosen)
    assert all(p['yaml'] is None for p in document['front'] if not p['labels'])
    for point in chosen:
        sections = yaml.safe_load((out / point['yaml']).read_text())
        assert set(sections) == {'plant_node', 'ismc_node'}
        controller = _flatten(sections['ismc_node']['ros__parameters'])
        plant = _flatten(sections['plant_node']['ros__parameters'])
        assert {k: controller[k] for k in point['gains']} == point['gains']
        assert plant['preset'] == 'bench' and plant['amplifier.voltage_limit'] == 10.0
        assert controller['state_topic'] == 'flm/joint_states' and controller['use_sim_time'] is True
        # the file alone reproduces the point's nominal metrics offline
        specs = all_specs('bench')
        settings = {k: v for k, v in {**plant, **controller}.items() if k in specs and k != 'rate'}
        assert simulate('ismc', {**settings, 'duration': 0.5}).metrics == pytest.approx(
            point['nominal'], rel=1e-12)


def test_yaml_passes_the_launchers_params_check(small_front):
    pytest.importorskip('rclpy')
    from flm_bringup.params import check_params_file

    out = small_front
    document = json.loads((out / 'front.json').read_text())
    for point in document['front']:
        if point['yaml']:
            check_params_file(out / point['yaml'], ('recorder', 'plant_node', 'ismc_node'))


def test_json_and_progress(tmp_path):
    done = _flm(*SMALL, '--out', tmp_path / 'a', '--json', '--progress')
    assert done.returncode == 0, done.stderr
    document = json.loads(done.stdout)
    assert document == json.loads((tmp_path / 'a' / 'front.json').read_text())
    assert document['evaluations'] == 12
    # tqdm's last line: the generation count, evaluations/s and the front size
    size = len(document['front'])
    assert '2/2' in done.stderr and 'eval/s' in done.stderr and f'front {size}' in done.stderr


@pytest.mark.parametrize(('argv', 'message'), [
    (['--bounds', 'switching_gain=-1:30'],
     "bounds of 'switching_gain' = -1:30 leave its allowed range [0, 10000]"),
    (['--bounds', 'exponent=0.5:1'], "bounds of 'exponent' = 0.5:1 leave its allowed range (0, 1)"),
    (['--bounds', 'lambda=3'], "--bounds 'lambda=3' must be NAME=LOW:HIGH"),
    (['--bounds', 'lambda=a:b'], "--bounds 'lambda=a:b' must be NAME=LOW:HIGH"),
    (['--variables', 'switching_gain,k_stiff'], "'k_stiff' is not a tunable parameter of ismc"),
    (['--objectives', 'rms_error,smoothness'], "objective 'smoothness' is not a metric"),
    (['--objectives', ','], '--objectives names nothing'),
    (['--statistic', 'p95'], "statistic 'p95' is not one of p90, worst, mean"),
    (['--draws', '0'], '--draws must be at least 1, got 0'),
    (['--uncertainty', '1.5'], 'uncertainty = 1.5 must be in [0, 0.9]'),
    (['--set', 'lambda=3.0'], "'lambda' is a decision variable; it cannot also be fixed"),
    (['--workers', '0'], '--workers must be at least 1, got 0'),
    (['--workers', '2', '--scheduler', 'tcp://127.0.0.1:1'], '--workers and --scheduler exclude each other'),
    (['--scheduler', 'tcp://127.0.0.1:9'], '--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler'),
], ids=['bound-below-spec', 'open-bound', 'no-colon', 'not-numbers', 'physical', 'objective',
        'no-objective', 'statistic', 'draws', 'uncertainty', 'fixed-and-tuned', 'workers',
        'both-engines', 'no-scheduler'])
def test_bad_options_exit_2_with_one_line(argv, message, tmp_path):
    out = tmp_path / 'front'
    done = _flm(*SMALL, '--out', out, *argv)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith('flm tune: error: ') and message in lines[0], lines[0]
    assert 'Traceback' not in done.stderr and done.stdout == ''
    assert not (out / 'front.json').exists()


def test_a_used_out_directory_is_refused_and_kept(tmp_path):
    out = tmp_path / 'front'
    out.mkdir()
    (out / 'notes.txt').write_text('mine')
    done = _flm(*SMALL, '--out', out)
    assert done.returncode == 2
    assert done.stderr.strip() == (f'flm tune: error: --out {out} exists and is not an empty directory '
                                   '(a front is never overwritten): choose another')
    assert (out / 'notes.txt').read_text() == 'mine' and not (out / 'front.json').exists()


@pytest.mark.parametrize(('point', 'message'), [
    ('99', '--verify 99: no such point in the front'),
    ('middle', '--verify middle: no such point in the front'),
], ids=['index', 'label'])
def test_verify_of_an_unknown_point_exits_2(point, message, small_front, tmp_path):
    out = _copy(small_front, tmp_path)
    done = _flm('--verify', point, '--out', out)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and 'labels best_' in lines[0]


def test_verify_without_a_front_exits_2(tmp_path):
    done = _flm('--verify', 'knee', '--out', tmp_path / 'none')
    assert done.returncode == 2
    missing = tmp_path / 'none'
    assert done.stderr.strip() == (f"flm tune: error: --verify: no front at {missing / 'front.json'} "
                                   f'(run flm tune --out {missing} first)')


def test_same_seed_same_front_bit_for_bit_with_workers_2(small_front, tmp_path):
    """The real executable on a local Dask cluster of 2 worker processes gives the embedded front."""
    cluster = tmp_path / 'cluster'
    done = _flm(*SMALL, '--batch-runs', '8', '--out', cluster, '--workers', '2')
    assert done.returncode == 0, done.stderr
    assert (cluster / 'front.json').read_bytes() == (small_front / 'front.json').read_bytes()
    a = json.loads((small_front / 'front.json').read_text())
    assert np.isfinite([p['robust']['rms_error'] for p in a['front']]).all()


def test_verify_of_a_point_without_yaml_exits_2(small_front, tmp_path):
    out = _copy(small_front, tmp_path)
    path = out / 'front.json'
    document = json.loads(path.read_text())
    document['front'][0].update(labels=[], yaml=None)
    path.write_text(json.dumps(document))
    done = _flm('--verify', '0', '--out', out)
    assert done.returncode == 2
    assert done.stderr.strip() == ('flm tune: error: --verify 0: point 0 has no params YAML (only the '
                                   'labelled points have one)')
