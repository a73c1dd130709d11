r"""The robust tuning problem: what is tuned, over which plants, and how a candidate is scored.

A candidate is a vector of controller parameters (the *decision variables*, by default
``switching_gain``, ``lambda`` and ``exponent``). It is scored over the same ``D`` plants drawn
within :math:`\pm u` of nominal (:func:`flm_core.sweep.draw_factors`, default 32 draws, 20 %):
each metric of :data:`flm_core.metrics.METRIC_NAMES` is reduced over the draws by one *statistic*
(``worst`` = max, ``p90`` = 90th percentile, linearly interpolated, or ``mean``), and the
objectives (default ``rms_error``, ``chattering``, ``peak_deflection``) are minimised together.
Constraints hold on the worst draw whatever the statistic: the amplifier never saturates
(``peak_voltage`` stays below the preset's ``amplifier.voltage_limit``) and the link never trips
the interlock (``peak_deflection`` below ``deflection_limit``).

Every evaluation's population x draws runs through the vectorised sweep
(:func:`flm_core.sweep.simulate_batch` with per-run gains, the law definitions the nodes use), cut
into a fixed list of :class:`BatchTask` of at most ``batch_runs`` runs each. The cut depends on the
problem only, never on where the tasks run: ``simulate_batch``'s metric sums are blocked by its
batch size, so the same runs in a different batch differ in the last bit, and the same tasks are
what makes the in-process front and a Dask cluster's front equal bit for bit. An *evaluator* runs
the tasks: anything with ``map(function, tasks) -> list`` in task order; :class:`InProcessEvaluator`
by default, the Dask one lives in :mod:`flm_tools.tune_cluster`.

The search over this problem (pymoo's NSGA-II, the grid baseline, the front and its labels) is
:mod:`flm_core.tune`. The two are apart so that what only
describes or checks a problem (``flm tune``'s options, a Dask worker's tasks) loads no optimiser:
``flm tune`` refused a bad option in 1.1-2.0 s with pymoo, matplotlib (and Dask for the cluster
options) loaded first, and refuses it in 0.48-0.72 s without (2026-12-24, load average 2.6).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from flm_core import simulation
from flm_core.damping import DAMPING_SPECS
from flm_core.errors import FlmParameterError
from flm_core.laws import CONTROLLER_KINDS, CONTROLLER_SPECS, DAMPED_KINDS
from flm_core.metrics import METRIC_NAMES
from flm_core.model import PHYSICAL_SPECS
from flm_core.simulation import all_specs, simulate
from flm_core.sweep import MAX_UNCERTAINTY, MODEL_PARAMETERS, draw_factors, simulate_batch

__all__ = [
    'CONTROLLERS',
    'DEFAULT_VARIABLES',
    'DEFAULT_OBJECTIVES',
    'STATISTICS',
    'SEARCH_BOXES',
    'Variable',
    'Constraint',
    'TuneProblem',
    'make_problem',
    'BatchTask',
    'evaluate_task',
    'InProcessEvaluator',
    'Evaluation',
    'evaluate',
    'TunePoint',
    'TuneResult',
    'node_parameters',
    'nominal_metrics',
]

#: Controller kinds the batch sweep can tune.
CONTROLLERS = CONTROLLER_KINDS
DEFAULT_VARIABLES = ('switching_gain', 'lambda', 'exponent')
DEFAULT_OBJECTIVES = ('rms_error', 'chattering', 'peak_deflection')
#: Reductions over the draws.
STATISTICS = ('p90', 'worst', 'mean')

#: Default search box of each tunable number: a decade or so around the paper's gains, inside the
#: spec's range (the spec is what a node accepts, up to K = 1e4; a rig lives far below that).
#: ``--bounds NAME=LO:HI`` replaces a box by any range inside the spec.
SEARCH_BOXES = {
    'switching_gain': (0.5, 100.0),
    'lambda': (0.5, 30.0),
    'exponent': (0.05, 0.95),
    'boundary_layer': (0.005, 2.0),
    'super_twisting_gain': (0.0, 100.0),
    'damping.link_frequency': (0.0, 40.0),
    'damping.link_damping': (0.1, 2.0),
}

#: Penalty objective of a candidate whose simulation diverged (finite: NSGA-II's crowding needs it).
_PENALTY = 1.0e30


def _spec_of(controller: str, name: str):
    table = CONTROLLER_SPECS + DAMPING_SPECS if controller in DAMPED_KINDS else CONTROLLER_SPECS
    if name not in table or name in PHYSICAL_SPECS:
        tunable = [n for n in (*SEARCH_BOXES, 'switching')
                   if n in table and (controller in DAMPED_KINDS or not n.startswith('damping.'))]
        raise FlmParameterError(f"'{name}' is not a tunable parameter of {controller}; "
                                f"tunable: {', '.join(tunable)}")
    return table[name]


@dataclass(frozen=True)
class Variable:
    """One decision variable: a number in ``[low, high]`` or a choice among ``choices``.

    A choice is searched as a number in ``[0, len(choices))`` whose integer part picks it.
    """

    name: str
    low: float
    high: float
    choices: tuple[str, ...] | None = None

    def decode(self, x: np.ndarray) -> np.ndarray:
        """Parameter values of the search coordinates ``x`` (numbers, or choice indices)."""
        if self.choices is None:
            # not clipped to the box: the paper's gains are scored even where the box excludes them
            return np.asarray(x, dtype=float)
        return np.clip(np.floor(x).astype(int), 0, len(self.choices) - 1)

    def value(self, x: float):
        """The parameter value (float or str) of one coordinate."""
        decoded = self.decode(np.array([x]))[0]
        return self.choices[int(decoded)] if self.choices is not None else float(decoded)


def _variable(controller: str, name: str, bounds: tuple[float, float] | None) -> Variable:
    spec = _spec_of(controller, name)
    if spec.choices:
        if bounds is not None:
            raise FlmParameterError(f"'{name}' is a choice ({spec.range_text()}): it takes no bounds")
        return Variable(name, 0.0, float(len(spec.choices)) - 1e-9, tuple(spec.choices))
    if spec.kind != 'float':
        raise FlmParameterError(f"'{name}' is not a number: it cannot be tuned")
    low, high = bounds if bounds is not None else SEARCH_BOXES[name]
    if not (math.isfinite(low) and math.isfinite(high) and low < high):
        raise FlmParameterError(f"bounds of '{name}' = {low:g}:{high:g} must be finite with low < high")
    for end in (low, high):
        try:
            spec.validate(float(end))
        except FlmParameterError:
            raise FlmParameterError(f"bounds of '{name}' = {low:g}:{high:g} leave its allowed range "
                                    f'{spec.range_text()}') from None
    return Variable(name, float(low), float(high))


@dataclass(frozen=True)
class Constraint:
    """``statistic-free`` limit: the metric's worst draw must stay strictly below ``limit``."""

    metric: str
    limit: float
    why: str = ''


