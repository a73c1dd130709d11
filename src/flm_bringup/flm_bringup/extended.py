r"""The extended comparison of issue 8: the paper's laws against the link-damping laws, on the bench.

Conditions (:data:`EXTENDED_CONDITIONS`): the ``bench`` preset (4096 counts/rev encoder, 5e-4 rad
gauge noise, +/-10 V amplifier), the paper's disturbance (eq 27), and one fixed draw of the +/-20 %
parameter uncertainty, :data:`EXTENDED_UNCERTAINTY` (stiffer link, lighter hub: the simulated plant
has ``k_stiff`` x 1.2 and ``j_eq`` x 0.8, the controllers and observers keep Table 1). Every
controller also clamps its own output at the amplifier's 10 V, which arms the I-SMC anti-windup.

Each law in :data:`VARIANTS` runs with the true state and with each observer in
:data:`FEEDBACKS`, fed by the encoder, the gauge and the applied voltage. The goals
(:data:`GOALS`) are checked for the new laws with an observer against the paper's I-SMC with the
same observer. ``flm table --extended`` prints :func:`extended_table`.

This module has no rclpy import; :func:`plot_extended` imports matplotlib only when called.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_bringup.simulation import PAPER_CASES, SimulationResult, all_specs, simulate, split_settings
from flm_controller.damping import exact_tracking_deflection
from flm_controller.references import PaperReference, make_reference
from flm_plant.plant import PlantSettings

__all__ = [
    'EXTENDED_UNCERTAINTY',
    'EXTENDED_CONDITIONS',
    'TAIL_SECONDS',
    'RINGING_CUTOFF',
    'ExtendedVariant',
    'VARIANTS',
    'FEEDBACKS',
    'GOALS',
    'EXTENDED_METRICS',
    'FIGURE_KINDS',
    'ExtendedRow',
    'GoalCheck',
    'ExtendedComparison',
    'tail_metrics',
    'extended_comparison',
    'extended_table',
    'render_extended_markdown',
    'plot_extended',
]

#: The fixed +/-20 % uncertainty draw (scale factors on the simulated plant only).
EXTENDED_UNCERTAINTY = {'uncertainty.k_stiff': 1.2, 'uncertainty.j_eq': 0.8}

#: Settings shared by every run of the comparison.
EXTENDED_CONDITIONS = {
    'preset': 'bench',
    'disturbance.enabled': True,
    'voltage_limit': 10.0,
    **EXTENDED_UNCERTAINTY,
}

#: Length of the final window of the deflection metrics (s).
TAIL_SECONDS = 10.0

#: Cut-off of the high-pass that separates the link oscillation from the forced deflection (rad/s).
RINGING_CUTOFF = 5.0


@dataclass(frozen=True)
class ExtendedVariant:
    """One law of the comparison.

    Attributes
    ----------
    label : str
        Name in the table.
    controller : str
        ``make_controller`` kind.
    settings : dict
        Gains and options on top of :data:`EXTENDED_CONDITIONS`.
    new : bool
        True for the laws the goals apply to.
    """

    label: str
    controller: str
    settings: dict = field(default_factory=dict)
    new: bool = False


#: The paper's laws with the paper's gains, and the link-damping laws as tuned in docs/damping.md.
VARIANTS = (
    ExtendedVariant('C-SMC', 'csmc'),
    ExtendedVariant('I-SMC', 'ismc'),
    ExtendedVariant('D-CSMC', 'dcsmc', {'lambda': 10.0, 'switching': 'boundary_layer',
                                        'boundary_layer': 0.3}, new=True),
    ExtendedVariant('D-ISMC', 'dismc', {'lambda': 10.0, 'switching': 'boundary_layer',
                                        'boundary_layer': 1.0}, new=True),
)

#: Feedback name -> settings. Observer tunings are the OBSERVER_SPECS defaults (docs/observers.md).
FEEDBACKS = {
    'true_state': {'feedback': 'true_state'},
    'kalman': {'feedback': 'observer', 'observer.type': 'kalman'},
    'super_twisting': {'feedback': 'observer', 'observer.type': 'super_twisting'},
}

#: Issue 8's goals: metric -> (kind, value). ``absolute``: at most the value; ``ratio``: at most the
#: value times the paper's I-SMC with the same feedback.
GOALS = {
    'rms_error': ('absolute', dict((k, v) for k, d, v in PAPER_CASES if d)['ismc']),
    'rms_deflection_tail': ('ratio', 0.1),
    'chattering': ('ratio', 0.2),
}

#: The figures :func:`plot_extended` writes per run: theta with y_d, alpha, u.
FIGURE_KINDS = ('tracking', 'deflection', 'voltage')

#: Row metrics and their meaning.
EXTENDED_METRICS = {
    'rms_error': 'RMS of theta - y_d over the whole horizon (rad)',
    'rms_deflection_tail': 'RMS of alpha over the last 10 s (rad)',
    'ringing_tail': 'RMS of alpha high-passed above 5 rad/s over the last 10 s (rad)',
    'peak_deflection': 'largest |alpha| (rad)',
    'chattering': 'sum |u[k+1] - u[k]| / horizon (V/s)',
    'rms_voltage': 'RMS of the applied voltage (V)',
}


@dataclass
class ExtendedRow:
    """One run: a law with one feedback."""

    label: str
    controller: str
    feedback: str
    metrics: dict
    result: SimulationResult | None = field(default=None, repr=False)


@dataclass(frozen=True)
class GoalCheck:
    """One goal for one new law and one observer."""

    label: str
    feedback: str
    metric: str
    target: float
    reached: float

    @property
    def met(self) -> bool:
        """True when ``reached <= target``."""
        return self.reached <= self.target


@dataclass
class ExtendedComparison:
    """The comparison's rows, goal checks and the deflection floor.

    Attributes
    ----------
    rows : list of ExtendedRow
    goals : list of GoalCheck
    deflection_floor : float
        RMS over the last 10 s of the deflection that exact hub tracking forces
        (:func:`~flm_controller.damping.exact_tracking_deflection`), rad.
    duration : float
        Horizon of every run (s).
    conditions : dict
        :data:`EXTENDED_CONDITIONS` as used.
    """

    rows: list
    goals: list
    deflection_floor: float
    duration: float
    conditions: dict

    def row(self, label: str, feedback: str) -> ExtendedRow:
        """The row of law ``label`` with ``feedback``.

        Raises
        ------
        KeyError
            If there is no such row.
        """
        for row in self.rows:
            if row.label == label and row.feedback == feedback:
                return row
        raise KeyError(f'no row {label!r} with feedback {feedback!r}')

    def as_dict(self) -> dict:
        """JSON-ready representation: horizon, conditions, floor, rows and goals (NaN as ``None``)."""
        return {
            'duration': self.duration,
            'conditions': dict(self.conditions),
            'deflection_floor': _json_number(self.deflection_floor),
            'metrics': dict(EXTENDED_METRICS),
            'rows': [{'label': row.label, 'controller': row.controller, 'feedback': row.feedback,
                      'metrics': {k: _json_number(v) for k, v in row.metrics.items()}}
                     for row in self.rows],
            'goals': [{'label': g.label, 'feedback': g.feedback, 'metric': g.metric,
                       'target': g.target, 'reached': _json_number(g.reached), 'met': g.met}
                      for g in self.goals],
        }

    def text_rows(self) -> list[str]:
        """The table as lines of text: header, one line per run, the goals."""
        names = list(EXTENDED_METRICS)
        widths = [max(len(n), 10) + 2 for n in names]
        header = f"{'controller':<11}{'feedback':<15}" + ''.join(
            f'{n:>{w}}' for n, w in zip(names, widths))
        lines = [header]
        for row in self.rows:
            lines.append(f'{row.label:<11}{row.feedback:<15}' + ''.join(
                f'{row.metrics[n]:>{w}.4g}' for n, w in zip(names, widths)))
        lines.append(f'deflection floor (exact tracking, last {TAIL_SECONDS:g} s): '
                     f'{self.deflection_floor:.4g} rad')
        for goal in self.goals:
            verdict = 'met' if goal.met else 'NOT met'
            lines.append(f'goal {goal.label} {goal.feedback} {goal.metric} <= {goal.target:.4g}: '
                         f'{goal.reached:.4g} {verdict}')
        return lines


def tail_metrics(result: SimulationResult, tail: float = TAIL_SECONDS) -> dict[str, float]:
    """The :data:`EXTENDED_METRICS` of one run.

    The tail window is the last ``tail`` seconds, or the whole run if it is shorter.
    """
    from scipy.signal import butter, sosfiltfilt

    time, alpha = result.time, result.states[:, 1]
    window = time >= time[-1] - tail + 0.5 * _sample_time(time)
    rate = 1.0 / _sample_time(time)
    metrics = {name: result.metrics[name]
               for name in ('rms_error', 'peak_deflection', 'chattering', 'rms_voltage')}
    metrics['rms_deflection_tail'] = float(np.sqrt(np.mean(alpha[window] ** 2)))
    if alpha.shape[0] > 12:
        sos = butter(2, RINGING_CUTOFF / (math.pi * rate), 'highpass', output='sos')
        ringing = sosfiltfilt(sos, alpha)[window]
        metrics['ringing_tail'] = float(np.sqrt(np.mean(ringing ** 2)))
    else:
        metrics['ringing_tail'] = math.nan
    return {name: metrics[name] for name in EXTENDED_METRICS}


def _sample_time(time: np.ndarray) -> float:
    return float(time[1] - time[0]) if time.shape[0] > 1 else 1.0


def _deflection_floor(conditions: Mapping[str, object], duration: float) -> float:
    values = all_specs(str(conditions.get('preset', 'paper'))).resolve(conditions)
    plant_values, controller_values, sim_values = split_settings(values)
    reference = make_reference(controller_values)
    if not isinstance(reference, PaperReference):
        return math.nan
    plant = PlantSettings.from_mapping(plant_values)
    rate = sim_values['rate']
    times = np.arange(int(round(duration * rate))) / rate
    times = times[times >= times[-1] - TAIL_SECONDS + 0.5 / rate]
    alpha = exact_tracking_deflection(plant.simulated, reference, plant.disturbance, times)
    return float(np.sqrt(np.mean(alpha ** 2)))


def extended_comparison(duration: float = 30.0, feedbacks: Sequence[str] = tuple(FEEDBACKS),
                        variants: Sequence[ExtendedVariant] = VARIANTS,
                        conditions: Mapping[str, object] | None = None,
                        keep_results: bool = False) -> ExtendedComparison:
    """Run every law with every feedback and check the goals.

    Parameters
    ----------
    duration : float
        Horizon of each run (s); the goals are stated for the paper's 30 s.
    feedbacks : sequence of str
        Names from :data:`FEEDBACKS`.
    variants : sequence of ExtendedVariant
        Laws; the goals need the ``'I-SMC'`` row.
    conditions : mapping, optional
        Replaces :data:`EXTENDED_CONDITIONS` (e.g. another uncertainty draw).
    keep_results : bool
        Keep each :class:`SimulationResult` on its row (for :func:`plot_extended`).

    Returns
    -------
    ExtendedComparison

    Raises
    ------
    FlmParameterError
        For an unknown feedback or an invalid setting.
    """
    from flm_plant.parameters import FlmParameterError

    conditions = dict(EXTENDED_CONDITIONS if conditions is None else conditions)
    unknown = [name for name in feedbacks if name not in FEEDBACKS]
    if unknown:
        raise FlmParameterError(f"feedback {unknown[0]!r} is not one of {', '.join(FEEDBACKS)}")
    rows = []
    for variant in variants:
        for name in feedbacks:
            settings = {**conditions, **variant.settings, **FEEDBACKS[name], 'duration': duration}
            result = simulate(variant.controller, settings)
            rows.append(ExtendedRow(variant.label, variant.controller, name, tail_metrics(result),
                                    result if keep_results else None))
    comparison = ExtendedComparison(rows, [], _deflection_floor(conditions, duration), duration,
                                    conditions)
    comparison.goals = _check_goals(comparison, variants, feedbacks)
    return comparison


def _check_goals(comparison: ExtendedComparison, variants, feedbacks) -> list[GoalCheck]:
    labels = {v.label for v in variants}
    if 'I-SMC' not in labels:
        return []
    checks = []
    for variant in variants:
        if not variant.new:
            continue
        for name in feedbacks:
            if name == 'true_state':
                continue
            paper = comparison.row('I-SMC', name).metrics
            reached = comparison.row(variant.label, name).metrics
            for metric, (kind, value) in GOALS.items():
                target = value if kind == 'absolute' else value * paper[metric]
                checks.append(GoalCheck(variant.label, name, metric, target, reached[metric]))
    return checks


def _json_number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def render_extended_markdown(comparison: ExtendedComparison, figures: Mapping[str, Path] | None = None,
                             relative_to: Path | None = None) -> str:
    """The comparison as GitHub markdown: metrics table, deflection floor, goals, figure links.

    Parameters
    ----------
    comparison : ExtendedComparison
        The runs and goals.
    figures : mapping, optional
        ``{name: path}`` from :func:`plot_extended`; adds a table linking each run's figures.
    relative_to : Path, optional
        Directory the links are written relative to (where the markdown file goes).
    """
    names = list(EXTENDED_METRICS)
    conditions = ', '.join(f'{k} = {v}' for k, v in comparison.conditions.items())
    lines = [f'*{comparison.duration:g} s per run; {conditions}*', '',
             '| controller | feedback | ' + ' | '.join(names) + ' |',
             '|---|---|' + '---:|' * len(names)]
    for row in comparison.rows:
        lines.append(f'| {row.label} | {row.feedback} | '
                     + ' | '.join(f'{row.metrics[n]:.4g}' for n in names) + ' |')
    lines += ['', f'Deflection floor (exact hub tracking, last {TAIL_SECONDS:g} s): '
                  f'{comparison.deflection_floor:.4g} rad.', '']
    lines += ['| goal: law, observer | metric | target | reached | |', '|---|---|---:|---:|---|']
    for goal in comparison.goals:
        lines.append(f"| {goal.label}, {goal.feedback} | {goal.metric} | {goal.target:.4g} | "
                     f"{goal.reached:.4g} | {'met' if goal.met else 'NOT met'} |")
    lines += ['', 'Metrics: ' + '; '.join(f'`{k}` {v}' for k, v in EXTENDED_METRICS.items()) + '.']
    if figures:
        lines += ['', '| run | ' + ' | '.join(FIGURE_KINDS) + ' |',
                  '|---|' + '---|' * len(FIGURE_KINDS)]
        for row in comparison.rows:
            links = []
            for kind in FIGURE_KINDS:
                path = figures.get(f'extended_{row.controller}_{row.feedback}_{kind}')
                if path is None:
                    links.append('')
                    continue
                target = Path(path)
                if relative_to is not None:
                    target = target.relative_to(relative_to)
                links.append(f'[{kind}]({target.as_posix()})')
            lines.append(f'| {row.label} {row.feedback} | ' + ' | '.join(links) + ' |')
    return '\n'.join(lines)


def extended_table(duration: float = 30.0, **options) -> list[str]:
    """Run :func:`extended_comparison` and return its table as lines of text.

    ``options`` go to :func:`extended_comparison` (``feedbacks``, ``variants``, ``conditions``).
    """
    return extended_comparison(duration, **options).text_rows()


def plot_extended(comparison: ExtendedComparison, directory) -> dict[str, Path]:
    """Write the hub-angle, deflection and voltage figures of every run (:mod:`flm_bringup.plots`).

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
    from flm_bringup.plots import run_figures, save_figures

    if any(row.result is None for row in comparison.rows):
        raise ValueError('plot_extended needs extended_comparison(..., keep_results=True)')
    figures = {}
    for row in comparison.rows:
        for kind, figure in run_figures(row.result).items():
            if kind in FIGURE_KINDS:
                figures[f'extended_{row.controller}_{row.feedback}_{kind}'] = figure
    return save_figures(figures, directory)
