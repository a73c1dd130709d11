r"""Figures of closed-loop runs, like the paper's Figs 5-12, from result objects.

Works on anything with the fields of :class:`flm_core.simulation.SimulationResult` (``controller``,
``time``, ``states``, ``voltage``, ``reference``, ``error``, ``settings``, ``metrics``): an offline
simulation or a run read back from a bag by :mod:`flm_tools.analysis`.

For each run, four figures:

``tracking``
    hub angle :math:`\theta` against the reference :math:`y_d` (the paper's Figs 5, 7, 9, 11);
``error``
    tracking error :math:`e = \theta - y_d` (Figs 6, 8, 10, 12);
``voltage``
    motor voltage applied by the amplifier;
``deflection``
    link deflection :math:`\alpha`.

Figures are built with :class:`matplotlib.figure.Figure` on the Agg canvas, never through
``pyplot``: no global figure registry, no display needed, and the functions are safe to call from
any thread. :func:`run_figures` returns the Figure objects (tests read the plotted data back from
them); :func:`save_figures` writes them as PNG.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from flm_core import extended, spillover
from flm_tools.report import CONTROLLER_LABELS, run_label, run_stem

__all__ = [
    'plot_extended',
    'plot_spillover',
    'spillover_figures',
    'FIGURE_KINDS',
    'CONTROLLER_LABELS',
    'PAPER_FIGURES',
    'run_label',
    'run_stem',
    'tracking_figure',
    'error_figure',
    'voltage_figure',
    'deflection_figure',
    'run_figures',
    'figures_for',
    'save_figures',
    'write_figures',
]

#: Figure kinds made for every run, in this order.
FIGURE_KINDS = ('tracking', 'error', 'voltage', 'deflection')

#: (controller, disturbance) -> (tracking figure, error figure) numbers in the paper.
PAPER_FIGURES = {
    ('csmc', False): (5, 6),
    ('csmc', True): (7, 8),
    ('ismc', False): (9, 10),
    ('ismc', True): (11, 12),
}

_SIZE = (8.0, 4.0)  # inches; 100 dpi -> 800 x 400 px
_DPI = 100


def _disturbed(result) -> bool:
    return bool((result.settings or {}).get('disturbance.enabled', False))


def _paper_note(result, kind: str) -> str:
    numbers = PAPER_FIGURES.get((result.controller, _disturbed(result)))
    if numbers is None or kind not in ('tracking', 'error'):
        return ''
    return f' (cf. paper Fig {numbers[0] if kind == "tracking" else numbers[1]})'


def _new_figure(title: str) -> tuple[Figure, object]:
    figure = Figure(figsize=_SIZE, dpi=_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.set_title(title)
    axes.set_xlabel('time t (s)')
    axes.grid(True, alpha=0.3)
    return figure, axes


def _finish(figure: Figure, axes, time: np.ndarray) -> Figure:
    if len(time):
        axes.set_xlim(float(time[0]), float(time[-1]))
    axes.legend(loc='best')
    return figure


def _columns(result) -> tuple[np.ndarray, np.ndarray]:
    time = np.asarray(result.time, dtype=float)
    states = np.asarray(result.states, dtype=float)
    if states.ndim != 2 or states.shape[0] != time.shape[0] or states.shape[1] < 2:
        raise ValueError(f'states has shape {states.shape}, expected ({time.shape[0]}, 4)')
    return time, states


def tracking_figure(result) -> Figure:
    r"""Hub angle :math:`\theta` and reference :math:`y_d` against time."""
    time, states = _columns(result)
    reference = np.asarray(result.reference, dtype=float)
    figure, axes = _new_figure(f'{run_label(result)}: hub angle tracking{_paper_note(result, "tracking")}')
    axes.plot(time, reference[:, 0], color='tab:gray', linestyle='--', linewidth=1.5,
              label=r'reference $y_d$ (eq 28)', gid='reference')
    axes.plot(time, states[:, 0], color='tab:blue', linewidth=1.0, label=r'hub angle $\theta$',
              gid='theta')
    axes.set_ylabel('angle (rad)')
    return _finish(figure, axes, time)


def error_figure(result) -> Figure:
    r"""Tracking error :math:`e = \theta - y_d` against time, its RMS in the legend."""
    time, _ = _columns(result)
    error = np.asarray(result.error, dtype=float)
    rms = result.metrics.get('rms_error') if result.metrics else None
    label = r'$e = \theta - y_d$'
    if rms is not None:
        label += f'  (RMS {rms:.4g} rad)'
    figure, axes = _new_figure(f'{run_label(result)}: tracking error{_paper_note(result, "error")}')
    axes.axhline(0.0, color='black', linewidth=0.5)
    axes.plot(time, error, color='tab:red', linewidth=1.0, label=label, gid='error')
    axes.set_ylabel('error (rad)')
    return _finish(figure, axes, time)


def voltage_figure(result) -> Figure:
    """Motor voltage applied over each sample (after the amplifier)."""
    time, _ = _columns(result)
    voltage = np.asarray(result.voltage, dtype=float)
    peak = result.metrics.get('peak_voltage') if result.metrics else None
    label = 'applied voltage $V_m$'
    if peak is not None:
        label += f'  (peak {peak:.4g} V)'
    figure, axes = _new_figure(f'{run_label(result)}: motor voltage')
    axes.axhline(0.0, color='black', linewidth=0.5)
    # drawstyle: the voltage is held over [t_k, t_k+1) (zero-order hold)
    axes.plot(time, voltage, color='tab:green', linewidth=0.8, drawstyle='steps-post', label=label,
              gid='voltage')
    axes.set_ylabel('voltage (V)')
    return _finish(figure, axes, time)


def deflection_figure(result) -> Figure:
    r"""Link deflection :math:`\alpha` against time."""
    time, states = _columns(result)
    peak = result.metrics.get('peak_deflection') if result.metrics else None
    label = r'link deflection $\alpha$'
    if peak is not None:
        label += f'  (peak {peak:.4g} rad)'
    figure, axes = _new_figure(f'{run_label(result)}: link deflection')
    axes.axhline(0.0, color='black', linewidth=0.5)
    axes.plot(time, states[:, 1], color='tab:purple', linewidth=1.0, label=label, gid='alpha')
    axes.set_ylabel('deflection (rad)')
    return _finish(figure, axes, time)


_BUILDERS = {
    'tracking': tracking_figure,
    'error': error_figure,
    'voltage': voltage_figure,
    'deflection': deflection_figure,
}


def run_figures(result) -> dict[str, Figure]:
    """The four figures of one run.

    Parameters
    ----------
    result : SimulationResult or an analysis result with the same fields
        The run.

    Returns
    -------
    dict
        ``{kind: Figure}`` for each kind in :data:`FIGURE_KINDS`.

    Raises
    ------
    ValueError
        If the arrays do not have matching lengths.
    """
    return {kind: _BUILDERS[kind](result) for kind in FIGURE_KINDS}


def figures_for(results: Iterable) -> dict[str, Figure]:
    """Every figure of several runs, keyed by file stem (``ismc_disturbance_error``, ...).

    Two runs with the same controller and disturbance get ``-2``, ``-3``, ... after their stem.

    Returns
    -------
    dict
        ``{stem_kind: Figure}``, runs in the given order, :data:`FIGURE_KINDS` within a run.
    """
    figures: dict[str, Figure] = {}
    seen: dict[str, int] = {}
    for result in results:
        stem = run_stem(result)
        seen[stem] = seen.get(stem, 0) + 1
        if seen[stem] > 1:
            stem = f'{stem}-{seen[stem]}'
        for kind, figure in run_figures(result).items():
            figures[f'{stem}_{kind}'] = figure
    return figures


def save_figures(figures: Mapping[str, Figure], out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """Write figures as ``<out_dir>/<name>.png`` (the directory is created).

    Returns
    -------
    dict
        ``{name: path}`` of the files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, figure in figures.items():
        path = out / f'{name}.png'
        figure.savefig(path, format='png')
        paths[name] = path
    return paths


