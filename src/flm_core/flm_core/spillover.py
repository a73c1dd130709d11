r"""The spillover study of issue 26: the paper's laws, designed on the lumped link, run on a beam.

Every law of :data:`flm_core.extended.VARIANTS` (C-SMC and I-SMC with the paper's gains, D-CSMC and
D-ISMC as tuned in docs/damping.md) runs with the true state and with the Kalman observer (fed by
the encoder, the strain gauge and the applied voltage), on each plant of :data:`PLANTS` (the paper's
lumped link, and the assumed-modes beam with N = 1, 3, 5 bending modes and modal damping
zeta = 0, 0.02, 0.05), with and without eq 27's disturbance. The controllers and observers keep
designing on the lumped nominal model (Table 1), as they would on a real bench: the beam is the
mismatch. The conditions (:data:`SPILLOVER_CONDITIONS`) are the ``bench`` preset (4096 counts/rev
encoder, 5e-4 rad gauge noise, +/-10 V amplifier, 0.5 rad interlock), every controller clamping
its own output at 10 V, and no parameter uncertainty.

Each row gets :data:`SPILLOVER_METRICS` and a verdict (:func:`classify`, :data:`VERDICTS`):

``diverged``
    the simulated state became non-finite, or the hub error over the last 5 s is larger than
    :data:`DIVERGED_ERROR` (the plant never settled near the reference);
``interlock``
    ``|alpha|`` passed the interlock's ``deflection_limit``: the amplifier latched 0 V;
``limit cycle``
    a sustained oscillation: the link's ringing (``alpha`` high-passed above 5 rad/s) over the
    last 5 s is at least :data:`LIMIT_CYCLE_FLOOR` and has not decayed to less than
    :data:`LIMIT_CYCLE_DECAY` of its RMS over the 5 s before (so a ringing still growing towards
    the interlock counts too: :func:`closed_loop_poles` tells the two apart);
``tracks``
    none of these.

``flm table --spillover`` prints :func:`spillover_study`'s table; docs/spillover.md explains the
verdicts from the model.

This module has no rclpy import and draws nothing (figures: :func:`flm_tools.plots`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from flm_core.errors import FlmParameterError
from flm_core.extended import FEEDBACKS, TAIL_SECONDS, VARIANTS, ExtendedVariant, ringing
from flm_core.link_model import LinkModel
from flm_core.simulation import PAPER_CASES, SimulationResult, all_specs, simulate

__all__ = [
    'SPILLOVER_CONDITIONS',
    'SPILLOVER_FEEDBACKS',
    'SPILLOVER_HORIZON',
    'SpilloverPlant',
    'PLANTS',
    'SPILLOVER_METRICS',
    'VERDICTS',
    'DIVERGED_ERROR',
    'LIMIT_CYCLE_FLOOR',
    'LIMIT_CYCLE_DECAY',
    'SPILLOVER_GOALS',
    'SpilloverCase',
    'SpilloverRow',
    'SpilloverGoal',
    'SpilloverStudy',
    'spillover_cases',
    'spillover_metrics',
    'classify',
    'run_case',
    'study_from_rows',
    'spillover_study',
    'render_spillover_markdown',
    'closed_loop_poles',
    'TUNED_DISMC',
]

#: Settings shared by every run of the study.
SPILLOVER_CONDITIONS = {
    'preset': 'bench',
    'voltage_limit': 10.0,
}

#: Feedbacks of the study (names of :data:`flm_core.extended.FEEDBACKS`).
SPILLOVER_FEEDBACKS = ('true_state', 'kalman')

#: Horizon of each run (s): the paper's figures' 35 s.
SPILLOVER_HORIZON = 35.0


@dataclass(frozen=True)
class SpilloverPlant:
    """One simulated plant of the study.

    Attributes
    ----------
    label : str
        Name in the table (``lumped``, ``beam N=3 z=0.02``).
    settings : dict
        Plant settings (``link_model``, ``link_modes``, ``modal_damping``).
    """

    label: str
    settings: dict = field(default_factory=dict)


def _beam(modes: int, zeta: float) -> SpilloverPlant:
    return SpilloverPlant(f'beam N={modes} z={zeta:g}',
                          {'link_model': 'beam', 'link_modes': modes, 'modal_damping': zeta})


#: The lumped link, then the beam for N = 1, 3, 5 and zeta = 0, 0.02, 0.05.
PLANTS = (SpilloverPlant('lumped', {'link_model': 'lumped'}),) + tuple(
    _beam(modes, zeta) for modes in (1, 3, 5) for zeta in (0.0, 0.02, 0.05))

#: Row metrics and their meaning.
SPILLOVER_METRICS = {
    'rms_error': 'RMS of theta - y_d over the whole horizon (rad)',
    'rms_deflection_tail': 'RMS of alpha over the last 10 s (rad)',
    'peak_deflection': 'largest |alpha| (rad)',
    'chattering': 'sum |u[k+1] - u[k]| / horizon (V/s)',
    'peak_voltage': 'largest |applied voltage| (V)',
}

#: The verdicts, from best to worst.
VERDICTS = ('tracks', 'limit cycle', 'interlock', 'diverged')

#: RMS hub error over the last 5 s above which a run has not settled (rad): ten times the paper's
#: largest Table 3 figure.
DIVERGED_ERROR = 10 * max(rms for _, _, rms in PAPER_CASES)
#: Ringing RMS over the last 5 s below which the link counts as at rest (rad): a fifth of the
#: bench gauge's noise, so what the gauge cannot tell from noise is no limit cycle.
LIMIT_CYCLE_FLOOR = 1e-4
#: A ringing whose last-5-s RMS is at least this fraction of the 5 s before has not decayed.
LIMIT_CYCLE_DECAY = 0.5
#: Seconds of each of the two windows the limit-cycle and divergence tests compare.
_WINDOW = 5.0

#: Issue 26's goals for the laws on the beam with N = 5, zeta 0 and 0.02, with the disturbance:
#: feedback -> {metric: bound}; the paper's own I-SMC figure (0.0098 rad) bounds the true-state
#: RMS error.
SPILLOVER_GOALS = {
    'true_state': {'rms_error': dict(((k, d), v) for k, d, v in PAPER_CASES)['ismc', True],
                   'rms_deflection_tail': 5e-4, 'chattering': 1.0},
    'kalman': {'rms_error': 0.012},
}


#: D-ISMC retuned for the beam (docs/spillover.md): the study's D-ISMC (lambda 10, boundary layer
#: 1) with switching gain 10 instead of 5 and the surface's link poles at 20 rad/s instead of the
#: lumped model's sqrt(D - A) = 18.9 rad/s. Its loop linearised inside the layer is stable on the
#: beam with N = 5 and zeta = 0 (slowest pole -0.02 1/s, mode 4); the study's D-ISMC is not.
#: ``flm table --spillover --controllers dismc --set switching_gain=10
#: --set damping.link_frequency=20`` runs it.
TUNED_DISMC = {**dict(next(v for v in VARIANTS if v.controller == 'dismc').settings),
               'switching_gain': 10.0, 'damping.link_frequency': 20.0}


@dataclass(frozen=True)
class SpilloverCase:
    """One run of the study: a law, a feedback, a plant, with or without disturbance."""

    variant: ExtendedVariant
    feedback: str
    plant: SpilloverPlant
    disturbance: bool

    @property
    def key(self) -> str:
        """A file-name-safe identifier (``ismc_kalman_beam5_z0.02_dist``)."""
        plant = ('lumped' if self.plant.settings.get('link_model', 'lumped') == 'lumped' else
                 f"beam{self.plant.settings['link_modes']}_z{self.plant.settings['modal_damping']:g}")
        return (f"{self.variant.controller}_{self.feedback}_{plant}_"
                f"{'dist' if self.disturbance else 'nodist'}")

    def settings(self, duration: float, conditions: Mapping[str, object] | None = None) -> dict:
        """:func:`~flm_core.simulation.simulate` settings: conditions, law, feedback, plant."""
        conditions = SPILLOVER_CONDITIONS if conditions is None else conditions
        return {**conditions, **self.variant.settings, **FEEDBACKS[self.feedback],
                **self.plant.settings, 'disturbance.enabled': self.disturbance,
                'duration': float(duration)}


@dataclass
class SpilloverRow:
    """The outcome of one :class:`SpilloverCase`."""

    case: SpilloverCase
    metrics: dict
    verdict: str
    result: SimulationResult | None = field(default=None, repr=False)


@dataclass(frozen=True)
class SpilloverGoal:
    """One of :data:`SPILLOVER_GOALS` for one row."""

    row: SpilloverRow
    metric: str
    target: float

    @property
    def reached(self) -> float:
        """The row's value of the metric."""
        return self.row.metrics[self.metric]

    @property
    def met(self) -> bool:
        """True when the row tracks and ``reached <= target``."""
        return self.row.verdict == 'tracks' and self.reached <= self.target


