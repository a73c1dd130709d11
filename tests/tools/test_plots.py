"""plots.py and report.py on short offline runs: the files, and the data drawn is the data given."""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib.image import imread

from flm_core.simulation import simulate
from flm_tools import plots
from flm_tools.report import RunEntry, write_report

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def results():
    return [simulate(controller, {'duration': 0.5, 'disturbance.enabled': disturbance})
            for controller in ('csmc', 'ismc') for disturbance in (False, True)]


def _line(figure, gid):
    (axes,) = figure.axes
    lines = [line for line in axes.get_lines() if line.get_gid() == gid]
    assert len(lines) == 1, f'expected one line {gid!r}'
    return lines[0]


def test_run_figures_plot_exactly_the_result(results):
    result = results[3]  # I-SMC with disturbance
    figures = plots.run_figures(result)
    assert list(figures) == list(plots.FIGURE_KINDS)
    expected = {
        ('tracking', 'theta'): result.states[:, 0],
        ('tracking', 'reference'): result.reference[:, 0],
        ('error', 'error'): result.error,
        ('voltage', 'voltage'): result.voltage,
        ('deflection', 'alpha'): result.states[:, 1],
    }
    for (kind, gid), values in expected.items():
        line = _line(figures[kind], gid)
        np.testing.assert_array_equal(line.get_xdata(), result.time)
        np.testing.assert_array_equal(line.get_ydata(), values)
    # Titles name the law, the case and the paper's figure; axes carry units; legends exist.
    assert figures['tracking'].axes[0].get_title() == (
        'I-SMC with disturbance: hub angle tracking (cf. paper Fig 11)')
    assert figures['error'].axes[0].get_title().endswith('(cf. paper Fig 12)')
    for figure in figures.values():
        (axes,) = figure.axes
        assert axes.get_xlabel() == 'time t (s)'
        assert re.search(r'\((rad|V)\)$', axes.get_ylabel())
        assert axes.get_legend() is not None
    legend = [t.get_text() for t in figures['error'].axes[0].get_legend().get_texts()]
    assert f"RMS {result.metrics['rms_error']:.4g} rad" in legend[0]


def test_paper_figure_numbers(results):
    numbers = {}
    for result in results:
        titles = {kind: fig.axes[0].get_title() for kind, fig in plots.run_figures(result).items()}
        numbers[(result.controller, result.settings['disturbance.enabled'])] = tuple(
            int(re.search(r'Fig (\d+)', titles[kind]).group(1)) for kind in ('tracking', 'error'))
    assert numbers == {('csmc', False): (5, 6), ('csmc', True): (7, 8),
                       ('ismc', False): (9, 10), ('ismc', True): (11, 12)}


def test_write_figures_gives_valid_pngs(results, tmp_path):
    paths = plots.write_figures(results, tmp_path / 'figures')
    assert len(paths) == 4 * len(results)
    assert set(paths) == {f'{c}_{d}_{k}' for c in ('csmc', 'ismc') for d in ('nominal', 'disturbance')
                          for k in plots.FIGURE_KINDS}
    for path in paths.values():
        assert path.read_bytes()[:8] == PNG_SIGNATURE
        image = imread(path)
        assert image.shape[:2] == (400, 800)
        assert image.std() > 0  # not blank
    assert sorted(p.name for p in (tmp_path / 'figures').iterdir()) == sorted(p.name for p in paths.values())


def test_same_case_twice_gets_distinct_names(results):
    figures = plots.figures_for([results[0], results[0]])
    assert 'csmc_nominal_error' in figures and 'csmc_nominal-2_error' in figures
    assert len(figures) == 8


def test_mismatched_arrays_are_refused(results):
    from dataclasses import replace

    broken = replace(results[0], states=results[0].states[:-1])
    with pytest.raises(ValueError, match=r'states has shape'):
        plots.run_figures(broken)


