"""``flm tune``: the robust Pareto front of a controller's gains (:mod:`flm_core.tune`), and
``flm tune --verify POINT``: one point of it through the ROS graph, checked against offline.

Outputs in ``--out DIR``: ``front.json`` (every non-dominated point: gains, robust objectives,
worst draws, nominal metrics), ``front.png`` (objectives pairwise, the paper's gains marked) and
``point_<i>.yaml`` for each chosen point (``knee``, ``best_<objective>``, ``beats_paper``), a
parameter file that ``ros2 run flm_controller ismc_node --ros-args --params-file FILE`` and
``flm run --params FILE`` load as is. See docs/tuning.md.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import yaml

from flm_core.errors import FlmUsageError
from flm_core.metrics import METRIC_NAMES
from flm_core.simulation import simulate
from flm_core.sweep import MAX_UNCERTAINTY
from flm_core.tune_problem import (
    CONTROLLERS,
    DEFAULT_OBJECTIVES,
    DEFAULT_VARIABLES,
    STATISTICS,
    make_problem,
    node_parameters,
)
from flm_tools.commands.sim import add_settings_arguments, settings_from_args
from flm_tools.tune_cluster import open_evaluator

HELP = ('find the robust Pareto front of a controller\'s gains over plants drawn within '
        '+/- uncertainty (NSGA-II), write front.json, a plot and params YAMLs; --verify POINT runs '
        'one through the ROS graph')

#: Largest relative difference between the bag's metrics and the offline ones that --verify
#: accepts (the lockstep run is the offline computation; the metrics of its bag are summed anew).
VERIFY_TOLERANCE = 1e-9


def add_arguments(parser) -> None:
    """Add the ``flm tune`` options."""
    parser.add_argument('--controller', choices=CONTROLLERS, default='ismc')
    parser.add_argument('--variables', default=','.join(DEFAULT_VARIABLES), metavar='NAMES',
                        help='comma-separated decision variables, default '
                             f"{','.join(DEFAULT_VARIABLES)} (also boundary_layer, "
                             'super_twisting_gain, switching, damping.*)')
    parser.add_argument('--bounds', action='append', default=[], metavar='NAME=LO:HI',
                        help='search range of a variable, inside its parameter spec '
                             '(e.g. switching_gain=1:30); adds the variable if missing')
    parser.add_argument('--objectives', default=','.join(DEFAULT_OBJECTIVES), metavar='METRICS',
                        help=f"comma-separated metrics to minimise, default {','.join(DEFAULT_OBJECTIVES)}")
    parser.add_argument('--statistic', default='p90', metavar='STAT',
                        help=f"reduction over the draws: {', '.join(STATISTICS)} (worst case); default p90")
    parser.add_argument('--draws', type=int, default=32, help='plants per candidate, default 32')
    parser.add_argument('--uncertainty', type=float, default=0.2,
                        help=f'relative half-width of the draws, in [0, {MAX_UNCERTAINTY:g}], default 0.2')
    parser.add_argument('--seed', type=int, default=0, help='seed of draws and optimiser, default 0')
    parser.add_argument('--population', type=int, default=40, help='NSGA-II population, default 40')
    parser.add_argument('--generations', type=int, default=20, help='generations, default 20')
    parser.add_argument('--batch-runs', type=int, default=2048, metavar='R',
                        help='largest batch of runs simulated at once (the unit sent to a worker; '
                             'default 2048: a default generation is one batch); the front depends '
                             'on it, not on where batches run. On a cluster, lower it to get a '
                             'batch per worker')
    parser.add_argument('--feedback', choices=('true_state', 'observer'), default=None,
                        help='state the controller sees (default true_state)')
    parser.add_argument('--workers', type=int, default=None, metavar='N',
                        help='run the batches on a local Dask cluster of N worker processes')
    parser.add_argument('--scheduler', default=None, metavar='ADDRESS',
                        help='run the batches on a running Dask cluster (tcp://host:8786)')
    parser.add_argument('--out', type=Path, default=Path('runs/tune'), metavar='DIR',
                        help='output directory (new or empty), default runs/tune; with --verify '
                             'the directory of the front')
    parser.add_argument('--progress', action='store_true',
                        help='show the progress bar even when stderr is not a terminal')
    parser.add_argument('--verify', default=None, metavar='POINT',
                        help="run a point of DIR/front.json (its index or a label such as knee) "
                             "through the ROS graph in lockstep and check the bag's metrics equal "
                             'the offline ones')
    add_settings_arguments(parser, set_help='a fixed controller, reference or plant parameter, '
                                            'e.g. law=paper')


def _names(text: str, what: str) -> list[str]:
    names = [part.strip() for part in text.split(',') if part.strip()]
    if not names:
        raise FlmUsageError(f'--{what} names nothing')
    return names


def _bounds(items: list[str]) -> dict:
    bounds = {}
    for item in items:
        name, sep, text = item.partition('=')
        low, colon, high = text.partition(':')
        try:
            if not (sep and colon):
                raise ValueError
            bounds[name.strip()] = (float(low), float(high))
        except ValueError:
            raise FlmUsageError(f'--bounds {item!r} must be NAME=LOW:HIGH, e.g. '
                                'switching_gain=1:30') from None
    return bounds


def _problem(args):
    settings = settings_from_args(args)
    if args.feedback is not None:
        settings['feedback'] = args.feedback
    return make_problem(args.controller, _names(args.variables, 'variables'), _bounds(args.bounds),
                        _names(args.objectives, 'objectives'), args.statistic, args.draws,
                        args.uncertainty, args.seed, settings, batch_runs=args.batch_runs)


def _check_out(out: Path) -> None:
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FlmUsageError(f'--out {out} exists and is not an empty directory (a front is never '
                            'overwritten): choose another')


class _Bar:
    """tqdm on stderr: generation, evaluations/s and the current front size."""

    def __init__(self, generations: int, enabled: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=generations, unit='gen', file=sys.stderr, disable=not enabled,
                        dynamic_ncols=True, desc='flm tune')

    def __call__(self, row: dict, generations: int) -> None:
        rate = row['evaluations'] / row['elapsed'] if row['elapsed'] > 0 else 0.0
        self.bar.set_postfix_str(f"{rate:.1f} eval/s, front {row['front_size']}", refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def params_document(controller: str, nodes: dict, header: str) -> str:
    """A ROS parameter YAML of ``{executable: {name: value}}`` (dotted names nested, as rcl reads)."""
    tree = {}
    for node, values in nodes.items():
        body: dict = {}
        for name, value in values.items():
            *parents, leaf = name.split('.')
            place = body
            for part in parents:
                place = place.setdefault(part, {})
            place[leaf] = value
        tree[node] = {'ros__parameters': body}
    return header + yaml.safe_dump(tree, sort_keys=False, default_flow_style=None)


def _write_points(problem, result, out: Path) -> dict:
    # the topic names come with the message packages: loaded only to write the files
    from flm_ros_common.interface import TOPICS

    written = {}
    for point in result.front:
        if not point.labels:
            continue
        nodes = node_parameters(problem, point.gains)
        controller_node = f'{problem.controller}_node'
        for node in nodes:
            if node != 'plant_node':
                # as config/<controller>_node.yaml: follow the plant's /clock, so the file alone
                # configures `ros2 run ... --params-file` like the launch file does
                nodes[node] = {'use_sim_time': True, **nodes[node]}
        nodes[controller_node]['state_topic'] = (
            TOPICS['observer_state'] if problem.settings.get('feedback') == 'observer'
            else TOPICS['joint_states'])
        robust = ', '.join(f'{name} {point.robust[name]:.4g}' for name in problem.objectives)
        gains = ', '.join(f'{k} = {v:.6g}' if isinstance(v, float) else f'{k} = {v}'
                          for k, v in point.gains.items())
        header = (f"# flm tune point {point.index} ({', '.join(point.labels)}): {gains}\n"
                  f'# {problem.statistic} over {problem.draws} plants within '
                  f'+/-{100 * problem.uncertainty:g} %: {robust}\n'
                  f'# Every parameter of the run it was tuned for: load with\n'
                  f'#   ros2 run flm_controller {controller_node} --ros-args --params-file THIS\n'
                  f'#   flm run --controller {problem.controller} --params THIS\n')
        path = out / f'point_{point.index}.yaml'
        path.write_text(params_document(problem.controller, nodes, header))
        written[point.index] = path.name
    return written


def _print_summary(result, out: Path, written: dict) -> None:
    p = result.problem
    print(f"flm tune {p.controller}: {result.evaluations} candidates x {p.draws} plants "
          f"(+/-{100 * p.uncertainty:g} %, seed {p.seed}), {p.statistic} over the draws, "
          f"{p.settings.get('duration'):g} s horizon; front of {len(result.front)} points")
    head = f"  {'point':<26}" + ''.join(f'{name:>16}' for name in (*p.names, *p.objectives))
    print(head)

    def row(label, point):
        cells = [f'{v:>16.4g}' if isinstance(v, float) else f'{v:>16}' for v in point.gains.values()]
        cells += [f'{point.robust[name]:>16.4g}' for name in p.objectives]
        print(f'  {label:<26}' + ''.join(cells))

    row('paper', result.paper)
    for point in result.front:
        if point.labels:
            row(f"{point.index} {','.join(point.labels)}"[:26], point)
    print(f"  vs the paper's gains: {result.comparison['reason']}")
    print(f"  wrote {out / 'front.json'}, {out / 'front.png'}"
          + (f", {len(written)} params YAMLs (point_<i>.yaml)" if written else ''))


def _run_tune(args) -> int:
    problem = _problem(args)
    _check_out(args.out)
    with open_evaluator(args.workers, args.scheduler) as evaluator:
        # The optimiser and the plotting library only once every option is accepted: a refusal
        # is said in about half a second, not two (see flm_core.tune_problem).
        from flm_core.tune import tune
        from flm_tools.tune_plot import save_front_figure

        args.out.mkdir(parents=True, exist_ok=True)
        bar = _Bar(args.generations, args.progress or sys.stderr.isatty())
        try:
            result = tune(problem, args.population, args.generations, evaluator, bar)
        finally:
            bar.close()
    written = _write_points(problem, result, args.out)
    document = result.as_dict()
    for point in document['front']:
        point['yaml'] = written.get(point['index'])
    (args.out / 'front.json').write_text(json.dumps(document, indent=1) + '\n')
    save_front_figure(document, args.out / 'front.png')
    if args.json:
        print(json.dumps(document))
    else:
        _print_summary(result, args.out, written)
    return 0


# ------------------------------------------------------------------------------------- verify
def _find_point(document: dict, which: str) -> dict:
    front = document['front']
    if which.isdigit():
        matches = [p for p in front if p['index'] == int(which)]
    else:
        matches = [p for p in front if which in p['labels']]
    if not matches:
        labels = sorted({label for p in front for label in p['labels']})
        raise FlmUsageError(f'--verify {which}: no such point in the front (indices 0..'
                            f"{len(front) - 1}, labels {', '.join(labels)})")
    return matches[0]


def _flm_run(argv: list[str]) -> dict:
    """``flm run ... --json`` as a process (the system the user runs); its printed metrics."""
    command = [sys.executable, '-m', 'flm_tools.cli', 'run', *argv, '--json']
    done = subprocess.run(command, stdout=subprocess.PIPE, stderr=None, text=True, check=False)
    if done.returncode != 0:
        raise FlmUsageError(f'--verify: flm run exited with status {done.returncode} '
                            '(its error is above)')
    return json.loads(done.stdout.strip().splitlines()[-1])


def _run_verify(args) -> int:
    path = args.out / 'front.json'
    try:
        document = json.loads(path.read_text())
    except OSError:
        raise FlmUsageError(f'--verify: no front at {path} (run flm tune --out {args.out} first)') from None
    except json.JSONDecodeError:
        raise FlmUsageError(f'--verify: {path} is not a front.json') from None
    point = _find_point(document, args.verify)
    if not point.get('yaml'):
        raise FlmUsageError(f"--verify {args.verify}: point {point['index']} has no params YAML "
                            '(only the labelled points have one)')
    settings = {**document['settings'], **point['gains']}
    observer = settings.get('feedback', 'true_state') == 'observer'
    controller = document['controller']
    offline = simulate(controller, settings).metrics
    duration = float(settings['duration'])
    number = 0
    while (bag := args.out / f"verify_point_{point['index']}_{number}.mcap").exists():
        number += 1
    printed = _flm_run(['--controller', controller, '--params', os.fspath(args.out / point['yaml']),
                        '--duration', repr(duration), '--bag', os.fspath(bag), '--mode', 'lockstep',
                        *(['--observer'] if observer else [])])
    worst = 0.0
    rows = []
    for name in METRIC_NAMES:
        ours, ros = float(offline[name]), float(printed[name])
        difference = abs(ros - ours) / max(abs(ours), 1e-300) if ros != ours else 0.0
        worst = max(worst, difference)
        rows.append({'metric': name, 'offline': ours, 'ros': ros, 'relative_difference': difference})
    ok = math.isfinite(worst) and worst <= VERIFY_TOLERANCE
    if args.json:
        print(json.dumps({'point': point['index'], 'labels': point['labels'], 'gains': point['gains'],
                          'bag': os.fspath(bag), 'duration': duration, 'metrics': rows,
                          'largest_relative_difference': worst, 'tolerance': VERIFY_TOLERANCE,
                          'equal': ok}))
    else:
        print(f"flm tune --verify {args.verify}: point {point['index']} ({', '.join(point['labels'])}) "
              f'through the ROS graph, {duration:g} s lockstep; bag {bag}')
        print(f"  {'metric':<16}{'offline':>16}{'ros bag':>16}{'rel. diff':>12}")
        for row in rows:
            print(f"  {row['metric']:<16}{row['offline']:>16.10g}{row['ros']:>16.10g}"
                  f"{row['relative_difference']:>12.2g}")
        print('  equal: the bag\'s metrics are the offline ones' + (' bit for bit' if worst == 0.0 else
              f' within {VERIFY_TOLERANCE:g}') if ok else
              f'  DIFFERENT: largest relative difference {worst:.3g} > {VERIFY_TOLERANCE:g}')
    return 0 if ok else 1


def run(args) -> int:
    """Run ``flm tune``."""
    for name in ('draws', 'population', 'generations', 'batch_runs'):
        if getattr(args, name) < 1:
            raise FlmUsageError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    if args.verify is not None:
        return _run_verify(args)
    return _run_tune(args)
