r"""Robust multi-objective gain tuning: a Pareto front of sliding-mode gains over uncertain plants.

The problem (decision variables, draws, statistic, objectives, constraints, the batch tasks and
their evaluation) is :mod:`flm_core.tune_problem`, which loads no optimiser. This module
searches it: pymoo's NSGA-II (:func:`tune`) or a regular grid (:func:`grid_search`, the baseline),
and reads the result: the non-dominated front, its labelled points (``best_<objective>``, ``knee``,
``beats_paper``) and the paper's gains scored the same way. An evaluator (``map(function, tasks)``)
runs each generation's fixed list of tasks: :class:`~flm_core.tune_problem.InProcessEvaluator` by
default, a Dask cluster through :mod:`flm_tools.tune_cluster` (this module imports no Dask and no
rclpy); the front does not depend on where the tasks run.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import numpy as np
from pymoo.algorithms.moo.nsga2 import NSGA2
from pymoo.core.callback import Callback
from pymoo.core.problem import Problem
from pymoo.indicators.hv import HV
from pymoo.optimize import minimize
from pymoo.util.nds.non_dominated_sorting import NonDominatedSorting

from flm_core.errors import FlmParameterError
from flm_core.metrics import METRIC_NAMES
from flm_core.tune_problem import (
    Evaluation,
    InProcessEvaluator,
    TunePoint,
    TuneProblem,
    TuneResult,
    evaluate,
)

__all__ = [
    'tune',
    'grid_search',
    'non_dominated',
    'hypervolume',
    'compare_to_paper',
]


def non_dominated(f: np.ndarray, feasible: np.ndarray | None = None) -> np.ndarray:
    """Indices of the non-dominated rows of ``F`` among the feasible ones (duplicates once)."""
    f = np.asarray(f, dtype=float)
    candidates = np.flatnonzero(np.ones(len(f), bool) if feasible is None else feasible)
    if candidates.size == 0:
        return candidates
    _, first = np.unique(f[candidates], axis=0, return_index=True)
    candidates = candidates[np.sort(first)]
    front = NonDominatedSorting().do(f[candidates], only_non_dominated_front=True)
    return np.sort(candidates[np.asarray(front, dtype=int)])


def hypervolume(f: np.ndarray, reference: Sequence[float]) -> float:
    """Hypervolume of the points ``F`` (minimised) up to ``reference`` (pymoo's HV)."""
    f = np.atleast_2d(np.asarray(f, dtype=float))
    inside = f[np.all(f < np.asarray(reference), axis=1)]
    return float(HV(ref_point=np.asarray(reference, dtype=float))(inside)) if len(inside) else 0.0


def _nominal(problem: TuneProblem, x: np.ndarray, evaluator) -> dict:
    """Every metric of each candidate on the nominal plant, all candidates in one batch sweep.

    The batch's runs are ``simulate``'s bit for bit; its metric sums agree to ~1e-15
    (:func:`~flm_core.tune_problem.nominal_metrics` is the single run).
    """
    nominal = dataclasses.replace(problem, draws=1, factors=np.ones((1, problem.factors.shape[1])))
    return evaluate(nominal, x, evaluator).worst


def _points(problem: TuneProblem, ev: Evaluation, rows: np.ndarray, evaluator) -> list[TunePoint]:
    nominal = _nominal(problem, ev.x[rows], evaluator) if len(rows) else {}
    points = []
    for i, row in enumerate(rows):
        gains = problem.gains_of(ev.x[row])
        points.append(TunePoint(i, gains, {k: float(v[row]) for k, v in ev.robust.items()},
                                {k: float(v[row]) for k, v in ev.worst.items()},
                                {k: float(v[i]) for k, v in nominal.items()}, bool(ev.feasible[row])))
    return points


def _label(front: list[TunePoint], problem: TuneProblem, comparison: dict) -> None:
    if not front:
        return
    f = np.array([[p.robust[name] for name in problem.objectives] for p in front])
    for j, name in enumerate(problem.objectives):
        front[int(np.argmin(f[:, j]))].labels.append(f'best_{name}')
    span = f.max(axis=0) - f.min(axis=0)
    scaled = (f - f.min(axis=0)) / np.where(span > 0, span, 1.0)
    front[int(np.argmin(np.linalg.norm(scaled, axis=1)))].labels.append('knee')
    if comparison.get('point') is not None:
        front[comparison['point']].labels.append('beats_paper')


def compare_to_paper(front: list[TunePoint], paper: TunePoint, target: float = 0.3) -> dict:
    """The front point with the lowest robust RMS error among those no worse than the paper's
    gains in robust chattering, peak voltage and peak deflection.

    Returns
    -------
    dict
        ``point`` (front index or None), ``rms_reduction`` (fraction, vs the paper's robust RMS),
        ``goal_met`` (reduction >= ``target``) and ``reason`` in words.
    """
    guarded = ('chattering', 'peak_voltage', 'peak_deflection')
    eligible = [p for p in front if all(p.robust[m] <= paper.robust[m] for m in guarded)]
    if not eligible:
        return {'point': None, 'rms_reduction': None, 'goal_met': False, 'target': target,
                'reason': 'no front point has the paper gains\' chattering, peak voltage and peak '
                          'deflection or less'}
    best = min(eligible, key=lambda p: p.robust['rms_error'])
    reduction = 1.0 - best.robust['rms_error'] / paper.robust['rms_error']
    met = reduction >= target
    reason = (f"point {best.index}: robust RMS {best.robust['rms_error']:.4g} rad vs the paper's "
              f"{paper.robust['rms_error']:.4g} ({100 * reduction:.1f} % lower) at no more chattering, "
              'peak voltage or peak deflection')
    if not met:
        reason += (f'; the {100 * target:g} % goal is not reached: at the paper\'s chattering '
                   'budget this is the lowest RMS on the front')
    return {'point': best.index, 'rms_reduction': float(reduction), 'goal_met': bool(met),
            'target': target, 'reason': reason}


class _PymooProblem(Problem):
    """The tuning problem as pymoo sees it: one :func:`evaluate` per generation."""

    def __init__(self, problem: TuneProblem, evaluator, archive: list) -> None:
        super().__init__(n_var=len(problem.variables), n_obj=len(problem.objectives),
                         n_ieq_constr=len(problem.constraints), xl=problem.lower(),
                         xu=problem.upper())
        self.tune_problem = problem
        self.evaluator = evaluator
        self.archive = archive

    def _evaluate(self, x, out, *args, **kwargs):
        ev = evaluate(self.tune_problem, x, self.evaluator)
        self.archive.append(ev)
        out['F'] = ev.f
        if self.n_ieq_constr:
            out['G'] = ev.g


class _Progress(Callback):
    def __init__(self, archive: list, history: list, progress, generations: int) -> None:
        super().__init__()
        self.archive, self.history, self.progress = archive, history, progress
        self.generations = generations
        self.started = time.perf_counter()

    def notify(self, algorithm) -> None:
        f = np.concatenate([ev.f for ev in self.archive])
        feasible = np.concatenate([ev.feasible for ev in self.archive])
        row = {'generation': int(algorithm.n_gen), 'evaluations': int(len(f)),
               'front_size': int(len(non_dominated(f, feasible))),
               'elapsed': time.perf_counter() - self.started}
        self.history.append(row)
        if self.progress is not None:
            self.progress(row, self.generations)


def _merge(evaluations: Sequence[Evaluation]) -> Evaluation:
    return Evaluation(np.concatenate([e.x for e in evaluations]),
                      {k: np.concatenate([e.robust[k] for e in evaluations]) for k in METRIC_NAMES},
                      {k: np.concatenate([e.worst[k] for e in evaluations]) for k in METRIC_NAMES},
                      np.concatenate([e.f for e in evaluations]),
                      np.concatenate([e.g for e in evaluations]),
                      np.concatenate([e.failed for e in evaluations]))


def _result(problem: TuneProblem, archive: list[Evaluation], evaluator, history: list,
            population: int, generations: int) -> TuneResult:
    merged = _merge(archive)
    rows = non_dominated(merged.f, merged.feasible)
    rows = rows[np.lexsort(merged.f[rows].T[::-1])]   # by the first objective, then the next
    front = _points(problem, merged, rows, evaluator)
    paper_eval = evaluate(problem, problem.coordinates(problem.paper_gains())[None, :], evaluator)
    paper = _points(problem, paper_eval, np.array([0]), evaluator)[0]
    paper.index = -1
    paper.labels = ['paper']
    comparison = compare_to_paper(front, paper)
    _label(front, problem, comparison)
    return TuneResult(problem, front, paper, comparison, int(len(merged.f)), history, population,
                      generations, merged.f, merged.x, merged.feasible)


def tune(problem: TuneProblem, population: int = 40, generations: int = 20, evaluator=None,
         progress: Callable[[dict, int], None] | None = None) -> TuneResult:
    """Find the robust Pareto front of ``problem`` with NSGA-II.

    Parameters
    ----------
    problem : TuneProblem
        What to optimise (:func:`~flm_core.tune_problem.make_problem`); its seed seeds NSGA-II too.
    population : int
        NSGA-II population size (>= 4).
    generations : int
        Generations (>= 1); ``population * generations`` candidates are evaluated.
    evaluator : object with ``map(function, tasks)``, optional
        Where the batches run (:class:`~flm_core.tune_problem.InProcessEvaluator` by default;
        a Dask client through :class:`flm_tools.tune_cluster.DaskEvaluator`). The result does
        not depend on it.
    progress : callable, optional
        ``progress(row, generations)`` after each generation, ``row`` as in
        :attr:`TuneResult.history`.

    Returns
    -------
    TuneResult

    Raises
    ------
    FlmParameterError
        For a population < 4 or generations < 1.
    """
    for label, number, least in (('population', population, 4), ('generations', generations, 1)):
        if isinstance(number, bool) or not isinstance(number, (int, np.integer)) or number < least:
            raise FlmParameterError(f'{label} = {number!r} must be an integer >= {least}')
    evaluator = evaluator or InProcessEvaluator()
    archive: list[Evaluation] = []
    history: list[dict] = []
    wrapped = _PymooProblem(problem, evaluator, archive)
    minimize(wrapped, NSGA2(pop_size=int(population), eliminate_duplicates=True),
             ('n_gen', int(generations)), seed=problem.seed, verbose=False,
             callback=_Progress(archive, history, progress, int(generations)))
    return _result(problem, archive, evaluator, history, int(population), int(generations))


def grid_search(problem: TuneProblem, budget: int, evaluator=None) -> TuneResult:
    """The same problem searched on a regular grid of at most ``budget`` candidates.

    ``n`` points per variable with ``n ** V <= budget``, ends included (the baseline NSGA-II is
    compared with at the same evaluation budget).
    """
    per_axis = max(2, int(math.floor(budget ** (1.0 / len(problem.variables)) + 1e-9)))
    axes = [np.linspace(v.low, v.high, per_axis) if v.choices is None
            else np.arange(len(v.choices), dtype=float) for v in problem.variables]
    x = np.array(np.meshgrid(*axes, indexing='ij')).reshape(len(axes), -1).T
    evaluator = evaluator or InProcessEvaluator()
    archive = [evaluate(problem, x, evaluator)]
    return _result(problem, archive, evaluator, [], len(x), 1)