def test_report_embeds_table_metrics_and_every_figure(results, tmp_path):
    paths = plots.write_figures(results, tmp_path / 'figures')
    bag = tmp_path / 'csmc_nominal.mcap'
    bag.write_bytes(b'x' * 2048)
    table = '| controller | ours | paper |\n|---|---:|---:|\n| C-SMC | 0.0123 | 0.0099 |'
    report = write_report(tmp_path, title='Table 3 through ROS', source='From four MCAP bags.',
                          table_markdown=table, results=results, figures=paths,
                          runs=[RunEntry('C-SMC without disturbance', bag, 12.5, 'lockstep')],
                          command='flm table --ros --out x')
    text = report.read_text()
    assert report == tmp_path / 'report.md'
    assert text.startswith('# Table 3 through ROS\n')
    assert table in text
    assert '`flm table --ros --out x`' in text
    for result in results:
        assert f"{result.metrics['rms_error']:.6g}" in text
    links = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', text)
    assert sorted(links) == sorted(f'figures/{p.name}' for p in paths.values())
    assert all((tmp_path / link).is_file() for link in links)
    for heading in ('### C-SMC without disturbance', '### I-SMC with disturbance'):
        assert heading in text
    assert ('| C-SMC without disturbance | [`csmc_nominal.mcap`](csmc_nominal.mcap) | 2.0 KiB | 12.5 s |'
            in text)
    # The settings table shows the paper's gains for every run.
    assert re.search(r'\| `switching_gain` \| 5 \| 5 \| 5 \| 5 \|', text)


def test_extended_report_names_the_observer_and_its_own_headings(tmp_path):
    from flm_core.extended import extended_comparison, select_variants
    from flm_tools.plots import plot_extended
    from flm_tools.report import TABLE_HEADING, run_label

    comparison = extended_comparison(0.05, feedbacks=('true_state', 'kalman'),
                                     variants=select_variants(['dismc']), keep_results=True)
    results = [row.result for row in comparison.rows]
    assert [run_label(r) for r in results] == ['D-ISMC with disturbance',
                                               'D-ISMC with disturbance, kalman observer']
    figures = plot_extended(comparison, tmp_path / 'figures')
    (axes,) = plots.run_figures(results[1])['tracking'].axes
    assert axes.get_title().startswith('D-ISMC with disturbance, kalman observer')
    headings = {'extended_dismc_true_state': 'D-ISMC, true_state', 'extended_dismc_kalman': 'D-ISMC, kalman'}
    text = write_report(tmp_path, title='t', source='s', table_markdown='| a |', results=results,
                        figures=figures, table_heading='Extended comparison',
                        headings=headings).read_text()
    assert '## Extended comparison\n' in text and TABLE_HEADING not in text
    assert text.index('### D-ISMC, true_state') < text.index('### D-ISMC, kalman')
    assert '![D-ISMC, kalman: voltage](figures/extended_dismc_kalman_voltage.png)' in text


def test_extended_figures_of_theta_alpha_and_u(tmp_path):
    from flm_core.extended import VARIANTS, extended_comparison
    from flm_tools.plots import plot_extended

    new = [v for v in VARIANTS if v.new]
    comparison = extended_comparison(0.2, feedbacks=('true_state', 'kalman'), variants=new[-1:],
                                     keep_results=True)
    paths = plot_extended(comparison, tmp_path / 'figures')
    assert sorted(paths) == sorted(f'extended_dismc_{feedback}_{kind}'
                                   for feedback in ('true_state', 'kalman')
                                   for kind in ('tracking', 'deflection', 'voltage'))
    for path in paths.values():
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_extended_figures_need_the_results():
    from flm_core.extended import VARIANTS, extended_comparison
    from flm_tools.plots import plot_extended

    paper_ismc = [v for v in VARIANTS if v.label == 'I-SMC']
    with pytest.raises(ValueError, match='keep_results=True'):
        plot_extended(extended_comparison(0.1, feedbacks=('true_state',), variants=paper_ismc), '.')
