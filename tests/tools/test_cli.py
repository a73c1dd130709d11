"""``flm sim`` and ``flm table --offline``: output, exit codes and one-line errors."""
from __future__ import annotations

import json

import pytest

from flm_core.metrics import METRIC_NAMES
from flm_tools.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_sim_json_has_the_metric_names(capsys):
    code, out, err = run(capsys, 'sim', '--controller', 'csmc', '--duration', '1', '--json')
    assert code == 0 and err == ''
    data = json.loads(out)
    assert set(METRIC_NAMES) <= set(data)
    assert data['controller'] == 'csmc' and data['duration'] == 1.0 and data['law'] == 'model'


def test_sim_text_prints_every_metric(capsys):
    code, out, _ = run(capsys, 'sim', '--duration', '0.5', '--set', 'switching_gain=8.0')
    assert code == 0
    for name in METRIC_NAMES:
        assert f'  {name} ' in out


@pytest.mark.parametrize('argv,fragment', [
    (['--set', 'bogus=1'], "unknown parameter 'bogus'"),
    (['--set', 'exponent=1.5'], "'exponent' = 1.5"),
    (['--set', 'exponent=1.5'], 'allowed range (0, 1)'),
    (['--set', 'switching_gain=-1'], "'switching_gain'"),
    (['--set', 'lambda=nan'], 'must be finite'),
    (['--set', 'initial_state=[0.1, 0]'], 'exactly 4 elements'),
    (['--set', 'switching_gain'], 'must be NAME=VALUE'),
    (['--duration', 'inf'], "'duration'"),
    (['--rate', '0.5'], "'rate'"),
], ids=['unknown', 'exponent', 'exponent-range', 'negative', 'nan', 'length', 'no-equals', 'inf', 'rate'])
def test_sim_bad_settings_exit_2_with_one_line(capsys, argv, fragment):
    code, out, err = run(capsys, 'sim', *argv)
    assert code == 2 and out == ''
    line = one_line_error(err)
    assert line.startswith('flm sim: error: ')
    assert fragment in line


def test_table_offline_text(capsys):
    code, out, err = run(capsys, 'table', '--offline', '--duration', '2')
    assert code == 0 and err == ''
    lines = out.splitlines()
    assert 'horizon 2 s at 1000 Hz' in lines[0] and 'law=model' in lines[0]
    assert [line.split()[:2] for line in lines[2:6]] == [
        ['C-SMC', 'without'], ['C-SMC', 'with'], ['I-SMC', 'without'], ['I-SMC', 'with']]
    assert [line.split()[3] for line in lines[2:6]] == ['0.0099', '0.0129', '0.0082', '0.0098']


def test_table_offline_json_and_out_files(capsys, tmp_path):
    out_dir = tmp_path / 'table'
    code, out, _ = run(capsys, 'table', '--offline', '--duration', '1.5', '--json',
                       '--out', str(out_dir))
    assert code == 0
    data = json.loads(out)
    assert data['horizon'] == 1.5 and data['source'] == 'offline'
    assert [row['paper_rms'] for row in data['rows']] == [0.0099, 0.0129, 0.0082, 0.0098]
    for row in data['rows']:
        assert set(METRIC_NAMES) <= set(row['metrics'])
        assert row['ratio'] == pytest.approx(row['rms_error'] / row['paper_rms'], rel=1e-12)
    assert json.loads((out_dir / 'table3.json').read_text()) == data
    assert (out_dir / 'table3.md').read_text().count('\n| ') == 5


def test_table_offline_default_horizon_is_the_fitted_one(capsys, monkeypatch):
    from flm_bringup.commands import table as command
    from flm_core import table3 as table_module

    seen = {}

    def fake_offline_table(duration, settings):
        seen['duration'] = duration
        return table_module.offline_table(0.5, settings)

    monkeypatch.setattr(command, 'offline_table', fake_offline_table)
    code, _, _ = run(capsys, 'table', '--offline')
    assert code == 0
    assert seen['duration'] == table_module.DEFAULT_HORIZON == 35.0


def test_table_markdown(capsys):
    code, out, _ = run(capsys, 'table', '--offline', '--duration', '1', '--markdown',
                       '--set', 'law=paper')
    assert code == 0
    assert 'law=paper' in out.splitlines()[0]
    assert out.splitlines()[2] == '| controller | disturbance | ours (rad) | paper (rad) | ours / paper |'


@pytest.mark.parametrize('argv,fragment', [
    (['--offline', '--duration', '0'], "'duration' = 0.0 is outside the allowed range"),
    (['--offline', '--duration', 'nan'], "'duration' = nan must be finite"),
    (['--offline', '--set', 'duration=3'], 'fixed per case'),
    (['--offline', '--set', 'bogus=3'], "unknown parameter 'bogus'"),
    (['--offline', '--set', 'exponent=0'], "'exponent'"),
], ids=['zero', 'nan', 'duration-set', 'unknown', 'exponent'])
def test_table_bad_arguments_exit_2_with_one_line(capsys, argv, fragment):
    code, out, err = run(capsys, 'table', *argv)
    assert code == 2 and out == ''
    line = one_line_error(err)
    assert line.startswith('flm table: error: ') and fragment in line


def test_table_out_must_be_a_directory(capsys, tmp_path):
    target = tmp_path / 'file'
    target.write_text('')
    code, _, err = run(capsys, 'table', '--offline', '--duration', '0.5', '--out', str(target))
    assert code == 2
    assert 'exists and is not a directory' in one_line_error(err)


def test_table_needs_a_source(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['table'])
    assert exit_info.value.code == 2
    assert 'one of the arguments --offline' in capsys.readouterr().err


def test_table_fit_horizon_prints_the_fit(capsys):
    code, out, _ = run(capsys, 'table', '--offline', '--fit-horizon', '--duration', '3', '--json')
    assert code == 0
    data = json.loads(out)
    # Within 1..3 s every RMS is above the paper's, so the longest horizon fits best.
    assert data['horizon'] == 3.0
    assert data['paper'] == [0.0099, 0.0129, 0.0082, 0.0098]


def test_a_logger_half_built_by_ctrl_c_says_nothing_and_other_unraisables_still_do(
        capsys, monkeypatch):
    # Ctrl-C inside rclpy's RcutilsLogger.__init__ leaves an object whose __del__ raises; the
    # command has already said it was interrupted, in one line.
    from rclpy.impl.rcutils_logger import RcutilsLogger

    from flm_tools.cli import _quiet_half_built_loggers

    class Broken:
        def __del__(self):
            raise ValueError('a real defect')

    monkeypatch.setattr('sys.unraisablehook', _quiet_half_built_loggers)
    half_built = RcutilsLogger.__new__(RcutilsLogger)  # __init__ never ran, as when interrupted
    del half_built
    assert capsys.readouterr().err == ''
    broken = Broken()
    del broken
    err = capsys.readouterr().err
    assert 'ValueError: a real defect' in err and 'Broken.__del__' in err
