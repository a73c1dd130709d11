"""``flm sweep``: a robustness sweep over plants drawn within +/- u of nominal, simulated at once."""

from __future__ import annotations

import json
import math

from flm_core.errors import FlmUsageError
from flm_core.laws import CONTROLLER_KINDS
from flm_core.metrics import METRIC_NAMES
from flm_core.sweep import MAX_UNCERTAINTY, MODEL_PARAMETERS, sweep
from flm_tools.commands.sim import add_settings_arguments, settings_from_args

HELP = ('simulate N plants whose physical parameters are drawn within +/- uncertainty of nominal, '
        'all at once, and print the RMS-error distribution')


def add_arguments(parser) -> None:
    """Add the ``flm sweep`` options."""
    parser.add_argument('--controller', choices=CONTROLLER_KINDS, default='ismc')
    parser.add_argument('--runs', type=int, default=100, help='number of plants (>= 1), default 100')
    parser.add_argument('--uncertainty', type=float, default=0.2,
                        help=f'relative half-width of the uniform draws, in [0, {MAX_UNCERTAINTY:g}], '
                             'default 0.2 (+/- 20 %%)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the draws (>= 0), default 0')
    add_settings_arguments(
        parser, set_help='a shared controller, reference or plant parameter, e.g. switching_gain=8.0')


def _check(args) -> None:
    if args.runs < 1:
        raise FlmUsageError(f'--runs must be at least 1, got {args.runs}')
    if not (math.isfinite(args.uncertainty) and 0.0 <= args.uncertainty <= MAX_UNCERTAINTY):
        raise FlmUsageError(f'--uncertainty must be in [0, {MAX_UNCERTAINTY:g}], got {args.uncertainty:g}')
    if args.seed < 0:
        raise FlmUsageError(f'--seed must be >= 0, got {args.seed}')
    for item in args.overrides:
        name = item.partition('=')[0].strip()
        if name.startswith('uncertainty.'):
            raise FlmUsageError(f'--set {name} is drawn by the sweep; use --uncertainty')
        if name == 'feedback':
            raise FlmUsageError('--set feedback: the sweep feeds every controller the true state')


def run(args) -> int:
    """Run ``flm sweep``."""
    _check(args)
    settings = settings_from_args(args)
    result = sweep(args.controller, args.runs, args.uncertainty, args.seed, settings)
    batch = result.batch
    values = batch.settings
    worst = result.worst
    if args.json:
        print(json.dumps({
            'controller': args.controller,
            'runs': args.runs,
            'uncertainty': args.uncertainty,
            'seed': args.seed,
            'parameters': list(batch.names),
            'disturbance': values['disturbance.enabled'],
            'duration': values['duration'],
            'rate': values['rate'],
            'law': values['law'],
            'preset': values['preset'],
            'rms_error': result.summary['rms_error'],
            'metrics': result.summary,
            'worst': {'run': worst,
                      'metrics': {name: float(batch.metrics[name][worst]) for name in METRIC_NAMES},
                      'parameters': result.worst_parameters()},
        }))
        return 0
    spread = f'{100.0 * args.uncertainty:g} %'
    print(f'{args.controller}  {args.runs} plants, {", ".join(MODEL_PARAMETERS)} each uniform within '
          f'+/- {spread} of nominal (efficiencies at most 1; seed {args.seed}); controller on the '
          'nominal model')
    print(f"  disturbance={values['disturbance.enabled']}  law={values['law']}  "
          f"preset={values['preset']}  {values['duration']:g} s at {values['rate']:g} Hz")
    print(f"  {'metric':<16}{'mean':>12}{'p50':>12}{'p95':>12}{'max':>12}")
    for name in METRIC_NAMES:
        row = result.summary[name]
        print(f"  {name:<16}" + ''.join(f'{row[key]:>12.5g}' for key in ('mean', 'p50', 'p95', 'max')))
    print(f"worst run {worst}: rms_error {batch.metrics['rms_error'][worst]:.5g} rad")
    for name, item in result.worst_parameters().items():
        print(f"  {name:<10}{item['value']:>14.6g}   x{item['factor']:.4f}")
    return 0