@dataclass(frozen=True)
class TuneProblem:
    """What :func:`tune` optimises; build it with :func:`make_problem` (it validates).

    Attributes
    ----------
    controller : str
    variables : tuple of Variable
    objectives : tuple of str
        Metric names, all minimised.
    statistic : str
        One of :data:`STATISTICS`.
    constraints : tuple of Constraint
    draws : int
    uncertainty : float
    seed : int
        Seed of the draws and of the optimiser.
    settings : dict
        The shared :func:`~flm_core.simulation.simulate` settings (preset, disturbance, horizon,
        feedback, fixed gains, ...).
    batch_runs : int
        Largest number of runs in one :class:`BatchTask`.
    factors : ndarray, shape (draws, len(MODEL_PARAMETERS))
        The drawn plants, the same for every candidate.
    """

    controller: str
    variables: tuple
    objectives: tuple
    statistic: str
    constraints: tuple
    draws: int
    uncertainty: float
    seed: int
    settings: dict
    batch_runs: int
    factors: np.ndarray = field(repr=False, compare=False)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the decision variables."""
        return tuple(v.name for v in self.variables)

    def lower(self) -> np.ndarray:
        """Lower ends of the search box."""
        return np.array([v.low for v in self.variables])

    def upper(self) -> np.ndarray:
        """Upper ends of the search box."""
        return np.array([v.high for v in self.variables])

    def gains_of(self, x: Sequence[float]) -> dict:
        """``{name: value}`` of one candidate's search coordinates."""
        return {v.name: v.value(xi) for v, xi in zip(self.variables, x)}

    def paper_gains(self) -> dict:
        """The decision variables at the controller's defaults (the paper's K, lambda, exponent).

        A setting of :attr:`settings` (e.g. ``switching``) replaces the default.
        """
        values = all_specs(self.settings.get('preset', 'paper')).resolve(self.settings)
        return {name: values[name] for name in self.names}

    def coordinates(self, gains: Mapping[str, object]) -> np.ndarray:
        """Search coordinates of ``gains`` (the inverse of :meth:`gains_of`)."""
        return np.array([float(v.choices.index(gains[v.name])) if v.choices is not None
                         else float(gains[v.name]) for v in self.variables])


