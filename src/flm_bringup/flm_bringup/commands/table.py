"""``flm table``: the paper's Table 3 (RMS tracking error of its four cases), ours beside the paper's.

``flm table --offline [--duration S] [--json | --markdown] [--out DIR]`` runs the four cases with the
offline simulator (no ROS). ``--fit-horizon`` instead searches the horizon that best fits the paper.

``flm table --extended [--duration S] [--json | --markdown] [--out DIR]`` runs issue 8's comparison
offline instead (:mod:`flm_bringup.extended`): the paper's C-SMC and I-SMC against the link-damping
D-CSMC and D-ISMC, each with the true state and with each observer, on the bench preset, and the goals
against what was reached; ``--out`` writes extended.md, extended.json and the figures of theta, alpha
and u of every run into DIR/figures.
``flm table --ros --out DIR [--duration S] [--params FILE]`` runs them through the ROS graph instead
(:func:`flm_bringup.orchestration.ros_table`): four MCAP bags, figures and ``report.md`` in DIR.

The source is a required choice of mutually exclusive flags so that other sources (``--ros``) and
table variants (``--extended``) slot in: each source is a function ``args -> Table3`` in
:data:`SOURCES`, and the rendering and ``--out`` files are shared. ``--extended`` has rows of
another shape (:class:`~flm_bringup.extended.ExtendedComparison`), so it has its own renderers.
"""

from __future__ import annotations

import json
from pathlib import Path

from flm_bringup.cli import FlmUsageError
from flm_bringup.table import (
    DEFAULT_HORIZON,
    Table3,
    fit_horizon,
    offline_table,
    render_fit_text,
    render_markdown,
    render_text,
)
from flm_plant.parameters import parse_value

HELP = "reproduce the paper's Table 3 (RMS tracking error of the four cases) beside the printed values"

#: Default horizon of ``--extended``: issue 8's goals are stated for the paper's 30 s.
EXTENDED_HORIZON = 30.0


def add_arguments(parser) -> None:
    """Add the ``flm table`` options."""
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument('--offline', action='store_true',
                        help='run the four cases with the offline simulator (no ROS)')
    source.add_argument('--ros', action='store_true',
                        help='run the four cases through the ROS graph (recorder, plant and controller '
                             'processes, lockstep), one MCAP bag each in --out, with figures and '
                             'report.md')
    source.add_argument('--extended', action='store_true',
                        help='issue 8 instead, offline: C-SMC, I-SMC, D-CSMC, D-ISMC, each with the true '
                             'state and each observer, bench preset; metrics and goals vs reached '
                             '(default --duration 30; --out writes figures, extended.md and .json)')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help='(with --ros) parameter YAML for every node, as flm run --params')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help=f'horizon per case (s), default {DEFAULT_HORIZON:g} (the fitted one); '
                             'with --fit-horizon the longest horizon searched (default 80); '
                             f'with --extended default {EXTENDED_HORIZON:g}')
    parser.add_argument('--set', dest='overrides', action='append', default=[], metavar='NAME=VALUE',
                        help='setting applied to all four cases (same names as flm sim --set)')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help='also write table3.md and table3.json into DIR (--extended: extended.md, '
                             'extended.json and figures/)')
    output = parser.add_mutually_exclusive_group()
    output.add_argument('--json', action='store_true', help='print one JSON object')
    output.add_argument('--markdown', action='store_true', help='print a markdown table')
    parser.add_argument('--fit-horizon', action='store_true',
                        help='(with --offline) search the horizon that best fits the paper and print '
                             'the fit instead of the table')


def _overrides(args) -> dict:
    """``--set NAME=VALUE`` items as validated settings (``disturbance.enabled`` is per case)."""
    from flm_bringup.simulation import all_specs

    specs = all_specs()
    settings: dict = {}
    for item in args.overrides:
        name, sep, text = item.partition('=')
        name = name.strip()
        if not sep:
            raise FlmUsageError(f'--set {item!r} must be NAME=VALUE')
        if name in ('duration', 'disturbance.enabled', 'preset'):
            raise FlmUsageError(f'--set {name}=... is fixed per case; use --duration for the horizon')
        settings[name] = parse_value(specs[name], text)
    return settings


def _offline(args) -> Table3:
    duration = DEFAULT_HORIZON if args.duration is None else args.duration
    return offline_table(duration, _overrides(args))


