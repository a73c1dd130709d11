"""Figure: `flm tune`: default budget time, paper-gains goal, NSGA-II vs grid, Dask vs in-process."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from bench.harness import Row, interleaved, median, timed

NAME = 'tune'
TITLE = 'flm tune: robust gain tuning'
METHOD = ('`flm_core.tune.tune` on the default problem of `flm tune --disturbance` (I-SMC, '
          'switching_gain/lambda/exponent, objectives rms_error/chattering/peak_deflection, p90 over '
          '32 plants within +/-20 %, 10 s at 1 kHz, NSGA-II 40 x 20 generations = 800 candidates, '
          'in-process), timed once: it is 25 600 closed loops of 10 s, the same deterministic work '
          'each time. The front point with the lowest robust RMS among those no worse than the '
          "paper's gains (K 5, lambda 2, exponent 0.5) in robust chattering, peak voltage and peak "
          'deflection is compared with them. A regular grid of the same budget (9^3 = 729 <= 800) '
          'is scored on the same draws; hypervolumes of both feasible fronts after scaling each '
          'objective to [0, 1] over their union, reference point 1.1. Dask: a LocalCluster of 2 '
          'worker processes (1 thread each, started once, start-up reported apart) against '
          'in-process on a 3-generation run, both with --batch-runs 640 (2 batches per '
          'generation; the default, 2048, makes a generation one batch), interleaved, median of '
          'the repeats; fronts compared as JSON text (every float to the last bit).')


def _problem(ctx):
    from flm_core.tune_problem import make_problem

    if ctx.quick:
        return make_problem('ismc', draws=8, settings={'disturbance.enabled': True, 'duration': 2.0}), 12, 4
    return make_problem('ismc', settings={'disturbance.enabled': True}), 40, 20


def _scaled_hypervolumes(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    from flm_core.tune import hypervolume

    union = np.vstack([a, b])
    low, span = union.min(axis=0), np.ptp(union, axis=0)
    span = np.where(span > 0, span, 1.0)
    reference = np.full(union.shape[1], 1.1)
    return (hypervolume((a - low) / span, reference), hypervolume((b - low) / span, reference))


def measure(ctx) -> list[Row]:
    from distributed import Client, LocalCluster

    from flm_core.tune import grid_search, tune
    from flm_core.tune_problem import InProcessEvaluator
    from flm_tools.tune_cluster import DaskEvaluator

    problem, population, generations = _problem(ctx)
    run = timed(lambda: tune(problem, population, generations))
    result = run.value
    per_generation = [b['elapsed'] - a['elapsed'] for a, b in
                      zip([{'elapsed': 0.0}, *result.history[:-1]], result.history)]
    print(f'   default budget: {result.evaluations} candidates x {problem.draws} plants in '
          f'{run.wall:.1f} s wall ({run.cpu:.1f} s CPU); front {len(result.front)} points')
    rows = [Row('flm tune default budget (800 x 32 plants x 10 s), in-process', run.wall, None, 's',
                None, '<= 120 s', run.wall <= 120.0,
                f'{run.cpu:.1f} s of CPU in one process (one core: the in-process default is '
                f'single-threaded); median generation {median(per_generation):.2f} s for '
                f'{population * problem.draws} closed loops in batches of <= {problem.batch_runs} '
                'runs. Bounded by the batch sweep\'s per-sample numpy work and |s|^p with per-run '
                'exponents (the C library pow, element by element, for bit-identity with the nodes).',
                {'wall_s': run.wall, 'cpu_s': run.cpu, 'evaluations': result.evaluations,
                 'front_size': len(result.front), 'history': result.history})]

    comparison = result.comparison
    paper = result.paper
    reduction = comparison['rms_reduction']
    point = result.front[comparison['point']] if comparison['point'] is not None else None
    rows.append(Row("Front point vs the paper's I-SMC gains (p90, disturbance on)",
                    None if reduction is None else 100.0 * reduction, 30.0, '% lower robust RMS',
                    None, '>= 30 % lower robust RMS, no more chattering / peak V / peak deflection',
                    bool(comparison['goal_met']),
                    comparison['reason'] + (
                        f". Paper's gains: p90 rms {paper.robust['rms_error']:.4g} rad, chattering "
                        f"{paper.robust['chattering']:.4g} V/s, peak deflection "
                        f"{paper.robust['peak_deflection']:.4g} rad (worst draw "
                        f"{paper.worst['peak_deflection']:.4g} rad: the interlock limit is "
                        f"{problem.constraints[1].limit:g}), feasible={paper.feasible}."),
                    {'paper': paper.as_dict(), 'point': None if point is None else point.as_dict(),
                     'comparison': comparison}))

    grid = grid_search(problem, result.evaluations)
    ours_f = np.array([[p.robust[n] for n in problem.objectives] for p in result.front])
    grid_f = np.array([[p.robust[n] for n in problem.objectives] for p in grid.front])
    hv_ours, hv_grid = _scaled_hypervolumes(ours_f, grid_f)
    print(f'   hypervolume NSGA-II {hv_ours:.4f} vs grid {hv_grid:.4f} ({grid.evaluations} candidates)')
    rows.append(Row('Hypervolume: NSGA-II vs a grid of the same budget', hv_ours, hv_grid,
                    'scaled HV', hv_ours / hv_grid if hv_grid > 0 else None, 'larger hypervolume',
                    hv_ours > hv_grid,
                    f'NSGA-II {result.evaluations} candidates, front {len(result.front)} points; grid '
                    f'{grid.evaluations} candidates, front {len(grid.front)} points. A grid spends '
                    'most of its budget where the front is not (the trade-off is a thin surface in '
                    'the gain box); NSGA-II concentrates its samples there.',
                    {'nsga2_hv': hv_ours, 'grid_hv': hv_grid, 'grid_evaluations': grid.evaluations,
                     'grid_front': len(grid.front)}))

    # the default generation is one batch; a cluster needs at least one per worker: both sides
    # get the same cut (so the same front), 2 batches per generation
    problem = dataclasses.replace(problem, batch_runs=population * problem.draws // 2)
    small_generations = 2 if ctx.quick else 3
    started = timed(lambda: LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                         dashboard_address=':0', silence_logs=40))
    cluster = started.value
    with cluster, Client(cluster) as client:
        evaluator = DaskEvaluator(client)
        mine, theirs = interleaved(
            ctx.repeats, lambda: tune(problem, population, small_generations, evaluator),
            lambda: tune(problem, population, small_generations, InProcessEvaluator()))
    same = all(json.dumps(a.value.as_dict()) == json.dumps(b.value.as_dict())
               for a, b in zip(mine, theirs))
    evaluations = population * small_generations
    dask_rate = median(evaluations / t.wall for t in mine)
    local_rate = median(evaluations / t.wall for t in theirs)
    print(f'   Dask 2 workers {dask_rate:.2f} eval/s vs in-process {local_rate:.2f}; same front: {same}')
    rows.append(Row('Dask LocalCluster 2 workers vs in-process', dask_rate, local_rate, 'candidates/s',
                    dask_rate / local_rate, 'same front bit for bit; throughput ratio reported', same,
                    f'{evaluations} candidates x {problem.draws} plants per run; the cluster took '
                    f'{started.wall:.1f} s to start (not counted). Each generation is '
                    f'{-(-population * problem.draws // problem.batch_runs)} batches, so 2 workers '
                    'can at most halve it, on a machine whose 2 cores are shared; the front is the '
                    'same because the batches (and so every sum) are the same wherever they run.',
                    {'dask_wall_s': [t.wall for t in mine], 'in_process_wall_s': [t.wall for t in theirs],
                     'cluster_start_s': started.wall, 'same_front': same}))
    return rows