def make_problem(controller: str = 'ismc', variables: Sequence[str] | None = None,
                 bounds: Mapping[str, tuple[float, float]] | None = None,
                 objectives: Sequence[str] | None = None, statistic: str = 'p90',
                 draws: int = 32, uncertainty: float = 0.2, seed: int = 0,
                 settings: Mapping[str, object] | None = None,
                 constraints: Sequence[Constraint] | None = None,
                 batch_runs: int = 2048) -> TuneProblem:
    """Check and assemble a tuning problem.

    Parameters
    ----------
    controller : {'ismc', 'csmc', 'dismc', 'dcsmc'}
        The law whose gains are tuned (on the nominal model, like the nodes).
    variables : sequence of str, optional
        Decision variables, :data:`DEFAULT_VARIABLES` by default; any number of
        :data:`SEARCH_BOXES`, ``switching`` (a choice), ``damping.*`` for the link-damping laws.
    bounds : mapping, optional
        ``{name: (low, high)}`` replacing :data:`SEARCH_BOXES`; each inside the parameter's spec.
        A name given here is added to ``variables`` if missing.
    objectives : sequence of str, optional
        Metric names (:data:`flm_core.metrics.METRIC_NAMES`), :data:`DEFAULT_OBJECTIVES` by default.
    statistic : {'p90', 'worst', 'mean'}
        Reduction of each metric over the draws: 90th percentile, maximum or mean.
    draws : int
        Plants per candidate (>= 1).
    uncertainty : float
        Relative half-width of the draws, ``[0, 0.9]``.
    seed : int
        Seed of the draws and of NSGA-II (>= 0).
    settings : mapping, optional
        Shared settings as for :func:`~flm_core.simulation.simulate`; ``duration`` defaults to
        10 s here. A decision variable or ``uncertainty.*`` cannot be set.
    constraints : sequence of Constraint, optional
        By default the preset's amplifier limit on ``peak_voltage`` and interlock limit on
        ``peak_deflection``.
    batch_runs : int
        Largest batch (runs) of one task, >= ``draws``.

    Returns
    -------
    TuneProblem

    Raises
    ------
    FlmParameterError
        For anything invalid, with a one-line message naming it.
    """
    if controller not in CONTROLLERS:
        raise FlmParameterError(f"controller {controller!r} is not one of {', '.join(CONTROLLERS)}")
    bounds = dict(bounds or {})
    names = list(DEFAULT_VARIABLES if variables is None else variables)
    names += [name for name in bounds if name not in names]
    if not names:
        raise FlmParameterError('tune needs at least one decision variable')
    if len(set(names)) != len(names):
        raise FlmParameterError(f"decision variables {', '.join(names)} name one twice")
    chosen = tuple(_variable(controller, name, bounds.get(name)) for name in names)
    objectives = tuple(DEFAULT_OBJECTIVES if objectives is None else objectives)
    if not objectives:
        raise FlmParameterError('tune needs at least one objective')
    for name in objectives:
        if name not in METRIC_NAMES:
            raise FlmParameterError(f"objective '{name}' is not a metric; use {', '.join(METRIC_NAMES)}")
    if len(set(objectives)) != len(objectives):
        raise FlmParameterError(f"objectives {', '.join(objectives)} name one twice")
    if statistic not in STATISTICS:
        raise FlmParameterError(f"statistic {statistic!r} is not one of {', '.join(STATISTICS)}")
    for label, number, least in (('draws', draws, 1), ('seed', seed, 0), ('batch_runs', batch_runs, 1)):
        if isinstance(number, bool) or not isinstance(number, (int, np.integer)) or number < least:
            raise FlmParameterError(f'{label} = {number!r} must be an integer >= {least}')
    if batch_runs < draws:
        raise FlmParameterError(f'batch_runs = {batch_runs} must be at least draws = {draws} '
                                '(a candidate is never split)')
    if (isinstance(uncertainty, bool) or not isinstance(uncertainty, (int, float))
            or not 0.0 <= uncertainty <= MAX_UNCERTAINTY):
        raise FlmParameterError(f'uncertainty = {uncertainty!r} must be in [0, {MAX_UNCERTAINTY:g}]')
    settings = {'duration': 10.0, **dict(settings or {})}
    for name in settings:
        if name.startswith('uncertainty.'):
            raise FlmParameterError(f'{name} is drawn by tune; set the spread with uncertainty')
        if name in names:
            raise FlmParameterError(f"'{name}' is a decision variable; it cannot also be fixed")
    values = all_specs(settings.get('preset', 'paper')).resolve(settings)
    if constraints is None:
        constraints = (
            Constraint('peak_voltage', float(values['amplifier.voltage_limit']),
                       'the amplifier limit of the preset (a saturated sample is at the limit)'),
            Constraint('peak_deflection', float(values['deflection_limit']),
                       'the interlock limit of the preset'))
    for item in constraints:
        if item.metric not in METRIC_NAMES:
            raise FlmParameterError(f"constraint on '{item.metric}': not a metric; use "
                                    f"{', '.join(METRIC_NAMES)}")
        if not (math.isfinite(item.limit) and item.limit > 0.0):
            raise FlmParameterError(f"constraint {item.metric} < {item.limit!r}: the limit must be a "
                                    'positive number')
    factors = draw_factors(int(draws), float(uncertainty), int(seed), MODEL_PARAMETERS)
    problem = TuneProblem(controller, chosen, objectives, statistic, tuple(constraints), int(draws),
                       float(uncertainty), int(seed), settings, int(batch_runs), factors)
    # One sample of one run: the batch sweep refuses what it cannot run (a controller kind or a
    # feedback it has no batch form of) here, in one line, not after the first generation.
    probe = problem.coordinates(problem.paper_gains())
    simulate_batch(controller, factors[:1], {**settings, 'duration': 1.0 / values['rate']},
                   MODEL_PARAMETERS, gains={v.name: np.array([v.decode(np.array([xi]))[0]])
                                            for v, xi in zip(chosen, probe) if v.choices is None})
    return problem


