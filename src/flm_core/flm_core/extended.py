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

``flm table --extended --ros`` runs the same rows through the ROS graph
(:func:`flm_bringup.tables.ros_extended_table`): :func:`node_parameters` gives every
parameter of plant_node, observer_node and the controller node of a row, resolved from the row's
settings exactly as :func:`~flm_core.simulation.simulate` resolves them, and
:func:`comparison_from_rows` builds the table from the runs read back from their bags, with the
offline comparison beside it (:attr:`ExtendedComparison.offline`).

This module has no rclpy import and draws nothing (figures: :func:`flm_tools.plots.plot_extended`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_core.damping import exact_tracking_deflection
from flm_core.errors import FlmParameterError
from flm_core.plant import PlantSettings
from flm_core.references import PaperReference, make_reference
from flm_core.simulation import PAPER_CASES, SimulationResult, all_specs, simulate, split_settings

__all__ = [
    'EXTENDED_UNCERTAINTY',
    'EXTENDED_CONDITIONS',
    'TAIL_SECONDS',
    'RINGING_CUTOFF',
    'ringing',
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
    'select_variants',
    'check_feedbacks',
    'row_settings',
    'comparison_from_rows',
    'extended_comparison',
    'extended_table',
    'render_extended_markdown',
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
        (:func:`~flm_core.damping.exact_tracking_deflection`), rad.
    duration : float
        Horizon of every run (s).
    conditions : dict
        :data:`EXTENDED_CONDITIONS` as used.
    source : str
        ``'offline'`` (:func:`~flm_core.simulation.simulate`) or ``'ros'`` (the node processes,
        metrics from their bags).
    offline : ExtendedComparison, optional
        For a ``'ros'`` comparison: the same rows simulated offline, shown beside it.
    """

    rows: list
    goals: list
    deflection_floor: float
    duration: float
    conditions: dict
    source: str = 'offline'
    offline: ExtendedComparison | None = None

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

    def differences(self) -> dict[tuple[str, str], dict[str, float]]:
        """``{(label, feedback): {metric: this - offline}}`` for every row (empty without offline)."""
        if self.offline is None:
            return {}
        return {(row.label, row.feedback): {
            name: row.metrics[name] - self.offline.row(row.label, row.feedback).metrics[name]
            for name in EXTENDED_METRICS} for row in self.rows}

    def largest_difference(self) -> float:
        """Largest ``|this - offline|`` over every row and metric (NaN without offline rows).

        A metric that is NaN on both sides (``ringing_tail`` of a run too short to filter) counts
        as equal, NaN on one side only as an infinite difference.
        """
        if self.offline is None:
            return math.nan
        values = []
        for row in self.rows:
            other = self.offline.row(row.label, row.feedback).metrics
            for name in EXTENDED_METRICS:
                ours, theirs = row.metrics[name], other[name]
                if math.isnan(ours) or math.isnan(theirs):
                    values.append(0.0 if math.isnan(ours) and math.isnan(theirs) else math.inf)
                else:
                    values.append(abs(ours - theirs))
        return max(values) if values else math.nan

    def as_dict(self) -> dict:
        """JSON-ready representation: horizon, conditions, floor, rows and goals (NaN as ``None``).

        A ``'ros'`` comparison's rows also carry ``offline`` (the offline metrics) and
        ``difference`` (``ros - offline``).
        """
        differences = self.differences()
        rows = []
        for row in self.rows:
            item = {'label': row.label, 'controller': row.controller, 'feedback': row.feedback,
                    'metrics': {k: _json_number(v) for k, v in row.metrics.items()}}
            if differences:
                offline = self.offline.row(row.label, row.feedback).metrics
                item['offline'] = {k: _json_number(v) for k, v in offline.items()}
                item['difference'] = {k: _json_number(v)
                                      for k, v in differences[row.label, row.feedback].items()}
            rows.append(item)
        data = {
            'source': self.source,
            'duration': self.duration,
            'conditions': dict(self.conditions),
            'deflection_floor': _json_number(self.deflection_floor),
            'metrics': dict(EXTENDED_METRICS),
            'rows': rows,
            'goals': [{'label': g.label, 'feedback': g.feedback, 'metric': g.metric,
                       'target': g.target, 'reached': _json_number(g.reached), 'met': g.met}
                      for g in self.goals],
        }
        if differences:
            data['largest_difference'] = _json_number(self.largest_difference())
        return data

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
        differences = self.differences()
        if differences:
            lines.append(f'{self.source} - offline (the same runs simulated offline, '
                         f'flm table --extended --duration {self.duration:g}):')
            lines.append(f"{'controller':<11}{'feedback':<15}{'offline rms_error':>19}" + ''.join(
                f'{n:>{w}}' for n, w in zip(names, widths)))
            for row in self.rows:
                offline = self.offline.row(row.label, row.feedback).metrics['rms_error']
                lines.append(f'{row.label:<11}{row.feedback:<15}{offline:>19.6g}' + ''.join(
                    f'{differences[row.label, row.feedback][n]:>{w}.3g}'
                    for n, w in zip(names, widths)))
            lines.append(f'largest |{self.source} - offline| over every run and metric: '
                         f'{self.largest_difference():.3g}')
        return lines


def ringing(alpha: np.ndarray, rate: float) -> np.ndarray:
    """The link's ringing: ``alpha`` high-passed above :data:`RINGING_CUTOFF` rad/s.

    A 2nd-order Butterworth run forwards and back (``sosfiltfilt``: no phase lag, so a tail window
    of it is the tail of the run). Needs more than 12 samples.

    Parameters
    ----------
    alpha : numpy.ndarray
        The deflection of a run, one value a sample (rad).
    rate : float
        Its sample rate (Hz).
    """
    # scipy.signal is loaded here, not with the module: it is 0.6-1.2 s of every `flm table`'s
    # start-up (2026-12-24), which a refused option or a Table 3 run never needs.
    from scipy.signal import butter, sosfiltfilt

    sos = butter(2, RINGING_CUTOFF / (math.pi * rate), 'highpass', output='sos')
    return sosfiltfilt(sos, alpha)


def tail_metrics(result: SimulationResult, tail: float = TAIL_SECONDS) -> dict[str, float]:
    """The :data:`EXTENDED_METRICS` of one run.

    The tail window is the last ``tail`` seconds, or the whole run if it is shorter.
    """
    time, alpha = result.time, result.states[:, 1]
    window = time >= time[-1] - tail + 0.5 * _sample_time(time)
    rate = 1.0 / _sample_time(time)
    metrics = {name: result.metrics[name]
               for name in ('rms_error', 'peak_deflection', 'chattering', 'rms_voltage')}
    metrics['rms_deflection_tail'] = float(np.sqrt(np.mean(alpha[window] ** 2)))
    if alpha.shape[0] > 12:
        tail_ringing = ringing(alpha, rate)[window]
        metrics['ringing_tail'] = float(np.sqrt(np.mean(tail_ringing ** 2)))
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


def select_variants(kinds: Sequence[str] | None = None) -> tuple[ExtendedVariant, ...]:
    """The rows of :data:`VARIANTS` whose controller kind is in ``kinds``, in table order.

    Parameters
    ----------
    kinds : sequence of str, optional
        ``csmc``, ``ismc``, ``dcsmc``, ``dismc`` (as ``flm sim --controller``); all when ``None``.

    Raises
    ------
    FlmParameterError
        For a kind no variant has.
    """
    if kinds is None:
        return VARIANTS
    known = [v.controller for v in VARIANTS]
    unknown = [kind for kind in kinds if kind not in known]
    if unknown:
        raise FlmParameterError(f"controller {unknown[0]!r} is not one of {', '.join(known)}")
    return tuple(v for v in VARIANTS if v.controller in kinds)


def check_feedbacks(feedbacks: Sequence[str]) -> tuple[str, ...]:
    """``feedbacks`` in :data:`FEEDBACKS` order.

    Raises
    ------
    FlmParameterError
        For a name not in :data:`FEEDBACKS`.
    """
    unknown = [name for name in feedbacks if name not in FEEDBACKS]
    if unknown:
        raise FlmParameterError(f"feedback {unknown[0]!r} is not one of {', '.join(FEEDBACKS)}")
    return tuple(name for name in FEEDBACKS if name in feedbacks)


def row_settings(variant: ExtendedVariant, feedback: str, duration: float,
                 conditions: Mapping[str, object] | None = None) -> dict:
    """The :func:`~flm_core.simulation.simulate` settings of one row of the comparison.

    ``conditions`` (default :data:`EXTENDED_CONDITIONS`), then the variant's gains, then the
    feedback's settings, then ``duration``.
    """
    conditions = EXTENDED_CONDITIONS if conditions is None else conditions
    return {**conditions, **variant.settings, **FEEDBACKS[feedback], 'duration': float(duration)}


def _names(*tables) -> set[str]:
    return {name for table in tables for name in table.defaults()}


def comparison_from_rows(rows: Sequence[ExtendedRow], duration: float,
                         conditions: Mapping[str, object] | None = None,
                         variants: Sequence[ExtendedVariant] = VARIANTS,
                         feedbacks: Sequence[str] = tuple(FEEDBACKS), *, source: str = 'offline',
                         offline: ExtendedComparison | None = None) -> ExtendedComparison:
    """The comparison of rows already run: deflection floor and goal checks added.

    Parameters
    ----------
    rows : sequence of ExtendedRow
        One per variant and feedback (e.g. from recorded bags, metrics by :func:`tail_metrics`).
    duration : float
        Their horizon (s).
    conditions : mapping, optional
        The conditions they ran under, default :data:`EXTENDED_CONDITIONS`.
    variants, feedbacks : sequence
        What the rows cover (the goals need the ``'I-SMC'`` rows).
    source : str
        Where the rows come from, ``'offline'`` or ``'ros'``.
    offline : ExtendedComparison, optional
        The same rows simulated offline, shown beside these.

    Returns
    -------
    ExtendedComparison
    """
    conditions = dict(EXTENDED_CONDITIONS if conditions is None else conditions)
    comparison = ExtendedComparison(list(rows), [], _deflection_floor(conditions, duration),
                                    float(duration), conditions, source, offline)
    comparison.goals = _check_goals(comparison, variants, feedbacks)
    return comparison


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
    conditions = dict(EXTENDED_CONDITIONS if conditions is None else conditions)
    check_feedbacks(feedbacks)
    rows = []
    for variant in variants:
        for name in feedbacks:
            result = simulate(variant.controller, row_settings(variant, name, duration, conditions))
            rows.append(ExtendedRow(variant.label, variant.controller, name, tail_metrics(result),
                                    result if keep_results else None))
    return comparison_from_rows(rows, duration, conditions, variants, feedbacks)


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
    where = ('; metrics from the MCAP bags of the ROS nodes in lockstep'
             if comparison.source == 'ros' else '')
    lines = [f'*{comparison.duration:g} s per run; {conditions}{where}*', '',
             '| controller | feedback | ' + ' | '.join(names) + ' |',
             '|---|---|' + '---:|' * len(names)]
    for row in comparison.rows:
        lines.append(f'| {row.label} | {row.feedback} | '
                     + ' | '.join(f'{row.metrics[n]:.4g}' for n in names) + ' |')
    lines += ['', f'Deflection floor (exact hub tracking, last {TAIL_SECONDS:g} s): '
                  f'{comparison.deflection_floor:.4g} rad.', '']
    if comparison.goals:
        lines += ['| goal: law, observer | metric | target | reached | |', '|---|---|---:|---:|---|']
    else:
        lines.append('No goals checked: they need the I-SMC rows and a new law with an observer.')
    for goal in comparison.goals:
        lines.append(f"| {goal.label}, {goal.feedback} | {goal.metric} | {goal.target:.4g} | "
                     f"{goal.reached:.4g} | {'met' if goal.met else 'NOT met'} |")
    lines += ['', 'Metrics: ' + '; '.join(f'`{k}` {v}' for k, v in EXTENDED_METRICS.items()) + '.']
    differences = comparison.differences()
    if differences:
        lines += ['', f'{comparison.source} - offline (the same runs simulated offline, '
                      f'`flm table --extended --duration {comparison.duration:g}`); largest '
                      f'|difference| {comparison.largest_difference():.3g}:', '',
                  '| controller | feedback | offline rms_error | ' + ' | '.join(names) + ' |',
                  '|---|---|---:|' + '---:|' * len(names)]
        for row in comparison.rows:
            offline = comparison.offline.row(row.label, row.feedback).metrics['rms_error']
            lines.append(f'| {row.label} | {row.feedback} | {offline:.6g} | ' + ' | '.join(
                f'{differences[row.label, row.feedback][n]:.3g}' for n in names) + ' |')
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
