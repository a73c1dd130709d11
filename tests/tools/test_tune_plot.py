"""The Pareto plot of ``flm tune``: one panel per pair of objectives, the paper's gains marked."""

from __future__ import annotations

import numpy as np

from flm_tools.tune_plot import front_figure


def _document():
    def point(index, rms, chattering, deflection, labels=()):
        robust = {'rms_error': rms, 'chattering': chattering, 'peak_deflection': deflection}
        return {'index': index, 'labels': list(labels), 'robust': robust}

    return {'controller': 'ismc', 'objectives': ['rms_error', 'chattering', 'peak_deflection'],
            'statistic': 'p90', 'draws': 32, 'uncertainty': 0.2, 'evaluations': 800,
            'front': [point(0, 0.006, 600.0, 0.17, ['best_rms_error']), point(1, 0.01, 100.0, 0.05),
                      point(2, 0.02, 4.0, 0.04, ['best_chattering'])],
            'paper': point(-1, 1.05, 29.0, 1.55, ['paper'])}


def test_panels_points_and_the_paper_star():
    figure = front_figure(_document())
    axes = figure.axes
    assert [(a.get_xlabel(), a.get_ylabel()) for a in axes] == [
        ('p90 rms_error (rad)', 'p90 chattering (V/s)'),
        ('p90 rms_error (rad)', 'p90 peak_deflection (rad)'),
        ('p90 chattering (V/s)', 'p90 peak_deflection (rad)')]
    first = axes[0]
    front, chosen, paper = first.collections[:3]
    np.testing.assert_array_equal(front.get_offsets(), [[0.006, 600.0], [0.01, 100.0], [0.02, 4.0]])
    np.testing.assert_array_equal(chosen.get_offsets(), [[0.006, 600.0], [0.02, 4.0]])
    np.testing.assert_array_equal(paper.get_offsets(), [[1.05, 29.0]])
    assert first.get_xscale() == 'log' and first.get_yscale() == 'log'
    assert sorted(t.get_text() for t in first.texts) == ['0', '2']