# ------------------------------------------------------------------------------- the batches
@dataclass(frozen=True)
class BatchTask:
    """One call of ``simulate_batch``: ``C`` candidates x the problem's ``D`` draws.

    Run ``c * D + d`` is candidate ``c`` on plant ``d``. Everything here is plain data, so a task
    pickles to a Dask worker.
    """

    controller: str
    settings: dict
    factors: np.ndarray
    gains: dict
    candidates: int


def _tasks(problem: TuneProblem, x: np.ndarray) -> tuple[list[BatchTask], list[np.ndarray]]:
    """The batches of a population and, for each, the population rows it holds."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    choices = [v for v in problem.variables if v.choices is not None]
    numbers = [v for v in problem.variables if v.choices is None]
    columns = {v.name: i for i, v in enumerate(problem.variables)}
    # candidates that share their choices (switching kind) share a batch
    keys = [tuple(int(v.decode(x[i, columns[v.name]:columns[v.name] + 1])[0]) for v in choices)
            for i in range(x.shape[0])]
    per_task = max(1, problem.batch_runs // problem.draws)
    tasks, rows = [], []
    for key in sorted(set(keys)):
        members = np.array([i for i, k in enumerate(keys) if k == key], dtype=int)
        fixed = {v.name: v.choices[k] for v, k in zip(choices, key)}
        pieces = max(1, math.ceil(len(members) / per_task))
        for part in np.array_split(members, pieces):
            gains = {v.name: np.repeat(v.decode(x[part, columns[v.name]]), problem.draws)
                     for v in numbers}
            tasks.append(BatchTask(problem.controller, {**problem.settings, **fixed},
                                   np.tile(problem.factors, (len(part), 1)), gains, len(part)))
            rows.append(part)
    return tasks, rows


def evaluate_task(task: BatchTask) -> dict:
    """Metrics of every run of ``task``: ``{metric: ndarray (C * D,)}``, plus ``'failed'``.

    A batch in which a run's state became non-finite is run again candidate by candidate; the
    candidates that still fail are marked in ``'failed'`` (their metrics are :data:`_PENALTY`).
    """
    try:
        metrics = dict(simulate_batch(task.controller, task.factors, task.settings,
                                      MODEL_PARAMETERS, gains=task.gains).metrics)
        metrics['failed'] = np.zeros(len(task.factors), dtype=bool)
        return metrics
    except FlmParameterError:
        raise
    except ValueError:
        if task.candidates == 1:
            metrics = {name: np.full(len(task.factors), _PENALTY) for name in METRIC_NAMES}
            metrics['failed'] = np.ones(len(task.factors), dtype=bool)
            return metrics
    draws = len(task.factors) // task.candidates
    parts = []
    for c in range(task.candidates):
        window = slice(c * draws, (c + 1) * draws)
        parts.append(evaluate_task(BatchTask(task.controller, task.settings, task.factors[window],
                                             {k: v[window] for k, v in task.gains.items()}, 1)))
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}


class InProcessEvaluator:
    """Runs the tasks one after the other in this process (the embedded default)."""

    workers = 1

    def map(self, function: Callable, tasks: Sequence) -> list:
        """``[function(task) for task in tasks]``."""
        return [function(task) for task in tasks]


def _reduce(values: np.ndarray, statistic: str) -> np.ndarray:
    """``values`` (candidates, draws) reduced over the draws."""
    if statistic == 'worst':
        return values.max(axis=1)
    if statistic == 'mean':
        return values.mean(axis=1)
    return np.percentile(values, 90.0, axis=1)


@dataclass
class Evaluation:
    """Scores of candidates.

    Attributes
    ----------
    x : ndarray, shape (P, V)
        Search coordinates.
    robust : dict of str to ndarray (P,)
        Every metric reduced over the draws by the problem's statistic.
    worst : dict of str to ndarray (P,)
        Every metric's worst draw.
    f : ndarray, shape (P, n_objectives)
    g : ndarray, shape (P, n_constraints)
        ``worst - limit``, feasible if every entry is < 0 (0 itself counts as violated: a
        saturated amplifier sits exactly at its limit).
    failed : ndarray of bool, shape (P,)
    """

    x: np.ndarray
    robust: dict
    worst: dict
    f: np.ndarray
    g: np.ndarray
    failed: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        """Candidates that meet every constraint and did not diverge."""
        return np.all(self.g < 0.0, axis=1) & ~self.failed


def evaluate(problem: TuneProblem, x, evaluator=None) -> Evaluation:
    """Score candidates over the problem's draws, in its fixed batches.

    Parameters
    ----------
    problem : TuneProblem
        What to score (draws, statistic, objectives, constraints, batches).
    x : array_like, shape (P, V)
        Search coordinates, one row per candidate.
    evaluator : object with ``map(function, tasks)``, optional
        Where the batches run; :class:`InProcessEvaluator` by default.

    Returns
    -------
    Evaluation
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    evaluator = evaluator or InProcessEvaluator()
    tasks, rows = _tasks(problem, x)
    outputs = evaluator.map(evaluate_task, tasks)
    count, draws = x.shape[0], problem.draws
    per_run = {name: np.empty((count, draws)) for name in METRIC_NAMES}
    failed = np.zeros(count, dtype=bool)
    for part, out in zip(rows, outputs):
        for name in METRIC_NAMES:
            per_run[name][part] = np.asarray(out[name]).reshape(len(part), draws)
        failed[part] = np.asarray(out['failed']).reshape(len(part), draws).any(axis=1)
    robust = {name: _reduce(values, problem.statistic) for name, values in per_run.items()}
    worst = {name: values.max(axis=1) for name, values in per_run.items()}
    f = np.column_stack([robust[name] for name in problem.objectives])
    f[failed] = _PENALTY
    g = np.column_stack([worst[c.metric] - c.limit for c in problem.constraints]) \
        if problem.constraints else np.zeros((count, 0))
    # pymoo counts g <= 0 as met; a sample exactly at the limit (saturation) is a violation
    g = np.where(g == 0.0, np.finfo(float).tiny, g)
    g[failed] = _PENALTY
    return Evaluation(x, robust, worst, f, g, failed)


