"""``flm table``: the paper's Table 3 (RMS tracking error of its four cases), ours beside the paper's.

``flm table --offline [--duration S] [--json | --markdown] [--out DIR]`` runs the four cases with the
offline simulator (no ROS). ``--fit-horizon`` instead searches the horizon that best fits the paper.

``flm table --extended [--duration S] [--json | --markdown] [--out DIR]`` runs issue 8's comparison
offline instead (:mod:`flm_core.extended`): the paper's C-SMC and I-SMC against the link-damping
D-CSMC and D-ISMC, each with the true state and with each observer, on the bench preset, and the goals
against what was reached; ``--out`` writes extended.md, extended.json and the figures of theta, alpha
and u of every run into DIR/figures. ``--controllers`` and ``--feedbacks`` pick rows.
``flm table --ros --out DIR [--duration S] [--params FILE] [--no-compose]`` runs them through the ROS
graph instead (:func:`flm_bringup.tables.ros_table`): four MCAP bags, figures and ``report.md`` in
DIR, each case as the recorder and one ``composed_loop`` process (``--no-compose``: a process per
node, as ``flm run`` starts a rig).
``flm table --spillover [--ros] [--out DIR]`` runs issue 26's study instead (:mod:`flm_core.spillover`):
every law with the true state and the Kalman observer on the lumped link and on the beam, with a
verdict per run; ``--plants`` and ``--disturbance`` pick rows as ``--controllers`` and ``--feedbacks``
do; ``--ros`` runs them through the graph (:func:`flm_bringup.tables.ros_spillover_table`).
``flm table --extended --ros --out DIR`` runs the extended rows through the ROS graph
(:func:`flm_bringup.tables.ros_extended_table`): a bag per row, the table from the bags with
the offline numbers and their difference, figures, ``report.md``, extended.md and extended.json.

The source is a choice of mutually exclusive flags (``--offline``, ``--ros``) so that other sources
slot in: each source is a function ``args -> Table3`` in :data:`SOURCES`, and the rendering and
``--out`` files are shared. ``--extended`` is the other table, offline by default or ``--ros``; its
rows have another shape (:class:`~flm_core.extended.ExtendedComparison`), so it has its own
renderers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from flm_core.errors import FlmUsageError
from flm_core.parameters import parse_value
from flm_core.spillover import SPILLOVER_HORIZON
from flm_core.table3 import (
    DEFAULT_HORIZON,
    Table3,
    fit_horizon,
    offline_table,
    render_fit_text,
    render_markdown,
    render_text,
)

HELP = "reproduce the paper's Table 3 (RMS tracking error of the four cases) beside the printed values"

#: Default horizon of ``--extended``: issue 8's goals are stated for the paper's 30 s.
EXTENDED_HORIZON = 30.0


def add_arguments(parser) -> None:
    """Add the ``flm table`` options."""
    source = parser.add_mutually_exclusive_group()
    source.add_argument('--offline', action='store_true',
                        help='run the four cases with the offline simulator (no ROS)')
    source.add_argument('--ros', action='store_true',
                        help='run the four cases through the ROS graph (recorder, plant and controller '
                             'processes, lockstep), one MCAP bag each in --out, with figures and '
                             'report.md; with --extended, the extended rows')
    parser.add_argument('--extended', action='store_true',
                        help='issue 8 instead: C-SMC, I-SMC, D-CSMC, D-ISMC, each with the true state '
                             'and each observer, bench preset; metrics and goals vs reached (default '
                             '--duration 30). Offline, --out writes figures, extended.md and .json; '
                             '--extended --ros --out DIR runs every row as node processes (plant, '
                             'observer, controller, recorder in lockstep; 12 x 30 s: 20-40 min on 2 cores), '
                             'prints the table from the bags beside the offline one and writes bags, '
                             'figures and report.md too')
    parser.add_argument('--spillover', action='store_true',
                        help='issue 26 instead: every law with the true state and the Kalman observer on '
                             'the lumped link and on the beam (N = 1, 3, 5 modes, modal damping 0, '
                             '0.02, 0.05), without and with disturbance, bench preset: RMS error, tail '
                             'deflection, chattering, peak voltage and a verdict per run (default '
                             f'--duration {SPILLOVER_HORIZON:g}); --out writes figures, spillover.md and '
                             '.json; --spillover --ros --out DIR runs the rows as node processes')
    parser.add_argument('--controllers', type=_names, default=None, metavar='LIST',
                        help='(with --extended or --spillover) only these laws, comma-separated: '
                             'csmc,ismc,dcsmc,dismc (the extended goals need ismc)')
    parser.add_argument('--feedbacks', type=_names, default=None, metavar='LIST',
                        help='(with --extended or --spillover) only these feedbacks, comma-separated: '
                             'true_state,kalman,super_twisting (--spillover: true_state,kalman)')
    parser.add_argument('--plants', type=_plants, default=None, metavar='LIST',
                        help="(with --spillover) only these plants, comma-separated: 'lumped', "
                             "'beam N=3 z=0.02', ... (as the table labels them)")
    # No argparse `choices`: its refusal is a usage block, not the one line every flm error is.
    parser.add_argument('--disturbance', default='both', metavar='both|on|off',
                        help='(with --spillover) the runs without disturbance, with it, or both '
                             '(default)')
    parser.add_argument('--params', type=Path, default=None, metavar='FILE',
                        help='(with --ros, not --extended) parameter YAML for every node, as '
                             'flm run --params')
    parser.add_argument('--compose', action=argparse.BooleanOptionalAction, default=None,
                        help='(with --ros) run each rig\'s plant, observer and controller in one '
                             'composed_loop process beside the recorder\'s (the default: the same '
                             'bags in about half the time); --no-compose: a process per node')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help=f'horizon per case (s), default {DEFAULT_HORIZON:g} (the fitted one); '
                             'with --fit-horizon the longest horizon searched (default 80); '
                             f'with --extended default {EXTENDED_HORIZON:g}')
    parser.add_argument('--set', dest='overrides', action='append', default=[], metavar='NAME=VALUE',
                        help='setting applied to all four cases (same names as flm sim --set); with '
                             '--extended to every row, offline and --ros alike')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help='also write table3.md and table3.json into DIR (--extended: extended.md, '
                             'extended.json and figures/)')
    output = parser.add_mutually_exclusive_group()
    output.add_argument('--json', action='store_true', help='print one JSON object')
    output.add_argument('--markdown', action='store_true', help='print a markdown table')
    parser.add_argument('--fit-horizon', action='store_true',
                        help='(with --offline) search the horizon that best fits the paper and print '
                             'the fit instead of the table')
    # run() reports a missing source the way argparse reports the other option errors.
    parser.set_defaults(_table_parser=parser)


def _names(text: str) -> tuple[str, ...]:
    """``'a,b'`` -> ``('a', 'b')`` (blanks dropped)."""
    return tuple(name.strip() for name in text.split(',') if name.strip())


def _plants(text: str) -> tuple[str, ...]:
    """``'lumped,beam N=5 z=0'`` -> labels (a label holds blanks, so only commas split)."""
    return tuple(' '.join(name.split()) for name in text.split(',') if name.strip())


def _overrides(args) -> dict:
    """``--set NAME=VALUE`` items as validated settings (``disturbance.enabled`` is per case)."""
    from flm_core.simulation import all_specs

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


def _layout_option(args) -> str:
    """The report's command line's ``--no-compose``, when given (composing is the default)."""
    return '' if args.compose else ' --no-compose'


def _ros(args) -> Table3:
    """The four cases through the ROS graph: bags, figures and report.md in ``--out``."""
    import sys

    from flm_bringup.tables import ros_table

    if args.out is None:
        raise FlmUsageError('--ros needs --out DIR: the bags, figures and report.md go there')
    if args.overrides:
        raise FlmUsageError('--set is for the offline simulator; with --ros put the settings in a '
                            'parameter YAML and pass --params FILE')
    duration = DEFAULT_HORIZON if args.duration is None else args.duration
    command = f'flm table --ros --out {args.out} --duration {duration:g}'
    if args.params is not None:
        command += f' --params {args.params}'
    command += _layout_option(args)
    done = ros_table(args.out, duration, params_file=args.params, command=command,
                     compose=args.compose)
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

    from flm_core.extended import (
        EXTENDED_CONDITIONS,
        FEEDBACKS,
        VARIANTS,
        check_feedbacks,
        extended_comparison,
        render_extended_markdown,
        select_variants,
    )

    if args.params is not None:
        raise FlmUsageError('--params is for the paper\'s cases; every row of --extended sets its '
                            'own node parameters (change the conditions with --set NAME=VALUE)')
    duration = EXTENDED_HORIZON if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0.0):
        raise FlmUsageError(f'--duration must be a positive number of seconds, not {duration!r}')
    overrides = _overrides(args)
    per_row = {name for v in VARIANTS for name in v.settings} | {n for f in FEEDBACKS.values() for n in f}
    fixed = sorted(per_row & set(overrides))
    if fixed:
        raise FlmUsageError(f'--set {fixed[0]}=... is set per row of the extended table')
    variants = select_variants(args.controllers)
    feedbacks = tuple(FEEDBACKS) if args.feedbacks is None else check_feedbacks(args.feedbacks)
    if not variants or not feedbacks:
        raise FlmUsageError('--controllers and --feedbacks must each name at least one')
    if args.ros and args.out is None:
        raise FlmUsageError('--extended --ros needs --out DIR: the bags, figures and report.md go there')
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise FlmUsageError(f'--out {str(args.out)!r} exists and is not a directory')
    conditions = {**EXTENDED_CONDITIONS, **overrides}
    runs = len(variants) * len(feedbacks)
    if args.ros:
        from flm_bringup.tables import ros_extended_table

        command = f'flm table --extended --ros --out {args.out} --duration {duration:g}'
        command += ''.join(f' --set {item}' for item in args.overrides)
        if args.controllers is not None:
            command += f" --controllers {','.join(args.controllers)}"
        if args.feedbacks is not None:
            command += f" --feedbacks {','.join(args.feedbacks)}"
        print(f'flm table --extended --ros: {runs} runs of {duration:g} s through the ROS graph, '
              'then the same offline', file=sys.stderr)
        command += _layout_option(args)
        done = ros_extended_table(args.out, duration, variants=variants, feedbacks=feedbacks,
                                  conditions=conditions, command=command, compose=args.compose)
        comparison, figures = done.comparison, done.figures
        print(f"flm table: bags in {args.out}, figures in {args.out / 'figures'}, report "
              f'{done.report}', file=sys.stderr)
    else:
        print(f'flm table --extended: {runs} offline runs of {duration:g} s', file=sys.stderr)
        comparison = extended_comparison(duration, feedbacks, variants, conditions,
                                         keep_results=args.out is not None)
    if args.out is not None:
        try:
            if not args.ros:
                # matplotlib only for the figures: a refused option is said before it loads
                from flm_tools.plots import plot_extended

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


def _run_spillover(args) -> int:
    import math
    import sys

    from flm_core.errors import FlmParameterError
    from flm_core.spillover import (
        SPILLOVER_CONDITIONS,
        render_spillover_markdown,
        spillover_cases,
        spillover_study,
    )

    if args.extended:
        raise FlmUsageError('--spillover and --extended are two different tables: pick one')
    if args.params is not None:
        raise FlmUsageError('--params is for the paper\'s cases; every row of --spillover sets its '
                            'own node parameters (change the conditions with --set NAME=VALUE)')
    duration = SPILLOVER_HORIZON if args.duration is None else args.duration
    if not (math.isfinite(duration) and duration > 0.0):
        raise FlmUsageError(f'--duration must be a positive number of seconds, not {duration!r}')
    overrides = _overrides(args)
    fixed = sorted({'link_model', 'link_modes', 'modal_damping', 'feedback', 'observer.type'}
                   & set(overrides))
    if fixed:
        raise FlmUsageError(f'--set {fixed[0]}=... is set per row of the spillover table')
    choices = {'both': (False, True), 'on': (True,), 'off': (False,)}
    if args.disturbance not in choices:
        raise FlmUsageError(f'--disturbance {args.disturbance!r} is not one of both, on, off')
    disturbances = choices[args.disturbance]
    try:
        cases = spillover_cases(args.controllers, args.feedbacks, args.plants, disturbances)
    except FlmParameterError as error:
        raise FlmUsageError(str(error)) from None
    if args.ros and args.out is None:
        raise FlmUsageError('--spillover --ros needs --out DIR: the bags, figures and report.md go there')
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise FlmUsageError(f'--out {str(args.out)!r} exists and is not a directory')
    conditions = {**SPILLOVER_CONDITIONS, **overrides}
    if args.ros:
        from flm_bringup.tables import ros_spillover_table

        command = f'flm table --spillover --ros --out {args.out} --duration {duration:g}'
        command += ''.join(f' --set {item}' for item in args.overrides)
        for name in ('controllers', 'feedbacks', 'plants'):
            if getattr(args, name) is not None:
                command += f" --{name} '{','.join(getattr(args, name))}'"
        if args.disturbance != 'both':
            command += f' --disturbance {args.disturbance}'
        print(f'flm table --spillover --ros: {len(cases)} runs of {duration:g} s through the ROS '
              'graph, then the same offline', file=sys.stderr)
        command += _layout_option(args)
        done = ros_spillover_table(args.out, duration, cases=cases, conditions=conditions,
                                   command=command, compose=args.compose)
        study, figures = done.study, done.figures
        print(f"flm table: bags in {args.out}, figures in {args.out / 'figures'}, report "
              f'{done.report}', file=sys.stderr)
    else:
        print(f'flm table --spillover: {len(cases)} offline runs of {duration:g} s', file=sys.stderr)
        study = spillover_study(duration, cases, conditions)
    if args.out is not None:
        try:
            if not args.ros:
                from flm_tools.plots import plot_spillover

                figures = plot_spillover(study, args.out / 'figures')
            (args.out / 'spillover.md').write_text(
                render_spillover_markdown(study, figures, relative_to=args.out) + '\n')
            (args.out / 'spillover.json').write_text(json.dumps(study.as_dict(), indent=2) + '\n')
        except OSError as error:
            raise FlmUsageError(f'--out {str(args.out)!r}: {error.strerror or error}') from None
    if args.json:
        print(json.dumps(study.as_dict()))
    elif args.markdown:
        print(render_spillover_markdown(study))
    else:
        print('\n'.join(study.text_rows()))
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
    """Run ``flm table``.

    With ``--ros`` the whole command runs under
    :func:`~flm_bringup.processes.terminate_as_interrupt`, as ``flm run`` does: each case's
    :func:`~flm_bringup.runner.run_system` gives back the handler it found when it returns, and
    for a table started with ``&`` from a script that is SIGINT ignored, so a SIGINT between two
    cases, during a bag's analysis or while the report was written was lost and the table ran
    on to exit 0.
    """
    if args.ros:
        from flm_bringup.processes import terminate_as_interrupt

        with terminate_as_interrupt():
            return _run(args)
    return _run(args)


def _run(args) -> int:
    if not (args.offline or args.ros or args.extended or args.spillover):
        args._table_parser.error('one of the arguments --offline --ros --extended --spillover is required')
    if args.compose is not None and not args.ros:
        flag = '--compose' if args.compose else '--no-compose'
        raise FlmUsageError(f'{flag} says how --ros runs each rig; without --ros nothing runs as processes')
    args.compose = args.compose is not False
    if args.spillover:
        if args.fit_horizon:
            raise FlmUsageError('--fit-horizon is for the paper\'s Table 3, not --spillover')
        return _run_spillover(args)
    for name in ('plants',):
        if getattr(args, name) is not None:
            raise FlmUsageError(f'--{name} picks rows of --spillover')
    if args.disturbance != 'both':
        raise FlmUsageError('--disturbance picks rows of --spillover')
    if args.fit_horizon:
        if args.extended and args.offline:
            raise FlmUsageError('--fit-horizon is for the paper\'s Table 3, not --extended')
        return _run_fit(args)
    if args.extended:
        return _run_extended(args)
    for name in ('controllers', 'feedbacks'):
        if getattr(args, name) is not None:
            raise FlmUsageError(f'--{name} picks rows of --extended')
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
