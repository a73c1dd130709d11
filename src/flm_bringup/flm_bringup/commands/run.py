"""``flm run``: plant, controller and recorder as separate processes (``--compose``: plant and
controller in one), then the bag's analysis.

``--live`` adds ``live_view`` (:mod:`flm_tools.live_view`), to watch the run in Foxglove.

The system of ``ros2 launch flm_bringup flm.launch.py``, for machines without ``ros2 launch``: see
:mod:`flm_bringup.runner` for how the processes are started, watched and stopped.
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path

from flm_bringup.system import CONTROLLERS
from flm_core.errors import FlmParameterError, FlmUsageError
from flm_core.plant import LINK_SPECS
from flm_tools.cli import INTERRUPTED

HELP = ('run plant, controller and recorder as separate ROS processes on a private domain (--compose: '
        'plant and controller in one), then print the analysis of the bag')


def add_arguments(parser) -> None:
    """Add the ``flm run`` options."""
    parser.add_argument('--controller', choices=CONTROLLERS, default='ismc',
                        help='the law: <law>_node of flm_controller (default ismc)')
    parser.add_argument('--observer', action='store_true',
                        help='close the loop through observer_node: the controller feeds back its '
                             'estimate from the encoder and strain gauge (flm/observer/joint_states)')
    parser.add_argument('--disturbance', action='store_true', help="add eq 27's disturbance")
    parser.add_argument('--duration', type=float, default=30.0, metavar='S',
                        help='sim seconds to run (the plant stops at t = S), default 30')
    parser.add_argument('--bag', type=Path, default=None, metavar='PATH',
                        help='MCAP bag to write: a new file (an existing file or a directory is '
                             'refused); default '
                             'runs/run_<controller>[_disturbance]_<time>.mcap')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help='parameter YAML (node_name: ros__parameters: ...) applied after the '
                             "config files, as the launch file's params_file")
    parser.add_argument('--mode', choices=('lockstep', 'realtime'), default=None,
                        help='plant stepping (default from the parameter files: lockstep)')
    parser.add_argument('--link-model', choices=LINK_SPECS['link_model'].choices, default=None,
                        help="the simulated link: lumped (the paper's model) or beam (N bending modes, "
                             'docs/beam.md); default from the parameter files: lumped')
    for name, metavar in (('link_modes', 'N'), ('modal_damping', 'ZETA'), ('gauge_position', 'M')):
        spec = LINK_SPECS[name]
        parser.add_argument('--' + name.replace('_', '-'), type=type(spec.default), default=None,
                            metavar=metavar, help=f'(beam) {spec.description}; default from the '
                                                  f'parameter files: {spec.default}')
    parser.add_argument('--compose', action=argparse.BooleanOptionalAction, default=False,
                        help='run plant, observer and controller in one composed_loop process '
                             'beside the recorder\'s: the same nodes, topics and bag, a lockstep run '
                             'in about half the wall time (default: a process per node, as on the '
                             'bench; flm table --ros composes)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--live', action='store_true',
                        help='also run live_view: the run on a Foxglove WebSocket server '
                             '(ws://127.0.0.1:8765 unless --live-host/--live-port)')
    parser.add_argument('--live-host', default='127.0.0.1', metavar='HOST',
                        help='address live_view listens on (default 127.0.0.1: this machine only)')
    parser.add_argument('--live-port', type=int, default=8765, metavar='PORT',
                        help='port of live_view (default 8765)')


def default_bag(controller: str, disturbance: bool, now: datetime | None = None) -> Path:
    """``runs/run_ismc_disturbance_20250101-120000.mcap`` (``runs/`` is where results go)."""
    stamp = (now or datetime.now()).strftime('%Y%m%d-%H%M%S')
    return Path('runs') / f"run_{controller}{'_disturbance' if disturbance else ''}_{stamp}.mcap"


def analyze(outcome):
    """The run's bag (every file of a split one, in order) as a result object
    (:mod:`flm_tools.analysis`).
    """
    from flm_bringup.runner import analyze_outcome

    return analyze_outcome(outcome)


def print_result(result, outcome, as_json: bool, stream=None) -> None:
    """Print the metrics of a ROS run like ``flm sim`` does (``--json``: full precision)."""
    from flm_core.metrics import METRIC_NAMES

    stream = stream or sys.stdout
    settings = result.settings or {}
    if as_json:
        print(json.dumps({
            'controller': result.controller,
            'disturbance': bool(settings.get('disturbance.enabled', False)),
            'duration': outcome.sim_time,
            'rate': settings.get('rate'),
            'law': settings.get('law'),
            'preset': settings.get('preset'),
            'mode': settings.get('mode'),
            'bag': str(outcome.bag),
            'samples': int(len(result.time)),
            'wall_time': outcome.wall_time,
            'ros_domain_id': outcome.domain_id,
            **{name: result.metrics[name] for name in METRIC_NAMES},
        }), file=stream)
        return
    print(f"{result.controller}  disturbance={settings.get('disturbance.enabled', False)}  "
          f"law={settings.get('law')}  preset={settings.get('preset')}  "
          f"{outcome.sim_time:g} s at {settings.get('rate', 0):g} Hz  "
          f"mode={settings.get('mode')}  ROS_DOMAIN_ID={outcome.domain_id}", file=stream)
    print(f'  bag {outcome.bag}: {len(result.time)} samples, {outcome.wall_time:.1f} s wall',
          file=stream)
    for name, meaning in METRIC_NAMES.items():
        print(f'  {name:<16}{result.metrics[name]:>12.6g}   {meaning}', file=stream)


def run(args) -> int:
    """Run ``flm run``."""
    from flm_bringup.claims import bag_file
    from flm_bringup.processes import terminate_as_interrupt
    from flm_bringup.runner import ProgressBar, RunSpec, run_system, sample_problems

    if args.params is not None and not args.params.is_file():
        raise FlmUsageError(f'--params {args.params}: no such file')
    if not 0 < args.live_port <= 65535:
        raise FlmUsageError(f'--live-port must be within 1-65535, not {args.live_port}')
    bag = bag_file(args.bag if args.bag is not None else default_bag(args.controller, args.disturbance))
    link = {name: getattr(args, name) for name in LINK_SPECS.defaults()
            if getattr(args, name) is not None}
    try:
        link = {name: LINK_SPECS[name].validate(value) for name, value in link.items()}
    except FlmParameterError as error:
        raise FlmUsageError(str(error)) from None
    spec = RunSpec(controller=args.controller, duration=args.duration, bag=bag,
                   disturbance=True if args.disturbance else None, mode=args.mode,
                   params_file=args.params, observer=args.observer, plant_parameters=link,
                   live=(args.live_host, args.live_port) if args.live else None,
                   compose=args.compose)
    bar = ProgressBar()
    label = (f"{args.controller}{' +observer' if args.observer else ''}"
             f"{' +disturbance' if args.disturbance else ''}")
    # SIGINT and SIGTERM stop the command at any moment, the analysis after the run included: a
    # run started with `&` from a script inherits SIGINT ignored, and run_system's own handler
    # gives the ignored one back when it returns, so `kill -INT` during a long analysis did nothing.
    with terminate_as_interrupt():
        try:
            outcome = run_system(spec, progress=lambda sim, wall: bar.update(label, sim, spec.duration,
                                                                             wall),
                                 label='flm run')
        except KeyboardInterrupt:
            bar.done('flm run: interrupted; every node stopped'
                     + (f', partial bag kept: {bag}' if bag.exists() else ''))
            return INTERRUPTED  # said: the command line's own "interrupted" would say it twice
        bar.done(f'flm run: {spec.duration:g} s of sim in {outcome.wall_time:.1f} s wall; bag {bag}')
        try:
            result = analyze(outcome)
            problems = sample_problems(result, spec.duration)
            if problems:
                print(f'flm run: warning: the bag {problems}', file=sys.stderr)
            print_result(result, outcome, args.json)
        except KeyboardInterrupt:
            # The nodes are gone and the recorder closed the bag before run_system returned.
            print(f'flm run: interrupted during the analysis; the bag is complete: {outcome.bag}',
                  file=sys.stderr)
            return INTERRUPTED
    return 0
