"""``flm table --extended``: the comparison of issue 8 from the command line, its files and errors."""
from __future__ import annotations

import json
import math

import pytest
from numpy.testing import assert_allclose

from flm_core.extended import (
    EXTENDED_CONDITIONS,
    EXTENDED_METRICS,
    FEEDBACKS,
    FIGURE_KINDS,
    VARIANTS,
    extended_comparison,
    render_extended_markdown,
)
from flm_tools.cli import main

DURATION = 0.3


def run(capsys, *argv):
    code = main(['table', *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope='module')
def comparison():
    return extended_comparison(DURATION)


def test_text_is_the_comparison_table(capsys, comparison):
    code, out, err = run(capsys, '--extended', '--duration', str(DURATION))
    assert code == 0
    assert err.strip() == f'flm table --extended: {len(VARIANTS) * len(FEEDBACKS)} offline runs of 0.3 s'
    assert out.splitlines() == comparison.text_rows()
    assert sum(line.startswith('goal ') for line in out.splitlines()) == len(comparison.goals) == 12


def test_json_holds_rows_goals_and_conditions(capsys, comparison):
    code, out, _ = run(capsys, '--extended', '--duration', str(DURATION), '--json')
    assert code == 0
    data = json.loads(out)
    assert data == json.loads(json.dumps(comparison.as_dict()))
    assert data['duration'] == DURATION and data['conditions'] == EXTENDED_CONDITIONS
    assert [(r['label'], r['feedback']) for r in data['rows']] == [
        (v.label, f) for v in VARIANTS for f in FEEDBACKS]
    row = comparison.row('D-ISMC', 'kalman')
    got = next(r for r in data['rows'] if (r['label'], r['feedback']) == ('D-ISMC', 'kalman'))
    assert_allclose([got['metrics'][m] for m in EXTENDED_METRICS],
                    [row.metrics[m] for m in EXTENDED_METRICS], rtol=0, atol=0)
    assert {(g['label'], g['feedback'], g['metric']) for g in data['goals']} == {
        (g.label, g.feedback, g.metric) for g in comparison.goals}
    assert all(g['met'] == (g['reached'] <= g['target']) for g in data['goals'])


def test_set_changes_the_conditions_of_every_row(capsys):
    code, out, _ = run(capsys, '--extended', '--duration', '0.2', '--json',
                       '--set', 'uncertainty.k_stiff=1.0')
    assert code == 0
    data = json.loads(out)
    assert data['conditions'] == {**EXTENDED_CONDITIONS, 'uncertainty.k_stiff': 1.0}
    expected = extended_comparison(0.2, conditions=data['conditions'])
    assert_allclose(data['rows'][0]['metrics']['rms_error'], expected.rows[0].metrics['rms_error'],
                    rtol=0, atol=0)


def test_markdown_and_out_files(capsys, tmp_path):
    out_dir = tmp_path / 'extended'
    code, out, _ = run(capsys, '--extended', '--duration', '0.2', '--markdown', '--out', str(out_dir))
    assert code == 0
    lines = out.splitlines()
    assert lines[2] == '| controller | feedback | ' + ' | '.join(EXTENDED_METRICS) + ' |'
    goal_lines = [line for line in lines if line.startswith(('| D-CSMC, ', '| D-ISMC, '))]
    assert len(goal_lines) == 12 and all(line.endswith(('| met |', '| NOT met |')) for line in goal_lines)
    written = (out_dir / 'extended.md').read_text()
    # The file has the same tables as the printout, then a table linking every run's figures.
    assert written.startswith(out.rstrip('\n'))
    data = json.loads((out_dir / 'extended.json').read_text())
    assert len(data['rows']) == len(VARIANTS) * len(FEEDBACKS)
    pngs = sorted(p.name for p in (out_dir / 'figures').iterdir())
    assert pngs == sorted(f'extended_{v.controller}_{f}_{kind}.png'
                          for v in VARIANTS for f in FEEDBACKS for kind in FIGURE_KINDS)
    for name in pngs:
        assert f'(figures/{name})' in written
        assert (out_dir / 'figures' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_markdown_renders_nan_and_the_goals():
    small = extended_comparison(0.005, feedbacks=('true_state', 'kalman'))
    assert all(math.isnan(r.metrics['ringing_tail']) for r in small.rows)
    data = json.loads(json.dumps(small.as_dict()))
    assert all(r['metrics']['ringing_tail'] is None for r in data['rows'])
    text = render_extended_markdown(small)
    assert text.count('| D-CSMC, kalman |') == 3 and text.count('| D-ISMC, kalman |') == 3
    assert 'Deflection floor (exact hub tracking, last 10 s)' in text


@pytest.mark.parametrize('argv,fragment', [
    (['--set', 'lambda=3.0'], '--set lambda=... is set per row of the extended table'),
    (['--set', 'observer.type=kalman'], '--set observer.type=... is set per row'),
    (['--set', 'disturbance.enabled=false'], 'fixed per case'),
    (['--set', 'bogus=1'], "unknown parameter 'bogus'"),
    (['--duration', '-1'], '--duration must be a positive number of seconds, not -1.0'),
    (['--duration', 'nan'], 'not nan'),
    (['--params', 'x.yaml'], '--params is for the paper\'s cases'),
    (['--fit-horizon'], '--fit-horizon needs --offline'),
], ids=['per-row', 'observer', 'disturbance', 'unknown', 'negative', 'nan', 'params', 'fit'])
def test_bad_arguments_exit_2_with_one_line(capsys, argv, fragment):
    code, out, err = run(capsys, '--extended', *argv)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('flm table: error: ') and fragment in lines[0], err


def test_out_must_be_a_directory(capsys, tmp_path):
    target = tmp_path / 'file'
    target.write_text('')
    code, out, err = run(capsys, '--extended', '--duration', '0.1', '--out', str(target))
    assert code == 2 and out == ''
    assert err.strip() == f"flm table: error: --out {str(target)!r} exists and is not a directory"


def test_extended_is_offline_by_default_or_with_offline(capsys):
    code, out, _ = run(capsys, '--extended', '--offline', '--duration', '0.1', '--json')
    assert code == 0
    explicit = json.loads(out)
    code, out, _ = run(capsys, '--extended', '--duration', '0.1', '--json')
    assert code == 0 and json.loads(out) == explicit and explicit['source'] == 'offline'
    with pytest.raises(SystemExit) as exit_info:
        main(['table', '--extended', '--offline', '--ros'])
    assert exit_info.value.code == 2
    assert 'argument --ros: not allowed with argument --offline' in capsys.readouterr().err


def test_controllers_and_feedbacks_pick_rows(capsys):
    code, out, err = run(capsys, '--extended', '--duration', '0.1', '--json',
                         '--controllers', 'dismc,ismc', '--feedbacks', 'kalman')
    assert code == 0
    assert err.strip() == 'flm table --extended: 2 offline runs of 0.1 s'
    data = json.loads(out)
    assert [(r['label'], r['feedback']) for r in data['rows']] == [('I-SMC', 'kalman'),
                                                                    ('D-ISMC', 'kalman')]
    expected = extended_comparison(0.1, ('kalman',), [v for v in VARIANTS
                                                      if v.controller in ('ismc', 'dismc')])
    assert data == json.loads(json.dumps(expected.as_dict()))
    assert [g['label'] for g in data['goals']] == ['D-ISMC'] * 3


@pytest.mark.parametrize('argv,fragment', [
    (['--extended', '--ros'], '--extended --ros needs --out DIR'),
    (['--extended', '--ros', '--out', 'x', '--params', 'p.yaml'], '--params is for the paper'),
    (['--extended', '--ros', '--out', 'x', '--set', 'lambda=3.0'], '--set lambda=... is set per row'),
    (['--extended', '--ros', '--out', 'x', '--controllers', 'smc'],
     "controller 'smc' is not one of csmc, ismc, dcsmc, dismc"),
    (['--extended', '--ros', '--out', 'x', '--feedbacks', 'ekf'], "feedback 'ekf' is not one of"),
    (['--extended', '--feedbacks', ','], '--controllers and --feedbacks must each name at least one'),
    (['--extended', '--ros', '--out', 'x', '--duration', '0'], '--duration must be a positive'),
    (['--offline', '--controllers', 'csmc'], '--controllers picks rows of --extended'),
    (['--ros', '--out', 'x', '--feedbacks', 'kalman'], '--feedbacks picks rows of --extended'),
    (['--extended', '--offline', '--fit-horizon'], "--fit-horizon is for the paper's Table 3"),
    (['--offline', '--no-compose'], '--no-compose says how --ros runs each rig'),
    (['--extended', '--compose'], '--compose says how --ros runs each rig'),
], ids=['no-out', 'params', 'per-row', 'controller', 'feedback', 'empty', 'duration',
        'controllers-offline', 'feedbacks-ros', 'fit', 'no-compose-offline', 'compose-offline'])
def test_ros_and_row_options_exit_2_with_one_line(capsys, tmp_path, monkeypatch, argv, fragment):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ''
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('flm table: error: ') and fragment in lines[0], err
    assert not (tmp_path / 'x').exists(), 'nothing is started or written on a usage error'


@pytest.mark.parametrize('argv,compose', [([], True), (['--compose'], True), (['--no-compose'], False)],
                         ids=['default', 'compose', 'no-compose'])
def test_table_ros_composes_unless_told_not_to(capsys, tmp_path, monkeypatch, argv, compose):
    import types

    from flm_bringup import tables
    from flm_core.table3 import offline_table

    calls = []

    def ros_table(out, duration, **kwargs):
        calls.append(kwargs)
        return types.SimpleNamespace(table=offline_table(0.1), report=tmp_path / 'report.md')

    monkeypatch.setattr(tables, 'ros_table', ros_table)
    code, out, err = run(capsys, '--ros', '--out', str(tmp_path / 'x'), '--duration', '0.1', *argv)
    assert code == 0, err
    assert [call['compose'] for call in calls] == [compose]
    # the report's command line says how it ran
    assert calls[0]['command'].endswith('--no-compose') == (not compose)


def test_help_documents_extended_ros(capsys):
    with pytest.raises(SystemExit):
        main(['table', '--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert '--extended --ros --out DIR runs every row as node processes' in text
    assert '--controllers LIST' in text and '--feedbacks LIST' in text