def _ros(args) -> Table3:
    """The four cases through the ROS graph: bags, figures and report.md in ``--out``."""
    import sys

    from flm_bringup.orchestration import ros_table

    if args.out is None:
        raise FlmUsageError('--ros needs --out DIR: the bags, figures and report.md go there')
    if args.overrides:
        raise FlmUsageError('--set is for the offline simulator; with --ros put the settings in a '
                            'parameter YAML and pass --params FILE')
    duration = DEFAULT_HORIZON if args.duration is None else args.duration
    command = f'flm table --ros --out {args.out} --duration {duration:g}'
    if args.params is not None:
        command += f' --params {args.params}'
    done = ros_table(args.out, duration, params_file=args.params, command=command)
    print(f"flm table: bags in {args.out}, figures in {args.out / 'figures'}, report {done.report}",
          file=sys.stderr)
    return done.table


#: Table sources: the flag's destination name -> function building the table from the arguments.
SOURCES = {'offline': _offline, 'ros': _ros}


def _write_out(directory: Path, table: Table3) -> None:
    if directory.exists() and not directory.is_dir():
        raise FlmUsageError(f'--out {str(directory)!r} exists and is not a directory')
    try:
        directory.mkdir(parents=True, exist_ok=True)
        (directory / 'table3.md').write_text(render_markdown(table) + '\n')
        (directory / 'table3.json').write_text(json.dumps(table.as_dict(), indent=2) + '\n')
    except OSError as error:
        raise FlmUsageError(f'--out {str(directory)!r}: {error.strerror or error}') from None


def _run_extended(args) -> int:
    import math
    import sys

    from flm_bringup.extended import (
        EXTENDED_CONDITIONS,
        FEEDBACKS,
        VARIANTS,
        extended_comparison,
        plot_extended,
        render_extended_markdown,
    )

    if args.params is not None:
        raise FlmUsageError('--params is for --ros; --extended runs offline (use --set NAME=VALUE)')
    duration = EXTENDED_HORIZON if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0.0):
        raise FlmUsageError(f'--duration must be a positive number of seconds, not {duration!r}')
    overrides = _overrides(args)
    per_row = {name for v in VARIANTS for name in v.settings} | {n for f in FEEDBACKS.values() for n in f}
    fixed = sorted(per_row & set(overrides))
    if fixed:
        raise FlmUsageError(f'--set {fixed[0]}=... is set per row of the extended table')
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise FlmUsageError(f'--out {str(args.out)!r} exists and is not a directory')
    print(f'flm table --extended: {len(VARIANTS) * len(FEEDBACKS)} offline runs of {duration:g} s',
          file=sys.stderr)
    comparison = extended_comparison(duration, conditions={**EXTENDED_CONDITIONS, **overrides},
                                     keep_results=args.out is not None)
    if args.out is not None:
        try:
            figures = plot_extended(comparison, args.out / 'figures')
            (args.out / 'extended.md').write_text(
                render_extended_markdown(comparison, figures, relative_to=args.out) + '\n')
            (args.out / 'extended.json').write_text(json.dumps(comparison.as_dict(), indent=2) + '\n')
        except OSError as error:
            raise FlmUsageError(f'--out {str(args.out)!r}: {error.strerror or error}') from None
    if args.json:
        print(json.dumps(comparison.as_dict()))
    elif args.markdown:
        print(render_extended_markdown(comparison))
    else:
        print('\n'.join(comparison.text_rows()))
    return 0


def _run_fit(args) -> int:
    if not args.offline:
        raise FlmUsageError('--fit-horizon needs --offline')
    fit = fit_horizon(80.0 if args.duration is None else args.duration, settings=_overrides(args))
    if args.json:
        print(json.dumps(fit.as_dict()))
    else:
        print(render_fit_text(fit))
    return 0


def run(args) -> int:
    """Run ``flm table``."""
    if args.fit_horizon:
        return _run_fit(args)
    if args.extended:
        return _run_extended(args)
    name = next(key for key in SOURCES if getattr(args, key, False))
    table = SOURCES[name](args)
    if args.out is not None:
        _write_out(args.out, table)
    if args.json:
        print(json.dumps(table.as_dict()))
    elif args.markdown:
        print(render_markdown(table))
    else:
        print(render_text(table))
    return 0