def write_figures(results: Iterable, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """:func:`figures_for` then :func:`save_figures`: the PNG files of every run.

    Returns
    -------
    dict
        ``{name: path}``, e.g. ``{'ismc_nominal_tracking': Path('.../ismc_nominal_tracking.png')}``.
    """
    return save_figures(figures_for(results), out_dir)


def plot_extended(comparison: extended.ExtendedComparison, directory) -> dict[str, Path]:
    """Write the hub-angle, deflection and voltage figures of every run .

    Needs a comparison made with ``keep_results=True``.

    Returns
    -------
    dict
        ``{name: path}``, names ``extended_<controller>_<feedback>_<kind>`` with kind
        ``tracking`` (theta and y_d), ``deflection`` (alpha) or ``voltage`` (u).

    Raises
    ------
    ValueError
        If the comparison holds no results.
    """
    if any(row.result is None for row in comparison.rows):
        raise ValueError('plot_extended needs extended_comparison(..., keep_results=True)')
    figures = {}
    for row in comparison.rows:
        for kind, figure in run_figures(row.result).items():
            if kind in extended.FIGURE_KINDS:
                figures[f'extended_{row.controller}_{row.feedback}_{kind}'] = figure
    return save_figures(figures, directory)


#: Marker of each spillover verdict in :func:`plot_spillover`'s figures.
_VERDICT_MARKERS = {'tracks': 'o', 'limit cycle': 's', 'interlock': 'X', 'diverged': 'D'}


def spillover_figures(study: spillover.SpilloverStudy) -> dict[str, Figure]:
    """One figure per metric of the spillover study: the metric of every law and feedback per plant.

    Plants along the x axis (in :data:`flm_core.spillover.PLANTS` order), one line per law and
    feedback, a figure per disturbance setting the study has; the marker says the verdict
    (``o`` tracks, square limit cycle, ``X`` interlock, diamond diverged); the y axis is
    logarithmic. Names ``spillover_<metric>_<dist|nodist>``.
    """
    plants = [p.label for p in spillover.PLANTS if any(r.case.plant.label == p.label for r in study.rows)]
    figures = {}
    for disturbance in sorted({row.case.disturbance for row in study.rows}):
        rows = [row for row in study.rows if row.case.disturbance == disturbance]
        lines = {}
        for row in rows:
            lines.setdefault((row.case.variant.label, row.case.feedback), []).append(row)
        for metric, meaning in spillover.SPILLOVER_METRICS.items():
            title = f"{metric}, {'with' if disturbance else 'without'} disturbance"
            figure = Figure(figsize=(_SIZE[0] * 1.4, _SIZE[1]), dpi=_DPI, layout='constrained')
            FigureCanvasAgg(figure)
            axes = figure.add_subplot()
            axes.set_title(title)
            axes.set_ylabel(meaning)
            axes.grid(True, alpha=0.3)
            for (label, feedback), members in lines.items():
                x = [plants.index(row.case.plant.label) for row in members]
                y = [row.metrics[metric] if row.metrics[metric] > 0 else np.nan for row in members]
                line, = axes.plot(x, y, '-', alpha=0.6, label=f'{label}, {feedback}')
                for xi, yi, row in zip(x, y, members):
                    axes.plot([xi], [yi], _VERDICT_MARKERS[row.verdict], color=line.get_color())
            axes.set_xticks(range(len(plants)), plants, rotation=30, ha='right')
            if any(np.isfinite(row.metrics[metric]) and row.metrics[metric] > 0 for row in rows):
                axes.set_yscale('log')
            axes.legend(loc='best', fontsize='small')
            figures[f"spillover_{metric}_{'dist' if disturbance else 'nodist'}"] = figure
    return figures


def plot_spillover(study: spillover.SpilloverStudy, directory) -> dict[str, Path]:
    """Write :func:`spillover_figures` as PNG files into ``directory``; ``{name: path}``."""
    return save_figures(spillover_figures(study), directory)
