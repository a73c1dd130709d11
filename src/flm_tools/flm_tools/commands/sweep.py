"""``flm sweep``: a robustness sweep over plants drawn within +/- u of nominal, simulated at once."""

from __future__ import annotations

import json
import math
import sys
import time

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


#: A stage's estimate is said once it has run this long (wall s), or done this fraction of its work.
_ESTIMATE_AFTER = (1.0, 0.05)


def _duration(seconds: float) -> str:
    if seconds < 90.0:
        return f'{seconds:.1f} s'
    if seconds < 5400.0:
        return f'{seconds / 60.0:.1f} min'
    return f'{seconds / 3600.0:.1f} h'


class _Progress:
    """The sweep's estimates (one line on stderr per stage) and, on a terminal, a tqdm bar.

    Both stages of the batch (:func:`flm_core.sweep.simulate_batch`) cost the same for each unit
    of work: each plant is built alike, and every run advances one sample per step. So a stage's
    first second (or first 5 %), scaled to all of it, is its estimate: measured on the batch
    itself, no separate calibration. stdout is left alone, so ``--json`` and the text table stay
    parseable.
    """

    _WHAT = {'plants': ('building {runs} plants', 'plants'),
             'samples': ('{runs} runs x {total} samples', 'samples')}

    def __init__(self, runs: int, stream=None) -> None:
        self.runs = runs
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self.bar = None
        self.stage = None
        self.started = 0.0
        self.said = False

    def __call__(self, stage: str, done: int, total: int) -> None:
        now = time.monotonic()
        what, unit = self._WHAT[stage]
        if stage != self.stage:  # done == 0: a stage starts
            self.close()
            self.stage, self.started, self.said = stage, now, False
            if self.tty:
                from tqdm import tqdm

                self.bar = tqdm(total=total, unit=unit, file=self.stream, dynamic_ncols=True,
                                desc=f'flm sweep: {stage}', leave=False)
            return
        elapsed = now - self.started
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
        if not self.said and done and (elapsed >= _ESTIMATE_AFTER[0] or done >= _ESTIMATE_AFTER[1] * total):
            self.said = True
            line = (f'flm sweep: {what.format(runs=self.runs, total=total)}, about '
                    f'{_duration(elapsed * total / done)} (measured: the first {done} {unit} in '
                    f'{elapsed:.2f} s)')
            if self.bar is not None:
                self.bar.write(line, file=self.stream)
            else:
                print(line, file=self.stream, flush=True)

    def close(self) -> None:
        """End the bar of the current stage (a terminal only)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def run(args) -> int:
    """Run ``flm sweep``."""
    _check(args)
    settings = settings_from_args(args)
    progress = _Progress(args.runs)
    try:
        result = sweep(args.controller, args.runs, args.uncertainty, args.seed, settings,
                       progress=progress)
    finally:
        progress.close()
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
