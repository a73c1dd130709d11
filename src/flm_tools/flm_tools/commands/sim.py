"""``flm sim``: one closed-loop run offline, metrics printed."""

from __future__ import annotations

import json

from flm_core.errors import FlmParameterError
from flm_core.laws import CONTROLLER_KINDS
from flm_core.metrics import METRIC_NAMES
from flm_core.parameters import parse_value
from flm_core.simulation import all_specs, simulate

HELP = 'simulate one closed-loop run offline (no ROS) and print its metrics'


#: ``--set`` help of ``flm sim`` (``flm sweep`` words it for its shared settings).
SET_HELP = 'any plant, controller or reference parameter, e.g. switching_gain=8.0'


def add_arguments(parser) -> None:
    """Add the ``flm sim`` options."""
    parser.add_argument('--controller', choices=CONTROLLER_KINDS, default='ismc',
                        help='law: the paper\'s csmc/ismc, or the link-damping dcsmc/dismc '
                             '(docs/damping.md; they need law=model)')
    add_settings_arguments(parser)


def add_settings_arguments(parser, set_help: str = SET_HELP) -> None:
    """Add the options :func:`settings_from_args` reads, then ``--json`` (``flm sim``, ``flm sweep``).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The subcommand's parser.
    set_help : str
        Help text of ``--set``.
    """
    parser.add_argument('--disturbance', action='store_true', help="add eq 27's disturbance")
    parser.add_argument('--duration', type=float, default=None, help='horizon (s), default 30')
    parser.add_argument('--rate', type=float, default=None, help='sample rate (Hz), default 1000')
    parser.add_argument('--law', choices=('model', 'paper'), default=None,
                        help='equivalent control: derived from the model (default) or as printed')
    parser.add_argument('--preset', choices=('paper', 'bench'), default='paper')
    parser.add_argument('--set', dest='overrides', action='append', default=[], metavar='NAME=VALUE',
                        help=set_help)
    parser.add_argument('--json', action='store_true', help='print one JSON object')


def settings_from_args(args) -> dict:
    """Turn the common options and ``--set NAME=VALUE`` items into validated settings.

    Raises
    ------
    FlmParameterError
        For an unknown name, a malformed item or an invalid value.
    """
    settings: dict = {'preset': args.preset}
    if getattr(args, 'disturbance', False):
        settings['disturbance.enabled'] = True
    for name in ('duration', 'rate', 'law'):
        value = getattr(args, name, None)
        if value is not None:
            settings[name] = value
    specs = all_specs(args.preset)
    for item in args.overrides:
        name, sep, text = item.partition('=')
        if not sep:
            raise FlmParameterError(f'--set {item!r} must be NAME=VALUE')
        name = name.strip()
        if name == 'preset':
            raise FlmParameterError("use --preset, not --set preset=...")
        settings[name] = parse_value(specs[name], text)
    specs.resolve(settings)
    return settings


#: Peak memory of ``simulate`` per sample (bytes): its result arrays plus the fast loop's Python
#: floats, measured with ``/usr/bin/time -f %M flm sim`` at 50 and 200 s (1 kHz) and 20 and 80 s
#: (10 kHz): 808 to 827 B per sample, with margin. The observer loop needs less (about 150 B).
BYTES_PER_SAMPLE = 900
#: What the process needs besides (numpy, scipy, the model): about 65 MB measured, with margin.
BASE_BYTES = 128 * 2**20


def available_memory() -> int | None:
    """Bytes the kernel says a new allocation can get (``MemAvailable``), None if unknown."""
    try:
        with open('/proc/meminfo', encoding='ascii') as meminfo:
            for line in meminfo:
                if line.startswith('MemAvailable:'):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_memory(settings, available: int | None = None) -> int:
    """Bytes one run of ``settings`` needs; refuse up front a run that cannot fit in memory.

    ``simulate`` keeps every sample (the metrics need the whole record), so the memory grows with
    ``duration * rate``: ``flm sim --duration 100000`` would need some 90 GB and die in numpy.

    Raises
    ------
    FlmParameterError
        If the run needs more than ``available`` bytes (default: MemAvailable), naming the
        memory needed and the longest duration that fits at this rate.
    """
    values = all_specs(settings.get('preset', 'paper')).resolve(dict(settings))
    rate, duration = values['rate'], values['duration']
    steps = int(round(duration * rate))
    needed = BASE_BYTES + steps * BYTES_PER_SAMPLE
    available = available_memory() if available is None else available
    if available is not None and needed > available:
        longest = max(0.0, (available - BASE_BYTES) / BYTES_PER_SAMPLE / rate)
        raise FlmParameterError(
            f'--duration {duration:g} s at {rate:g} Hz is {steps} samples and needs about '
            f'{needed / 1e9:.1f} GB of memory, {available / 1e9:.1f} GB are available: at most '
            f'{longest:.0f} s at this rate')
    return needed


def run(args) -> int:
    """Run ``flm sim``."""
    settings = settings_from_args(args)
    check_memory(settings)
    result = simulate(args.controller, settings)
    if args.json:
        print(json.dumps({'controller': args.controller,
                          'disturbance': result.settings['disturbance.enabled'],
                          'duration': result.settings['duration'],
                          'rate': result.settings['rate'],
                          'law': result.settings['law'],
                          'preset': result.settings['preset'],
                          **result.metrics}))
        return 0
    print(f"{args.controller}  disturbance={result.settings['disturbance.enabled']}  "
          f"law={result.settings['law']}  preset={result.settings['preset']}  "
          f"{result.settings['duration']:g} s at {result.settings['rate']:g} Hz")
    for name, meaning in METRIC_NAMES.items():
        print(f'  {name:<16}{result.metrics[name]:>12.6g}   {meaning}')
    return 0
