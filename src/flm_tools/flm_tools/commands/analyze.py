"""``flm analyze BAG...``: the metrics of recorded runs, Table 3 when the bags hold the paper's cases."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from flm_core.errors import FlmUsageError
from flm_core.metrics import METRIC_NAMES

HELP = "analyse recorded MCAP bags: flm sim's metrics, counters, Table 3 and figures"


def add_arguments(parser) -> None:
    """Add the ``flm analyze`` options."""
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG',
                        help='MCAP bags of runs; a rosbag2-style folder, or the files X_0.mcap '
                             'X_1.mcap ... of a split recording (in any order: read in the order '
                             'they were recorded), is one run')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--plots', type=Path, default=None, metavar='DIR',
                        help='write PNG figures (tracking, error, voltage, deflection) to DIR')
    parser.add_argument('--t0', type=float, default=0.0, metavar='S',
                        help='compute the metrics over t >= S only (default 0: the whole run)')
    parser.add_argument('--run', type=int, default=None, metavar='K',
                        help='of a bag with plant resets, analyse run K (0 for the first; '
                             'default: the last)')


def _paper_table(records):
    """Table 3 of the runs if they hold each of the paper's four cases, else None."""
    from flm_core.simulation import PAPER_CASES

    chosen = {}
    for record in records:
        key = (record.controller, record.disturbance)
        chosen.setdefault(key, record)
    if not all((c, d) in chosen for c, d, _ in PAPER_CASES):
        return None
    try:
        from flm_core.table3 import Table3, TableRow
    except ImportError:
        return [(c, d, chosen[(c, d)].metrics['rms_error'], paper) for c, d, paper in PAPER_CASES]
    rows = tuple(TableRow(c, d, chosen[(c, d)].metrics['rms_error'], paper,
                          dict(chosen[(c, d)].metrics)) for c, d, paper in PAPER_CASES)
    first = chosen[PAPER_CASES[0][:2]]
    horizons = {round(r.settings.get('duration', 0.0), 9) for r in chosen.values()}
    common = {name: first.settings[name] for name in ('law', 'switching_gain', 'lambda',
                                                       'exponent', 'initial_state', 'preset',
                                                       'reference.type', 'mode')
              if name in first.settings}
    horizon = horizons.pop() if len(horizons) == 1 else float('nan')
    return Table3(rows, horizon, float(first.settings.get('rate', 0.0)), 'ros', common)


def _render_table(table) -> str:
    if isinstance(table, list):
        lines = ['Table 3, RMS of theta - y_d (rad), from bags',
                 f"{'controller':<14}{'disturbance':<13}{'ours':>10}{'paper':>10}"]
        for controller, disturbance, ours, paper in table:
            lines.append(f"{controller:<14}{'with' if disturbance else 'without':<13}"
                         f'{ours:>10.4f}{paper:>10.4f}')
        return '\n'.join(lines)
    from flm_core.table3 import render_text
    return render_text(table)


def _record_dict(record) -> dict:
    return {
        'bag': str(record.path),
        'controller': record.controller,
        'controller_node': record.controller_node,
        'disturbance': record.disturbance,
        'label': record.label,
        'samples': int(len(record.time)),
        'start': float(record.time[0]),
        'end': float(record.time[-1]),
        'duration': record.settings.get('duration'),
        'rate': record.settings.get('rate'),
        'law': record.settings.get('law'),
        'preset': record.settings.get('preset'),
        'mode': record.settings.get('mode'),
        't0': record.t0,
        **{name: record.metrics[name] for name in METRIC_NAMES},
        'counters': dict(record.counters),
        'missing_samples': record.missing_samples,
        'leading_missing_samples': record.leading_missing_samples,
        'incomplete_samples': record.incomplete_samples,
        'unanswered_samples': record.unanswered_samples,
        'duplicate_samples': record.duplicate_samples,
        'runs_in_bag': record.runs_in_bag,
        'run_index': record.run_index,
        'complete': record.complete,
        'warning': record.warning,
        'internals_source': record.internals_source,
        'applied_voltage_source': record.applied_source,
        'internals_replay': None if record.replay is None else record.replay.describe(),
        'parameter_changes': [
            {'log_time': c.log_time, 'stamp': c.stamp, 'node': c.node, 'name': c.name,
             'old': c.old, 'new': c.new} for c in record.parameter_changes],
    }


