"""The benchmark's plumbing that the per-sample budget relies on: merging one figure's rows into
bench/results.json (``bench/run.py --merge``), pinning a figure's process to one core, and the
realtime figure's latency from the plant's own histogram."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root: bench.*

from bench.figures.closed_loop_realtime import _plant_latency  # noqa: E402
from bench.figures.make_run import floor_factor  # noqa: E402
from bench.harness import Row, merge_results, write_results  # noqa: E402
from bench.procs import Processes  # noqa: E402
from flm_core.rig_accounting import LatencyHistogram  # noqa: E402


def _figure(name: str, title: str) -> dict:
    return {'name': name, 'title': title, 'method': '', 'seconds': 1.0}


def _results(tmp_path: Path) -> Path:
    """A results.json of three figures; the second names one of its rows otherwise."""
    rows = [Row('Offline simulation, Table 3 (4 cases, 5 s)', 1.0, 2.0, 's', 2.0, '', True),
            Row('Closed loop, real time 1000 Hz: late', 3.0, 4.0, '%', 1.3, '', False),
            Row('Front point of the closed loop', 5.0, None, '', None, '', None),
            Row('Memory, peak RSS: plant_node', 6.0, 7.0, 'MB', 1.1, '', True)]
    figures = [_figure('offline_simulation', 'Offline simulation, Table 3 (4 cases)'),
               _figure('closed_loop_realtime', 'Closed loop, real time'),
               _figure('memory', 'Memory, peak RSS')]
    meta = {'date': 'then', 'machine': {'cpus': 2, 'load_average_at_start': [1.0, 1.0, 1.0]},
            'repeats': 5, 'quick': False, 'total_seconds': 10.0}
    write_results(tmp_path, rows, figures, meta)
    return tmp_path


def test_merge_replaces_only_the_measured_figure(tmp_path):
    out = _results(tmp_path)
    new = [Row('Closed loop, real time 1000 Hz, pinned: late', 9.0, 8.0, '%', 0.9, '', False)]
    rows, figures, meta = merge_results(out, {'closed_loop_realtime': new},
                                        [_figure('closed_loop_realtime', 'Closed loop, real time')])
    # The row named otherwise went with its figure; the others' rows and the meta stayed.
    assert [r.figure for r in rows] == ['Offline simulation, Table 3 (4 cases, 5 s)',
                                        'Closed loop, real time 1000 Hz, pinned: late',
                                        'Memory, peak RSS: plant_node']
    assert [f['name'] for f in figures] == ['offline_simulation', 'closed_loop_realtime', 'memory']
    assert meta['date'] == 'then'


def test_merge_puts_a_new_figure_where_the_registry_lists_it(tmp_path):
    out = _results(tmp_path)
    new = [Row('Per-sample budget, lockstep: sum', 2000.0, 800.0, 'us', 0.4, '', False)]
    rows, figures, _ = merge_results(out, {'per_sample_budget': new},
                                     [_figure('per_sample_budget', 'Per-sample budget')])
    # FIGURES lists per_sample_budget after closed_loop_realtime and before memory.
    assert [f['name'] for f in figures] == ['offline_simulation', 'closed_loop_realtime',
                                            'per_sample_budget', 'memory']
    assert [r.ours for r in rows] == [1.0, 3.0, 5.0, 2000.0, 6.0]
    write_results(out, rows, figures, json.loads((out / 'results.json').read_text())['meta'])
    assert 'Per-sample budget, lockstep: sum' in (out / 'results.md').read_text()


def test_merge_replaces_the_rows_of_a_figure_titled_with_a_colon(tmp_path):
    # make run's rows ('make run: C-SMC ...') start with the words before its title's colon only;
    # they were taken for the figure before them, and each --merge of make_run added four more.
    rows = [Row('Per-sample budget, lockstep: sum', 2000.0, 800.0, 'us', 0.4, '', False),
            Row('make run: C-SMC without disturbance (35 s, per case)', 1.4, 1.0, 'x', 1.4, '', False),
            Row('make run: I-SMC with disturbance (35 s, per case)', 1.1, 1.0, 'x', 1.1, '', False)]
    title = "make run: the four cases' speed against real time"
    figures = [_figure('per_sample_budget', 'Per-sample budget'), _figure('make_run', title)]
    meta = {'date': 'then', 'machine': {'cpus': 2, 'load_average_at_start': [1.0, 1.0, 1.0]},
            'repeats': 5, 'quick': False, 'total_seconds': 10.0}
    write_results(tmp_path, rows, figures, meta)
    new = [Row('make run: C-SMC without disturbance (35 s, per case)', 2.2, 1.0, 'x', 2.2, '', True)]
    merged, _, _ = merge_results(tmp_path, {'make_run': new}, [_figure('make_run', title)])
    assert [(r.figure, r.ours) for r in merged] == [
        ('Per-sample budget, lockstep: sum', 2000.0),
        ('make run: C-SMC without disturbance (35 s, per case)', 2.2)]


def test_make_runs_floor_is_the_case_with_its_loop_at_the_ping_pongs_rate():
    # 35 s of sim in 16.3 s of wall, 14.58 s of it the loop (2.4x): 1.72 s beside the loop.
    beside, floor = floor_factor(35.0, 16.3, 2.4, 2670.0)
    assert beside == pytest.approx(16.3 - 35.0 / 2.4)
    assert floor == pytest.approx(35.0 / (35000.0 / 2670.0 + beside))
    # a loop already at the ping-pong's rate is at its floor
    assert floor_factor(35.0, 16.3, 2.4, 2400.0)[1] == pytest.approx(35.0 / 16.3)


@pytest.mark.skipif(not hasattr(os, 'sched_getaffinity'), reason='Linux affinity calls')
def test_pinned_process_and_its_threads_run_on_one_core(tmp_path):
    script = ('import os, sys, threading\n'
              'threading.Thread(target=lambda: None).start()\n'
              'sys.stdout.write(" ".join(map(str, sorted(os.sched_getaffinity(0)))) + "\\n")\n'
              'sys.stdout.flush()\n'
              'sys.stdin.readline()\n')
    with Processes(dict(os.environ), tmp_path) as procs:
        proc = procs.start('pinned', [sys.executable, '-c', script], stdin=subprocess.PIPE, stdout_pipe=True,
                           cpus='0')
        assert proc.popen.stdout.readline().split() == ['0']
        # The pid is the command's own (taskset execs it), so the bench's /proc reads are its.
        assert os.sched_getaffinity(proc.pid) == {0}
        assert Path(f'/proc/{proc.pid}/cmdline').read_bytes().split(b'\0')[1] == b'-c'
        proc.popen.stdin.write('\n')
        proc.popen.stdin.flush()
        assert proc.wait(10.0)
    assert proc.returncode == 0


def test_the_plant_latency_of_a_window_is_the_growth_of_its_histogram():
    before, after = LatencyHistogram(), LatencyHistogram()
    for latency_us in [100] * 10:
        before.record(latency_us * 1000)
        after.record(latency_us * 1000)
    # the window: 980 answers in (250, 500] us, 15 in (750, 1000], 5 in (1000, 1500]
    for latency_us, n in ((400, 980), (900, 15), (1200, 5)):
        for _ in range(n):
            after.record(latency_us * 1000)
    window = _plant_latency(before.as_dict(), after.as_dict())
    assert window['n'] == 1000
    assert window['over_1ms'] == 0.005
    # the 99th percentile falls in (750, 1000]: 980 below it, 10 of its 15 answers needed
    assert window['p99_ms'] == pytest.approx(0.75 + 0.25 * 10 / 15)
    assert window['p50_ms'] == pytest.approx(0.25 + 0.25 * 500 / 980)
    assert math.isnan(_plant_latency(before.as_dict(), before.as_dict())['p99_ms'])
