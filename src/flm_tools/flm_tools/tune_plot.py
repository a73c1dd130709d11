"""The Pareto plot of ``flm tune``: the front's objectives pairwise, the paper's gains marked.

Works on the ``front.json`` document (:meth:`flm_core.tune_problem.TuneResult.as_dict`), so a front can be
re-plotted from its file. Built on the Agg canvas without ``pyplot``, like :mod:`flm_tools.plots`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from itertools import combinations
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from flm_core.metrics import METRIC_NAMES

__all__ = ['front_figure', 'save_front_figure']


def _unit(metric: str) -> str:
    meaning = METRIC_NAMES.get(metric, '')
    return meaning[meaning.rfind('(') + 1:-1] if meaning.endswith(')') else ''


def front_figure(document: Mapping) -> Figure:
    """One panel per pair of objectives: front points, labelled choices, the paper's gains.

    Axes are logarithmic where every value is positive.

    Parameters
    ----------
    document : mapping
        A ``front.json`` document.

    Returns
    -------
    matplotlib.figure.Figure
    """
    objectives = list(document['objectives'])
    pairs = list(combinations(objectives, 2)) or [(objectives[0], objectives[0])]
    figure = Figure(figsize=(4.6 * len(pairs), 4.2), layout='constrained')
    FigureCanvasAgg(figure)
    statistic = document['statistic']
    front = document['front']
    paper = document['paper']
    for k, (a, b) in enumerate(pairs):
        axes = figure.add_subplot(1, len(pairs), k + 1)
        axes.scatter([p['robust'][a] for p in front], [p['robust'][b] for p in front], s=14,
                     color='tab:blue', label=f'front ({len(front)} points)')
        for p in front:
            if p['labels']:
                axes.annotate(f"{p['index']}", (p['robust'][a], p['robust'][b]), fontsize=7,
                              xytext=(3, 3), textcoords='offset points')
        chosen = [p for p in front if p['labels']]
        axes.scatter([p['robust'][a] for p in chosen], [p['robust'][b] for p in chosen], s=40,
                     facecolors='none', edgecolors='black', label='YAML written')
        axes.scatter([paper['robust'][a]], [paper['robust'][b]], marker='*', s=160,
                     color='tab:red', label="paper's gains", zorder=5)
        # the paper's gains can sit decades away from the front (an unstable tail of plants)
        for name, scale in ((a, axes.set_xscale), (b, axes.set_yscale)):
            values = [p['robust'][name] for p in front] + [paper['robust'][name]]
            if min(values) > 0.0:
                scale('log')
        axes.set_xlabel(f'{statistic} {a} ({_unit(a)})')
        axes.set_ylabel(f'{statistic} {b} ({_unit(b)})')
        axes.grid(True, alpha=0.3)
        if k == 0:
            axes.legend(fontsize=7)
    figure.suptitle(f"flm tune {document['controller']}: {document['draws']} plants within "
                    f"+/-{100 * document['uncertainty']:g} %, {statistic} over the draws, "
                    f"{document['evaluations']} candidates", fontsize=10)
    return figure


def save_front_figure(document: Mapping, path: str | os.PathLike[str]) -> Path:
    """Write :func:`front_figure` as a PNG and return its path."""
    path = Path(path)
    front_figure(document).savefig(path, format='png', dpi=110)
    return path