@dataclass
class SpilloverStudy:
    """Rows, goal checks and how they were run.

    Attributes
    ----------
    rows : list of SpilloverRow
    goals : list of SpilloverGoal
    duration : float
        Horizon of every run (s).
    conditions : dict
        :data:`SPILLOVER_CONDITIONS` as used.
    source : str
        ``'offline'`` or ``'ros'`` (metrics from the bags of the node processes).
    offline : SpilloverStudy, optional
        For a ``'ros'`` study: the same rows simulated offline.
    """

    rows: list
    goals: list
    duration: float
    conditions: dict
    source: str = 'offline'
    offline: SpilloverStudy | None = None

    def row(self, key: str) -> SpilloverRow:
        """The row whose case has ``key``.

        Raises
        ------
        KeyError
            If there is none.
        """
        for row in self.rows:
            if row.case.key == key:
                return row
        raise KeyError(f'no spillover row {key!r}')

    def largest_difference(self) -> float:
        """Largest ``|this - offline|`` over every row and metric (NaN without offline rows)."""
        if self.offline is None:
            return math.nan
        values = []
        for row in self.rows:
            other = self.offline.row(row.case.key).metrics
            for name in SPILLOVER_METRICS:
                ours, theirs = row.metrics[name], other[name]
                if math.isnan(ours) or math.isnan(theirs):
                    values.append(0.0 if math.isnan(ours) and math.isnan(theirs) else math.inf)
                else:
                    values.append(abs(ours - theirs))
        return max(values) if values else math.nan

    def as_dict(self) -> dict:
        """JSON-ready: horizon, conditions, metric meanings, rows with verdicts, goals."""
        data = {
            'source': self.source,
            'duration': self.duration,
            'conditions': dict(self.conditions),
            'metrics': dict(SPILLOVER_METRICS),
            'rows': [{'key': row.case.key, 'controller': row.case.variant.controller,
                      'law': row.case.variant.label, 'feedback': row.case.feedback,
                      'plant': row.case.plant.label, 'disturbance': row.case.disturbance,
                      'verdict': row.verdict,
                      'metrics': {k: _json_number(v) for k, v in row.metrics.items()}}
                     for row in self.rows],
            'goals': [{'key': g.row.case.key, 'metric': g.metric, 'target': g.target,
                       'reached': _json_number(g.reached), 'met': g.met} for g in self.goals],
        }
        if self.offline is not None:
            data['largest_difference'] = _json_number(self.largest_difference())
        return data

    def text_rows(self) -> list[str]:
        """The table as lines of text: header, one line per run, then the goals."""
        names = list(SPILLOVER_METRICS)
        widths = [max(len(n), 10) + 2 for n in names]
        header = (f"{'law':<8}{'feedback':<12}{'plant':<18}{'dist':<6}{'verdict':<13}"
                  + ''.join(f'{n:>{w}}' for n, w in zip(names, widths)))
        lines = [header]
        for row in self.rows:
            case = row.case
            lines.append(f'{case.variant.label:<8}{case.feedback:<12}{case.plant.label:<18}'
                         f"{'yes' if case.disturbance else 'no':<6}{row.verdict:<13}"
                         + ''.join(f'{row.metrics[n]:>{w}.4g}' for n, w in zip(names, widths)))
        for goal in self.goals:
            lines.append(f'goal {goal.row.case.key} {goal.metric} <= {goal.target:.4g}: '
                         f"{goal.reached:.4g} ({goal.row.verdict}) {'met' if goal.met else 'NOT met'}")
        if self.offline is not None:
            lines.append(f'largest |{self.source} - offline| over every run and metric: '
                         f'{self.largest_difference():.3g}')
        return lines