# --------------------------------------------------------------------------------- the result
@dataclass
class TunePoint:
    """A point of the front (or the paper's gains).

    Attributes
    ----------
    index : int
        Position in the front (sorted by the first objective); -1 for the paper's point.
    gains : dict
        Decision variable values.
    robust : dict
        Every metric, reduced over the draws by the statistic.
    worst : dict
        Every metric's worst draw.
    nominal : dict
        Every metric on the nominal plant (the batch sweep's run, ``simulate`` bit for bit in
        the samples, the run ``flm run`` repeats; sums to ~1e-15).
    feasible : bool
    labels : list of str
        Why it was chosen (``knee``, ``best_<objective>``, ``beats_paper``), if it was.
    """

    index: int
    gains: dict
    robust: dict
    worst: dict
    nominal: dict
    feasible: bool = True
    labels: list = field(default_factory=list)

    def as_dict(self) -> dict:
        """JSON-ready form."""
        return {'index': self.index, 'labels': list(self.labels), 'gains': dict(self.gains),
                'robust': {k: float(v) for k, v in self.robust.items()},
                'worst': {k: float(v) for k, v in self.worst.items()},
                'nominal': {k: float(v) for k, v in self.nominal.items()},
                'feasible': bool(self.feasible)}


@dataclass
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    problem : TuneProblem
    front : list of TunePoint
        Every feasible non-dominated point among all candidates evaluated.
    paper : TunePoint
        The paper's gains scored the same way.
    comparison : dict
        :func:`compare_to_paper`.
    evaluations : int
        Candidates evaluated (each over every draw).
    history : list of dict
        Per generation: ``generation``, ``evaluations``, ``front_size``, ``elapsed`` (s).
    population, generations : int
    all_f : ndarray
        Objectives of every candidate evaluated, in order.
    all_x : ndarray
        Their search coordinates.
    all_feasible : ndarray of bool
    """

    problem: TuneProblem
    front: list
    paper: TunePoint
    comparison: dict
    evaluations: int
    history: list
    population: int
    generations: int
    all_f: np.ndarray = field(repr=False)
    all_x: np.ndarray = field(repr=False)
    all_feasible: np.ndarray = field(repr=False)

    def as_dict(self) -> dict:
        """The ``front.json`` document."""
        p = self.problem
        return {
            'controller': p.controller,
            'variables': [{'name': v.name, 'low': v.low, 'high': v.high,
                           **({'choices': list(v.choices)} if v.choices else {})}
                          for v in p.variables],
            'objectives': list(p.objectives),
            'statistic': p.statistic,
            'constraints': [{'metric': c.metric, 'below': c.limit, 'on': 'worst draw',
                             'why': c.why} for c in p.constraints],
            'draws': p.draws, 'uncertainty': p.uncertainty, 'seed': p.seed,
            'settings': dict(p.settings), 'batch_runs': p.batch_runs,
            'population': self.population, 'generations': self.generations,
            'evaluations': self.evaluations,
            'front': [point.as_dict() for point in self.front],
            'paper': self.paper.as_dict(),
            'comparison': self.comparison,
        }


def nominal_metrics(problem: TuneProblem, gains: Mapping[str, object]) -> dict:
    """Metrics of ``gains`` on the nominal plant (:func:`~flm_core.simulation.simulate`).

    The offline twin of ``flm run --params`` with the point's YAML.
    """
    return dict(simulate(problem.controller, {**problem.settings, **gains}).metrics)


# ------------------------------------------------------------------------------- node params
def node_parameters(problem: TuneProblem, gains: Mapping[str, object]) -> dict[str, dict]:
    """Every parameter of the nodes that run one point over ROS, as the offline run uses them
    (:func:`flm_core.simulation.node_parameters` of the problem's settings with the point's gains).

    Returns
    -------
    dict
        ``{executable: {parameter: value}}``.
    """
    return simulation.node_parameters(problem.controller, {**problem.settings, **gains})
