"""Run the benchmark suite and write bench/results.md and bench/results.json.

    python bench/run.py                 # every figure, 5 repeats (what `make bench` runs)
    python bench/run.py --only batch_sweep --repeats 7
    python bench/run.py --quick         # shortened horizons, for checking the harness
    python bench/run.py --only per_sample_budget --merge   # replace one figure's rows only
    FLM_BENCH_DOMAIN_IDS=160-179 make bench   # lease the ROS domains from this range only

Each figure module (bench/figures/) measures ours and its baseline in the same run, interleaved,
and reports medians. BLAS is held to one thread (before numpy is imported) for ours and the
baselines alike: the matrices here are at most 14 x 14, and on a shared 2-core machine extra BLAS
threads only spin (a 14 x 14 matrix exponential took 35 ms with two threads under load, 0.14 ms
with one).
"""

from __future__ import annotations

import os

for _name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_name, '1')

import argparse  # noqa: E402
import importlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from datetime import UTC, datetime  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
for _package in ('flm_core', 'flm_ros_common', 'flm_plant', 'flm_controller', 'flm_tools', 'flm_bringup'):
    _src = str(ROOT / 'src' / _package)
    if _src not in sys.path:
        sys.path.append(_src)   # after the installed packages: a venv install wins

from bench.figures import FIGURES  # noqa: E402
from bench.harness import Context, Row, machine, merge_results, render, write_results  # noqa: E402


def _domain_ids(text: str) -> tuple[int, ...]:
    lo, sep, hi = text.partition('-')
    ids = tuple(range(int(lo), int(hi) + 1)) if sep else (int(lo),)
    if not ids or min(ids) < 0 or max(ids) > 232:
        raise argparse.ArgumentTypeError(f'domain ids {text!r} must be within 0-232')
    return ids


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--only', action='append', choices=FIGURES, help='run only this figure')
    parser.add_argument('--repeats', type=int, default=5, help='repeats per figure (>= 5 unless --quick)')
    parser.add_argument('--quick', action='store_true', help='short horizons and few repeats')
    parser.add_argument('--out', type=Path, default=ROOT / 'bench', help='where results.* go')
    parser.add_argument('--domain-ids', type=_domain_ids,
                        default=os.environ.get('FLM_BENCH_DOMAIN_IDS') or None, metavar='LO-HI',
                        help='ROS domains to lease from (default $FLM_BENCH_DOMAIN_IDS, else '
                             '110-232; shared lock files)')
    parser.add_argument('--list', action='store_true', help='list the figures and exit')
    parser.add_argument('--merge', action='store_true',
                        help='keep the other figures of results.json: replace only the rows of '
                             'the figures run (each figure keeps its own date and load)')
    parser.add_argument('--render', action='store_true',
                        help='only rewrite results.md from results.json (no measuring)')
    args = parser.parse_args(argv)
    if args.render:
        render(args.out)
        return 0
    if args.list:
        for name in FIGURES:
            module = importlib.import_module(f'bench.figures.{name}')
            print(f'{name:<22}{module.TITLE}')
        return 0
    if args.repeats < (2 if args.quick else 5):
        parser.error('--repeats must be at least 5 (the figures are medians of >= 5 repeats)')
    repeats = args.repeats if not args.quick or args.repeats != 5 else 3
    ctx = Context(repeats=repeats, quick=args.quick)
    if args.domain_ids:
        ctx.domain_ids = args.domain_ids
    rows: list[Row] = []
    measured: dict[str, list[Row]] = {}
    figures = []
    started = time.perf_counter()
    meta = {'date': datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC'), 'machine': machine(),
            'repeats': repeats, 'quick': args.quick}
    try:
        for name in args.only or FIGURES:
            module = importlib.import_module(f'bench.figures.{name}')
            print(f'== {name}: {module.TITLE}', flush=True)
            t0 = time.perf_counter()
            entry = {'name': name, 'title': module.TITLE, 'method': getattr(module, 'METHOD', '')}
            try:
                figure_rows = module.measure(ctx)
            except Exception as error:  # a broken figure must not lose the others
                traceback.print_exc()
                entry['error'] = f'{type(error).__name__}: {error}'
                figure_rows = [Row(module.TITLE, None, None, '', None, getattr(module, 'GOAL', ''),
                                   False, f'the figure failed: {entry["error"]}')]
            entry['seconds'] = time.perf_counter() - t0
            entry['date'] = datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')
            entry['quick'] = args.quick
            figures.append(entry)
            rows.extend(figure_rows)
            measured[name] = figure_rows
            for row in figure_rows:
                print('   ' + ' | '.join(row.cells()), flush=True)
    finally:
        ctx.close()
    meta['total_seconds'] = seconds = time.perf_counter() - started
    if args.merge:
        rows, figures, meta = merge_results(args.out, measured, figures)
    write_results(args.out, rows, figures, meta)
    print(f"wrote {args.out / 'results.md'} and results.json in {seconds:.0f} s")
    return 0


if __name__ == '__main__':
    sys.exit(main())