def _print_record(record, stream) -> None:
    settings = record.settings
    mode = settings.get('mode', '?')
    print(f"{record.path}: {record.label}  law={settings.get('law', '?')}  "
          f"preset={settings.get('preset', '?')}  mode={mode}  {len(record.time)} samples "
          f"{record.time[0]:g}..{record.time[-1]:g} s at {settings.get('rate', 0):g} Hz"
          + (f'  (metrics from t0 = {record.t0:g} s)' if record.t0 else ''), file=stream)
    for name, meaning in METRIC_NAMES.items():
        print(f'  {name:<20}{record.metrics[name]:>12.6g}   {meaning}', file=stream)
    from flm_tools.analysis import PLANT_COUNTERS
    shown = [k for k in PLANT_COUNTERS if k in record.counters]
    if shown:
        print('  ' + '  '.join(f'{k}={record.counters[k]}' for k in shown), file=stream)
    else:
        print('  (no plant diagnostics in the bag: watchdog and late-command counts unknown)',
              file=stream)
    from flm_tools.analysis import realtime_accounting
    timing = realtime_accounting(record.counters)
    if timing is not None:
        for line in timing.lines():
            print(f'  {line}', file=stream)
    lost = {k: v for k, v in record.counters.items() if k.startswith('recorder_')}
    gaps = record.missing_samples + record.incomplete_samples
    if gaps or any(lost.values()):
        unanswered = (f' ({record.unanswered_samples} states the controller did not answer)'
                      if record.unanswered_samples else '')
        print(f'  data: {record.missing_samples} samples missing, {record.incomplete_samples} '
              f'incomplete{unanswered}; recorder '
              + ', '.join(f'{k[9:]}={v}' for k, v in lost.items()), file=stream)
    if record.replay is not None and record.replay.exact:
        # (an inexact replay is said once, in the warning)
        print(f'  {record.replay.describe()} (the bag has no {record.controller_node}'
              ' reference or internals: publish_internals off)', file=stream)
    if record.runs_in_bag > 1:
        which = ('the last' if record.run_index == record.runs_in_bag - 1
                 else f'run {record.run_index}')
        print(f'  the bag holds {record.runs_in_bag} runs (plant resets): {which} is analysed '
              f'(--run K for another, 0 the first)', file=stream)
    for change in record.parameter_changes:
        print(f'  at {change.stamp * 1e-9:.3f} s {change.node}: {change.name} '
              f'{change.old!r} -> {change.new!r}', file=stream)


def run(args) -> int:
    """Run ``flm analyze``."""
    from flm_tools.analysis import analyze_bag
    from flm_tools.bag import split_groups

    if args.t0 < 0 or args.t0 != args.t0:
        raise FlmUsageError(f'--t0 {args.t0!r} must be a time >= 0 s')
    if args.run is not None and args.run < 0:
        raise FlmUsageError(f'--run {args.run} must be a run index >= 0 (0 for the first)')
    records = []
    for group in split_groups(args.bags):
        record = analyze_bag(group[0] if len(group) == 1 else group, t0=args.t0, run=args.run)
        if record.warning:
            print(f'flm analyze: warning: {record.warning}', file=sys.stderr)
        records.append(record)
    table = _paper_table(records)
    figures = {}
    if args.plots is not None:
        try:
            from flm_tools.plots import write_figures
        except ImportError as error:
            raise FlmUsageError(f'--plots needs matplotlib ({error})') from None
        try:
            figures = write_figures(records, args.plots)
        except OSError as error:
            raise FlmUsageError(f'--plots {args.plots}: {error.strerror or error}') from None
    if args.json:
        if table is None:
            table_json = None
        elif isinstance(table, list):
            table_json = [{'controller': c, 'disturbance': d, 'rms_error': o, 'paper_rms': p}
                          for c, d, o, p in table]
        else:
            table_json = table.as_dict()
        print(json.dumps({'runs': [_record_dict(r) for r in records], 'table3': table_json,
                          'figures': {k: str(v) for k, v in figures.items()}}))
        return 0
    for record in records:
        _print_record(record, sys.stdout)
    if table is not None:
        print()
        print(_render_table(table))
    if figures:
        print(f'\n{len(figures)} figures written to {args.plots}')
    return 0