def _json_number(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def spillover_cases(controllers: Sequence[str] | None = None,
                    feedbacks: Sequence[str] | None = None,
                    plants: Sequence[str] | None = None,
                    disturbances: Sequence[bool] = (False, True)) -> tuple[SpilloverCase, ...]:
    """The cases of the study, law by law, then feedback, plant and disturbance.

    Parameters
    ----------
    controllers : sequence of str, optional
        Kinds of :data:`~flm_core.extended.VARIANTS` (``csmc``, ``ismc``, ``dcsmc``, ``dismc``).
    feedbacks : sequence of str, optional
        Of :data:`SPILLOVER_FEEDBACKS`.
    plants : sequence of str, optional
        Labels of :data:`PLANTS`.
    disturbances : sequence of bool
        Without and/or with eq 27's disturbance.

    Raises
    ------
    FlmParameterError
        For a name not in the study.
    """
    known = [v.controller for v in VARIANTS]
    controllers = known if controllers is None else list(controllers)
    feedbacks = SPILLOVER_FEEDBACKS if feedbacks is None else tuple(feedbacks)
    labels = [p.label for p in PLANTS]
    plants = labels if plants is None else list(plants)
    for what, names, allowed in (('controller', controllers, known),
                                 ('feedback', feedbacks, SPILLOVER_FEEDBACKS),
                                 ('plant', plants, labels)):
        unknown = [name for name in names if name not in allowed]
        if unknown:
            raise FlmParameterError(f"{what} {unknown[0]!r} is not one of {', '.join(allowed)}")
        if not names:
            raise FlmParameterError(f'the spillover study needs at least one {what}')
    if not disturbances:
        raise FlmParameterError('the spillover study needs at least one disturbance setting')
    return tuple(SpilloverCase(variant, feedback, plant, bool(disturbance))
                 for variant in VARIANTS if variant.controller in controllers
                 for feedback in SPILLOVER_FEEDBACKS if feedback in feedbacks
                 for plant in PLANTS if plant.label in plants
                 for disturbance in disturbances)


def _windows(time: np.ndarray, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Masks of the last ``seconds`` and of the ``seconds`` before them."""
    dt = float(time[1] - time[0]) if time.shape[0] > 1 else 1.0
    end = time[-1] + dt
    last = time >= end - seconds - 0.5 * dt
    before = (time >= end - 2 * seconds - 0.5 * dt) & ~last
    return last, before


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values ** 2))) if values.size else math.nan


def spillover_metrics(result: SimulationResult) -> dict[str, float]:
    """The :data:`SPILLOVER_METRICS` of one run (tail: the last 10 s, or all of a shorter run)."""
    time, alpha = result.time, result.states[:, 1]
    dt = float(time[1] - time[0]) if time.shape[0] > 1 else 1.0
    tail = time >= time[-1] - TAIL_SECONDS + 0.5 * dt
    metrics = {name: result.metrics[name]
               for name in ('rms_error', 'peak_deflection', 'chattering', 'peak_voltage')}
    metrics['rms_deflection_tail'] = _rms(alpha[tail])
    return {name: metrics[name] for name in SPILLOVER_METRICS}


def classify(result: SimulationResult, deflection_limit: float) -> str:
    """The verdict of one finished run (see the module docstring); a non-finite run never finishes.

    Parameters
    ----------
    result : SimulationResult
        The run.
    deflection_limit : float
        The interlock's ``|alpha|`` limit the run had (rad).
    """
    alpha = result.states[:, 1]
    if float(np.max(np.abs(alpha))) > deflection_limit:
        return 'interlock'
    last, before = _windows(result.time, _WINDOW)
    if _rms(result.error[last]) > DIVERGED_ERROR:
        return 'diverged'
    if alpha.shape[0] > 12 and before.any():
        rate = 1.0 / float(result.time[1] - result.time[0])
        link_ringing = ringing(alpha, rate)
        late, early = _rms(link_ringing[last]), _rms(link_ringing[before])
        if late >= LIMIT_CYCLE_FLOOR and late >= LIMIT_CYCLE_DECAY * early:
            return 'limit cycle'
    return 'tracks'


def run_case(case: SpilloverCase, duration: float = SPILLOVER_HORIZON,
             conditions: Mapping[str, object] | None = None,
             keep_result: bool = False) -> SpilloverRow:
    """Simulate one case offline and judge it.

    A run whose state becomes non-finite is ``diverged`` with NaN metrics.

    Raises
    ------
    FlmParameterError
        For an invalid setting.
    """
    settings = case.settings(duration, conditions)
    try:
        result = simulate(case.variant.controller, settings)
    except FlmParameterError:
        raise
    except ValueError as error:
        if 'non-finite' not in str(error):
            raise
        return SpilloverRow(case, {name: math.nan for name in SPILLOVER_METRICS}, 'diverged')
    limit = all_specs(str(settings['preset'])).resolve(settings)['deflection_limit']
    return SpilloverRow(case, spillover_metrics(result), classify(result, limit),
                        result if keep_result else None)


def _check_goals(rows: Sequence[SpilloverRow]) -> list[SpilloverGoal]:
    goals = []
    for row in rows:
        case = row.case
        plant = case.plant.settings
        if (not case.variant.new and case.variant.controller != 'ismc') or not case.disturbance:
            continue
        if plant.get('link_model') != 'beam' or plant.get('link_modes') != 5:
            continue
        if plant.get('modal_damping') not in (0.0, 0.02):
            continue
        for metric, target in SPILLOVER_GOALS.get(case.feedback, {}).items():
            goals.append(SpilloverGoal(row, metric, target))
    return goals


def study_from_rows(rows: Sequence[SpilloverRow], duration: float,
                    conditions: Mapping[str, object] | None = None, *, source: str = 'offline',
                    offline: SpilloverStudy | None = None) -> SpilloverStudy:
    """The study of rows already run, with the goal checks of the rows it has."""
    conditions = dict(SPILLOVER_CONDITIONS if conditions is None else conditions)
    return SpilloverStudy(list(rows), _check_goals(rows), float(duration), conditions, source,
                          offline)


def spillover_study(duration: float = SPILLOVER_HORIZON,
                    cases: Sequence[SpilloverCase] | None = None,
                    conditions: Mapping[str, object] | None = None,
                    keep_results: bool = False) -> SpilloverStudy:
    """Run the study offline.

    Parameters
    ----------
    duration : float
        Horizon of each run (s); the goals are stated for 35 s.
    cases : sequence of SpilloverCase, optional
        Default: every case (:func:`spillover_cases`).
    conditions : mapping, optional
        Replaces :data:`SPILLOVER_CONDITIONS`.
    keep_results : bool
        Keep each run's :class:`SimulationResult` (for the figures).

    Returns
    -------
    SpilloverStudy
    """
    cases = spillover_cases() if cases is None else cases
    rows = [run_case(case, duration, conditions, keep_results) for case in cases]
    return study_from_rows(rows, duration, conditions)


def render_spillover_markdown(study: SpilloverStudy, figures: Mapping[str, object] | None = None,
                              relative_to=None) -> str:
    """The study as GitHub markdown: one table per law, the verdict counts, the goals."""
    names = list(SPILLOVER_METRICS)
    conditions = ', '.join(f'{k} = {v}' for k, v in study.conditions.items())
    where = ('; metrics from the MCAP bags of the ROS nodes in lockstep'
             if study.source == 'ros' else '')
    lines = [f'*{study.duration:g} s per run; {conditions}{where}*', '',
             '| law | feedback | plant | disturbance | verdict | ' + ' | '.join(names) + ' |',
             '|---|---|---|---|---|' + '---:|' * len(names)]
    for row in study.rows:
        case = row.case
        lines.append(f"| {case.variant.label} | {case.feedback} | {case.plant.label} | "
                     f"{'yes' if case.disturbance else 'no'} | {row.verdict} | "
                     + ' | '.join(f'{row.metrics[n]:.4g}' for n in names) + ' |')
    counts = {verdict: sum(row.verdict == verdict for row in study.rows) for verdict in VERDICTS}
    lines += ['', 'Verdicts: ' + ', '.join(f'{v} {n}' for v, n in counts.items()) + '.', '']
    if study.goals:
        lines += ['| goal: run | metric | target | reached | verdict | |',
                  '|---|---|---:|---:|---|---|']
        for goal in study.goals:
            lines.append(f'| {goal.row.case.key} | {goal.metric} | {goal.target:.4g} | '
                         f"{goal.reached:.4g} | {goal.row.verdict} | {'met' if goal.met else 'NOT met'} |")
    if study.offline is not None:
        lines += ['', f'Largest |{study.source} - offline| over every run and metric: '
                      f'{study.largest_difference():.3g}.']
    if figures:
        lines += ['', '| run | figures |', '|---|---|']
        for row in study.rows:
            links = []
            for name, path in figures.items():
                if name.startswith(row.case.key + '_'):
                    target = path if relative_to is None else path.relative_to(relative_to)
                    links.append(f'[{name[len(row.case.key) + 1:]}]({target.as_posix()})')
            if links:
                lines.append(f'| {row.case.key} | ' + ' '.join(links) + ' |')
    lines += ['', 'Metrics: ' + '; '.join(f'`{k}` {v}' for k, v in SPILLOVER_METRICS.items()) + '.']
    return '\n'.join(lines)


def closed_loop_poles(model: LinkModel, row, dt: float | None = None) -> np.ndarray:
    r"""Poles of a plant under a linear law on the joint state: the spillover loop of docs/spillover.md.

    The law sees only :math:`[\theta, \alpha, \dot\theta, \dot\alpha] = J x` (on the beam
    :math:`\alpha = \sum q_i`: every mode is fed back, control spillover) and the integral
    :math:`z = \int\theta` (regulation, :math:`y_d = 0`):

    .. math::

        \dot x = A x + B u,\quad \dot z = \theta,\quad u = F_{1:4} J x + F_5 z.

    The integral state is left out when :math:`F_5 = 0` (a conventional law, or an integral law's
    equivalent control alone), where it would add a pole at 0 that moves nothing.

    Parameters
    ----------
    model : LinkModel
        The plant (lumped or beam).
    row : array_like, shape (5,)
        ``F`` over :math:`[\theta, \alpha, \dot\theta, \dot\alpha, \int e]`: the
        ``linear_feedback`` of a law (:mod:`flm_core.laws`).
    dt : float, optional
        Sample period (s): the loop sampled with a zero-order hold (the voltage computed from the
        state at sample k is held to k + 1), its poles returned as :math:`\log(z)/dt`.
        Default: the continuous-time loop.

    Returns
    -------
    ndarray of complex
        Poles (1/s), largest real part first.
    """
    row = np.asarray(row, dtype=float)
    if row.shape != (5,):
        raise ValueError(f'row has shape {row.shape}, expected (5,)')
    n = model.amat.shape[0]
    size = n + 1 if row[4] != 0.0 else n
    gain = np.zeros(size)
    gain[:n] = row[:4] @ model.joint_map
    if size > n:
        gain[n] = row[4]
    amat = np.zeros((size, size))
    amat[:n, :n] = model.amat
    bvec = np.zeros(size)
    bvec[:n] = model.bvec
    if size > n:
        amat[n, :n] = model.joint_map[0]
    if dt is None:
        poles = np.linalg.eigvals(amat + np.outer(bvec, gain))
    else:
        block = np.zeros((size + 1, size + 1))
        block[:size, :size] = amat
        block[:size, size] = bvec
        held = expm(block * float(dt))
        poles = np.log(np.linalg.eigvals(held[:size, :size] + np.outer(held[:size, size], gain))
                       .astype(complex)) / float(dt)
    return poles[np.argsort(-poles.real, kind='stable')]
