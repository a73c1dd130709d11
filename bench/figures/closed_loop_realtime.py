"""Figure 4: plant_node (realtime) + ismc_node for 60 s: 1 kHz idle, recorded, with two CPU hogs and
recorded with the whole rig pinned to one core; 500 Hz with two CPU hogs."""

from __future__ import annotations

import json
import math
import os
import sys
import time

import numpy as np

from bench.harness import Row, StealMeter, load_average
from bench.procs import Processes, cpu_seconds, python_module
from bench.rosmon import Monitor, counter_delta
from flm_core.rig_accounting import LATENCY_EDGES_US, LATENCY_KEYS
from flm_ros_common.interface import TOPIC_SPECS
from flm_ros_common.scheduling import RIG_REALTIME_PRIORITY

NAME = 'closed_loop_realtime'
TITLE = 'Closed loop, real time'
#: (rate Hz, condition) measured, in this order. ``pinned`` is ``recorded`` with every process
#: of the rig and of its baseline on one core (``taskset -c 0``): a machine half as fast.
CONDITIONS = ((1000.0, 'idle'), (1000.0, 'recorded'), (1000.0, 'loaded'), (500.0, 'loaded'),
              (1000.0, 'pinned'))
#: The core list of the pinned condition.
PINNED_CPUS = '0'
#: Issue 24's goals for the recorded (``flm run``) conditions: late + missing share, overrun share.
GOALS_ISSUE_24 = {'recorded': (0.01, 0.001), 'pinned': (0.02, None), 'loaded': (0.05, None)}
#: What the recorder must read before a recorded window, and the readers the loop has of each
#: without it: the plant's tap, since a recorded rig's recorder reads none of the per-sample
#: topics (flm_ros_common.sample_tap; the bench's probe reads _PROBED).
_RECORDED = {'/' + TOPIC_SPECS['sample_tap'].name: 0}
#: What rig_plan gives a recorded rig's plant and recorder.
SAMPLE_TAP = ('-p', 'sample_tap:=true')
_PROBED = ('/flm/joint_states', '/flm/voltage_command')
#: What rig_plan gives a realtime rig's loop nodes (flm_ros_common.scheduling).
REALTIME_PRIORITY = ('-p', f'realtime_priority:={RIG_REALTIME_PRIORITY}')
GOAL_LATE = '< 1 % late (idle)'
GOAL_LATENCY = 'p99 < 1 ms (idle), at the plant'
METHOD = ('`plant_node` (`mode:=realtime`, 1 kHz wall-clock timer, `diagnostics_period` 0.5 s) and '
          '`ismc_node` as shipped and as `flm run --mode realtime` starts them (`realtime_priority` '
          '50: every thread of both under SCHED_FIFO; the recorder, the hogs and the baseline on '
          'the time-sharing policy), for 60 s (8 s under --quick) after a 1 s warm-up, first on the '
          'idle machine (other users of the machine aside), then on the idle machine with the '
          "recorder `flm run` starts (`flm_tools.recorder`, as shipped, `sample_tap` on: it writes "
          "every per-sample message into a bag from the plant's batches on flm/_sample_tap and "
          'reads none of the per-sample topics; the plant batches in every condition; the window '
          'starts once the recorder reads the tap and 2 s have passed), '
          'then with two busy-loop Python '
          'processes (one per core, bounded, killed after), and at 500 Hz with the same two '
          'hogs; last, pinned: a new controller, plant and recorder, and the baseline\'s pacer '
          'and echo, all started under `taskset -c 0` (every thread of each, the middleware\'s '
          'included, on one core; the probe in the bench process is not pinned), recorded as '
          'above: the rig on a machine half as fast. Each window also counts the CPU seconds of '
          'the rig\'s processes (`/proc/<pid>/stat`) per sample stepped. Late and missing '
          'commands are the '
          "growth of the plant's own `/diagnostics` counters over the window (late: the command "
          'held at a tick answers the previous sample; missing: none answers either), as a share '
          'of the samples stepped; the achieved rate is samples stepped per wall second; the '
          "plant's overruns (ticks it could not make itself) and its sim-minus-wall drift are the "
          'growth of its own counters too. Latency, the goal\'s figure: the growth of the '
          "plant's own state->command histogram on /diagnostics over the window (from just before "
          "the state's publish to the command's reception timestamp in the plant's middleware, "
          'where the command is applied; p99 < 1 ms is under 1 % of the answers over 1 ms, which '
          'the histogram counts exactly). Beside it, as before 2026-12-24, '
          'a probe in the bench process subscribes to `flm/joint_states` and `flm/voltage_command` '
          '(raw, drained every 20 ms) and, per stamp, takes the middleware\'s source timestamp of '
          'the state (the plant sent it) and its reception timestamp of the command (delivered '
          'here; the plant receives it the same way): state published -> command delivered, on '
          'the system clock; its reception is its own time-sharing thread\'s, so its tail is longer '
          '(2026-12-24, same windows: p99 0.90-1.37 ms against the plant\'s 0.70-0.85 ms), and its '
          'two subscriptions add a reader to each of the loop\'s publishes. Baseline in the same '
          'run: the plain real-time loop a user would '
          'write (`bench/baselines/rclpy_pingpong.py pacer`: a 1 kHz steady-clock timer '
          'publishing a state-shaped ping, the echo process answering each), 10 s per condition '
          '(4 s under --quick), counted and probed the same way. One run per condition (a 60 s '
          'run is itself 60 000 samples): the latency percentiles are over its samples, not '
          'medians of repeats.')

_BUSY = ('import time\n'
         'end = time.monotonic() + {seconds}\n'
         'while time.monotonic() < end:\n'
         '    pass\n')


def _percentiles(latencies: np.ndarray) -> dict:
    """p50, p99, max (ms) of latencies in stamp order, and the medians of their first and last
    tenths (a latency that grows across the window is a queue building up)."""
    if latencies.size == 0:
        return {'p50_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan, 'n': 0,
                'over_1ms': math.nan, 'first_tenth_p50_ms': math.nan,
                'last_tenth_p50_ms': math.nan}
    p50, p99 = np.percentile(latencies, [50, 99])
    tenth = max(1, latencies.size // 10)
    return {'p50_ms': 1e3 * p50, 'p99_ms': 1e3 * p99, 'max_ms': 1e3 * float(latencies.max()),
            'over_1ms': float(np.mean(latencies > 1e-3)), 'n': int(latencies.size),
            'first_tenth_p50_ms': 1e3 * float(np.median(latencies[:tenth])),
            'last_tenth_p50_ms': 1e3 * float(np.median(latencies[-tenth:]))}


def _plant_latency(before: dict, after: dict) -> dict:
    """The plant's own state->command latencies over a window: the growth of its histogram
    (``latency_le_<N>us`` on /diagnostics: from just before the state's publish to the command's
    reception by the plant's middleware). p50 and p99 are interpolated within their bin (the bin
    over the last edge is open: a percentile there is given as that edge); ``over_1ms`` is exact.
    """
    counts = np.array([counter_delta(before, after, key) for key in LATENCY_KEYS], dtype=float)
    n = counts.sum()
    if n <= 0:
        return {'p50_ms': math.nan, 'p99_ms': math.nan, 'over_1ms': math.nan, 'n': 0}
    lower = np.array((0,) + LATENCY_EDGES_US, dtype=float)
    upper = np.array(LATENCY_EDGES_US + (LATENCY_EDGES_US[-1],), dtype=float)
    cumulative = np.cumsum(counts) / n

    def percentile(q: float) -> float:
        i = int(np.searchsorted(cumulative, q))
        below = cumulative[i - 1] if i else 0.0
        share = (q - below) / (cumulative[i] - below) if cumulative[i] > below else 1.0
        return 1e-3 * (lower[i] + share * (upper[i] - lower[i]))

    over = counts[LATENCY_EDGES_US.index(1000) + 1:].sum() / n
    return {'p50_ms': percentile(0.5), 'p99_ms': percentile(0.99), 'over_1ms': float(over),
            'n': int(n)}


def _recorder_reads_all(monitor: Monitor) -> bool:
    probe = monitor.probe is not None
    return all(monitor.node.count_subscribers(topic) > readers + (probe and topic in _PROBED)
               for topic, readers in _RECORDED.items())


def _ours(monitor: Monitor, seconds: float, rate: float, rig=()) -> dict:
    """One window of the running loop: resume, settle 1 s, count over ``seconds``, pause.

    ``rig`` (the :class:`bench.procs.Managed` of the loop's processes) adds each one's CPU
    microseconds per sample stepped, ``cpu_us_per_sample`` by process name. A monitor without a
    probe gives no latencies (NaN).
    """
    if monitor.probe is not None:
        monitor.probe.clear()
    start_sim = monitor.sim_time()
    monitor.set_paused(False)
    monitor.wait_sim_time(start_sim + 1e-3, 30.0)
    monitor.spin_for(1.0)
    w0, ns0, r0 = monitor.latest()
    cpu0 = time.process_time()
    rig0 = {p.name: cpu_seconds(p.pid) for p in rig}
    monitor.spin_for(seconds)
    probe_cpu = time.process_time() - cpu0
    w1, ns1, r1 = monitor.latest()
    rig1 = {p.name: cpu_seconds(p.pid) for p in rig}
    monitor.set_paused(True)
    monitor.spin_for(0.2)
    steps = round((float(r1['sim_time']) - float(r0['sim_time'])) * rate)
    late = counter_delta(r0, r1, 'late_commands')
    missing = counter_delta(r0, r1, 'missing_commands')
    if monitor.probe is not None:
        received, published, unanswered = monitor.probe.latencies(sent_ns=(ns0, ns1))
    else:
        received, published, unanswered = np.array([]), np.array([]), 0
    cpu = {name: 1e6 * (rig1[name] - rig0[name]) / steps for name in rig0
           if steps and rig0[name] is not None and rig1[name] is not None}
    return {'seconds': w1 - w0, 'samples': steps, 'rate_hz': steps / (w1 - w0),
            'cpu_us_per_sample': cpu,
            'late': late, 'missing': missing,
            'late_fraction': (late + missing) / steps if steps else math.nan,
            'watchdog_trips': counter_delta(r0, r1, 'watchdog_trips'),
            'on_time': counter_delta(r0, r1, 'on_time_commands'),
            'held': counter_delta(r0, r1, 'watchdog_samples'),
            'overruns': counter_delta(r0, r1, 'overruns'),
            'drift_ms': 1e3 * (float(r1.get('drift', 'nan')) - float(r0.get('drift', 'nan'))),
            'latency': _percentiles(received), 'latency_to_publish': _percentiles(published),
            'plant_latency': _plant_latency(r0, r1),
            'probe_unanswered': unanswered, 'probe_cpu_share': probe_cpu / (w1 - w0)}


def _baseline(procs, env, seconds: float, label: str, rate: float, cpus: str | None = None) -> dict:
    monitor = Monitor(env, probe=('/bench/ping', '/bench/pong'), name=f'bench_pacer_probe_{label}')
    try:
        pacer = procs.start(f'pacer_{label}', python_module(
            'bench.baselines.rclpy_pingpong', 'pacer', '--rate', f'{rate:g}', '--seconds', f'{seconds:g}',
            '--warmup', '1', '--subscribers', '2'), stdout_pipe=True, cpus=cpus)
        monitor.spin_until(lambda: not pacer.running() or monitor.probe_matched(), 30.0,
                           'the pacer did not appear')
        monitor.spin_until(lambda: not pacer.running(), seconds + 40.0, 'the pacer did not finish')
        line = pacer.popen.stdout.readline()
        pacer.stop()
        result = json.loads(line) if line else {'error': f'pacer: {pacer.output()}'}
        if 'error' in result:
            raise RuntimeError(result['error'])
        period = round(1e9 / rate)
        received, published, unanswered = monitor.probe.latencies(
            stamps_ns=(result['first_stamp_ns'], result['last_stamp_ns'] - period))
    finally:
        monitor.close()
    ticks = result['ticks']
    return {'seconds': result['wall'], 'samples': ticks, 'rate_hz': ticks / result['wall'],
            'late': result['late'], 'missing': result['missing'],
            'late_fraction': (result['late'] + result['missing']) / ticks if ticks else math.nan,
            'latency': _percentiles(received), 'latency_to_publish': _percentiles(published),
            'probe_unanswered': unanswered}


def _line(name: str, r: dict) -> str:
    lat = r['latency']
    plant = r.get('plant_latency')
    extra = (f", overruns {r['overruns']}, drift {r['drift_ms']:+.1f} ms" if 'overruns' in r
             else '')
    cpu = r.get('cpu_us_per_sample')
    if cpu:
        extra += ', CPU per sample ' + ', '.join(f'{k} {v:.0f} us' for k, v in cpu.items())
    extra += f", steal {100 * r['steal']:.1f} %"
    return (f"   {name}: {r['rate_hz']:.1f} Hz, late {r['late']}, missing {r['missing']} of "
            f"{r['samples']} ({100 * r['late_fraction']:.2f} %), latency p50 {lat['p50_ms']:.3f} "
            f"p99 {lat['p99_ms']:.3f} max {lat['max_ms']:.1f} ms" + extra
            + (f"; the plant's own p50 {plant['p50_ms']:.3f} p99 {plant['p99_ms']:.3f} ms, "
               f"{100 * plant['over_1ms']:.2f} % over 1 ms" if plant else ''))


def _rig_group(ctx, env, conditions, results: dict, loads: dict, seconds: float,
               base_seconds: float, cpus: str | None = None) -> None:
    """Measure ``conditions`` ((rate, condition) pairs) on one controller and echo, a plant per
    rate; every process of the group, and the baseline's pacer, on ``cpus`` if given."""
    log_dir = ctx.scratch / ('closed_loop_realtime' + ('_pinned' if cpus else ''))
    with Processes(env, log_dir) as procs:
        # As flm run starts a realtime rig: plant and controller under SCHED_FIFO (rig_plan).
        controller = procs.start('ismc_node', python_module(
            'flm_controller.ismc_node', '--ros-args', *REALTIME_PRIORITY), cpus=cpus)
        procs.start('echo', python_module('bench.baselines.rclpy_pingpong', 'echo'), cpus=cpus)
        for rate in dict.fromkeys(r for r, _ in conditions):
            plant = procs.start(f'plant_node_{rate:g}', python_module(
                'flm_plant.plant_node', '--ros-args', *SAMPLE_TAP, '-p', 'mode:=realtime',
                '-p', f'rate:={rate:g}', '-p', 'start_paused:=true', '-p', 'diagnostics_period:=0.5',
                *REALTIME_PRIORITY),
                cpus=cpus)
            monitor = Monitor(env, probe=_PROBED, name=f'bench_monitor_{rate:g}')
            try:
                monitor.wait_loop_ready(60.0)
                monitor.spin_until(monitor.probe_matched, 30.0, 'the probe did not match the loop')
                for condition in [c for r, c in conditions if r == rate]:
                    key = (rate, condition)
                    busy, recorder = [], None
                    if condition in ('recorded', 'pinned'):
                        recorder = procs.start(f'recorder_{rate:g}', python_module(
                            'flm_tools.recorder', '--ros-args', *SAMPLE_TAP, '-p',
                            f"bag:={ctx.scratch / f'closed_loop_realtime_{condition}_{rate:g}.mcap'}"),
                            cpus=cpus)
                        monitor.spin_until(lambda m=monitor: _recorder_reads_all(m), 60.0,
                                           "the recorder did not read the plant's tap")
                        monitor.spin_for(2.0)
                    if condition == 'loaded':
                        bound = seconds + base_seconds + 60.0
                        busy = [procs.start(f'busy_{rate:g}_{i}', [sys.executable, '-c',
                                                                   _BUSY.format(seconds=bound)])
                                for i in range(2)]
                        monitor.spin_for(0.5)
                    rig = [plant, controller] + ([recorder] if recorder is not None else [])
                    if cpus is not None:
                        _check_pinned(rig, cpus)
                    loads[key] = [load_average()]
                    steal = StealMeter()
                    results[(key, 'ours')] = ours = _ours(monitor, seconds, rate, rig=rig)
                    ours['steal'] = steal.share()
                    print(_line(f'{rate:g} Hz {condition}, plant_node + ismc_node', ours), flush=True)
                    steal = StealMeter()
                    results[(key, 'baseline')] = base = _baseline(
                        procs, env, base_seconds, f'{condition}_{rate:g}', rate, cpus=cpus)
                    base['steal'] = steal.share()
                    print(_line(f'{rate:g} Hz {condition}, bare rclpy pacer + echo', base),
                          flush=True)
                    loads[key].append(load_average())
                    for proc in busy:
                        proc.stop()
                    if recorder is not None:
                        recorder.stop()
            finally:
                monitor.close()
            plant.stop()


def _check_pinned(rig, cpus: str) -> None:
    """Every thread of every process of ``rig`` runs on ``cpus`` only (a single core number)."""
    allowed = {int(cpus)}
    for proc in rig:
        for task in os.listdir(f'/proc/{proc.pid}/task'):
            if os.sched_getaffinity(int(task)) != allowed:
                raise RuntimeError(f'{proc.name}: thread {task} is not pinned to core {cpus}')


def measure(ctx) -> list[Row]:
    seconds = 8.0 if ctx.quick else 60.0
    base_seconds = 4.0 if ctx.quick else 10.0
    env = ctx.ros_env()
    results = {}
    loads = {}
    free = [c for c in CONDITIONS if c[1] != 'pinned']
    _rig_group(ctx, env, free, results, loads, seconds, base_seconds)
    _rig_group(ctx, env, [c for c in CONDITIONS if c not in free], results, loads, seconds,
               base_seconds, cpus=PINNED_CPUS)
    rows = []
    idle_p99 = results[((1000.0, 'idle'), 'ours')]['plant_latency']['p99_ms']
    for rate, condition in CONDITIONS:
        key = (rate, condition)
        ours, base = results[(key, 'ours')], results[(key, 'baseline')]
        details = {'ours': ours, 'baseline': base, 'window_s': seconds,
                   'baseline_window_s': base_seconds, 'load_average': loads[key], 'rate': rate,
                   'domain_id': env['ROS_DOMAIN_ID']}
        idle = condition == 'idle'
        label = f'{TITLE} {rate:g} Hz, {condition} ({seconds:g} s)'
        goal_late, met_late = GOAL_LATE, ours['late_fraction'] < 0.01
        if rate == 500.0:
            goal_late = '< 1 % late (two hogs)'
        elif not idle:
            share, overruns = GOALS_ISSUE_24[condition]
            goal_late = f'< {100 * share:g} % late + missing'
            met_late = ours['late_fraction'] < share
            if overruns is not None:
                goal_late += f', overruns < {100 * overruns:g} %'
                met_late = met_late and ours['overruns'] < overruns * ours['samples']
        strict = idle or condition == 'recorded'  # issue 24: p99 < 1 ms with the recorder too
        plant = ours['plant_latency']
        goal_latency = GOAL_LATENCY.replace('idle', condition) if strict else 'p99 within 3x idle'
        # p99 < 1 ms <=> under 1 % of the answers over 1 ms, which the histogram counts exactly.
        met_latency = (plant['over_1ms'] < 0.01 if strict
                       else plant['p99_ms'] <= 3.0 * idle_p99)
        details['cpu_us_per_sample'] = ours.get('cpu_us_per_sample', {})
        lat, blat = ours['latency'], base['latency']
        late_ratio = (base['late_fraction'] / ours['late_fraction']
                      if ours['late_fraction'] > 0 else None)
        bound_late = (f"{ours['rate_hz']:.1f} Hz achieved ({ours['samples']} samples in "
                      f"{ours['seconds']:.1f} s); {ours['late']} late and {ours['missing']} "
                      f"missing commands ({100 * ours['late_fraction']:.2f} %), "
                      f"{ours['watchdog_trips']} watchdog trips, {ours['on_time']} on time, "
                      f"{ours['held']} held by the watchdog; the plant's own overruns "
                      f"{ours['overruns']} (ticks it could not make), sim - wall drift "
                      f"{ours['drift_ms']:+.1f} ms over the window; the bare timer loop: "
                      f"{base['rate_hz']:.1f} Hz, {base['late']} late, {base['missing']} missing "
                      f"({100 * base['late_fraction']:.2f} %). " + _steal_note(ours, base)
                      + _cpu_note(ours) + _late_note(ours, condition, loads[key])
                      + (_recorded_note(ours, results[((rate, 'idle'), 'ours')])
                         if condition in ('recorded', 'pinned') else ''))
        bound_latency = (f"State published -> command delivered: p50 {lat['p50_ms']:.3f} ms, "
                         f"p99 {lat['p99_ms']:.3f} ms, max {lat['max_ms']:.1f} ms over "
                         f"{lat['n']} samples ({100 * lat.get('over_1ms', math.nan):.2f} % over "
                         f"1 ms; {ours['probe_unanswered']} states without a command seen; the "
                         f"probe took {100 * ours['probe_cpu_share']:.0f} % of a core); the "
                         f"bare pacer/echo: p50 {blat['p50_ms']:.3f}, p99 {blat['p99_ms']:.3f}, "
                         f"max {blat['max_ms']:.1f} ms. "
                         + _latency_note(ours, base, condition))
        rows.append(Row(f'{label}: late + missing commands', 100 * ours['late_fraction'],
                        100 * base['late_fraction'], '%', late_ratio,
                        goal_late, met_late, bound_late, details))
        bound_plant = (f"The plant's own histogram over the window (`latency_le_<N>us` on its "
                       "/diagnostics, bins at 250, 500, 750, 1000, 1500 us ...; percentiles "
                       f"interpolated within their bin): p50 {plant['p50_ms']:.3f} ms, p99 "
                       f"{plant['p99_ms']:.3f} ms, {100 * plant['over_1ms']:.2f} % of "
                       f"{plant['n']} answers over 1 ms. It times each answer from just before "
                       "the state's publish to the command's reception timestamp in the plant's "
                       "middleware (its threads under SCHED_FIFO), where the command is applied; "
                       f"the bench probe's figure for the same window, p99 {lat['p99_ms']:.3f} ms, "
                       "adds the probe's own reception in its time-sharing process. The baseline "
                       "is the bare pacer/echo measured by the probe.")
        rows.append(Row(f'{label}: state->command latency p99 (at the plant)', plant['p99_ms'],
                        blat['p99_ms'], 'ms',
                        blat['p99_ms'] / plant['p99_ms'] if plant['p99_ms'] > 0 else None,
                        goal_latency, met_latency, bound_plant, {}))
        rows.append(Row(f'{label}: state->command latency p99 (bench probe)', lat['p99_ms'],
                        blat['p99_ms'], 'ms', blat['p99_ms'] / lat['p99_ms'] if lat['p99_ms'] > 0 else None,
                        'report', None, bound_latency, {}))
    return rows


def _steal_note(ours: dict, base: dict) -> str:
    return (f"The hypervisor stole {100 * ours['steal']:.1f} % of the machine's CPU time over the "
            f"window ({100 * base['steal']:.1f} % over the bare loop's; harness.StealMeter): a "
            'stolen burst stops every process at once, the rig and the bare loop alike. ')


def _cpu_note(ours: dict) -> str:
    cpu = ours.get('cpu_us_per_sample') or {}
    if not cpu:
        return ''
    return ('CPU per sample over the window: ' + ', '.join(f'{k} {v:.0f} us' for k, v in cpu.items())
            + f" (sum {sum(cpu.values()):.0f} us of CPU in a {1e6 / ours['rate_hz']:.0f} us sample "
            'period, on two cores shared with the bench and other users). ')


def _late_note(ours: dict, condition: str, loads: list) -> str:
    load = f'Load average {loads[0]:.1f} at the start of the condition, {loads[-1]:.1f} at its end.'
    if condition == 'pinned':
        return ('Every process of the rig (plant, controller, recorder) and of the bare loop '
                '(pacer, echo) pinned to core 0 with `taskset`, their middleware threads '
                'included: the recorded rig on half the machine, which stands in for a machine '
                'half as fast (the bench\'s probe and other users keep the other core). ' + load)
    if condition == 'recorded':
        return ('With the recorder as in `flm run`: a third Python process on the two cores, '
                "woken by each of the plant's batches (one per 20 samples, "
                'flm_ros_common.sample_tap); no per-sample publish of the loop goes to it. ' + load)
    if condition == 'loaded':
        return ('With both cores busy: two processes that never sleep on the time-sharing policy, '
                'which the loop\'s SCHED_FIFO threads (plant, controller and their middleware '
                'threads) preempt; the bare pacer/echo, on the time-sharing policy, waits behind '
                'them. A command arriving after the next tick is late, one after two ticks '
                'missing. ' + load)
    return ('A command counts late when the plant has not taken it by its next 1 ms tick. Each '
            'tick the plant steps and publishes 2 messages (and /clock every 10th tick and its '
            '1 s report, in the slack half a period after the tick) and the controller takes '
            'the state and publishes 1 (figure 3 and per_sample_budget give the CPU per sample of each '
            'process); both run every thread under SCHED_FIFO (`realtime_priority` 50, as `flm '
            'run --mode realtime` starts them) and serve their services and timers where they '
            'hold up no answer (the controller right after answering, the plant half a period '
            'after its tick). The late ones are the tail of the middleware\'s wake-ups and of '
            'the kernel\'s work on two cores shared with the bench, its probe and other users. '
            'The bare executor pacer/echo, on the time-sharing policy, loses more. ' + load)


def _recorded_note(ours: dict, idle: dict) -> str:
    ratio = ours['late_fraction'] / idle['late_fraction'] if idle['late_fraction'] > 0 else math.nan
    return (f" Against this run's idle window without the recorder: {100 * idle['late_fraction']:.2f} % "
            f"late + missing, {idle['overruns']} overruns, drift {idle['drift_ms']:+.1f} ms "
            f"({ratio:.1f}x the late + missing with it). The bare loop of this condition runs while the "
            'recorder has nothing to read (the plant paused): it is the machine at that moment, '
            "not the recorder's cost.")


def _latency_note(ours: dict, base: dict, condition: str) -> str:
    lat = ours['latency']
    pub = ours['latency_to_publish']
    note = (f"Of it, state published -> command published (the controller's side): p50 "
            f"{pub['p50_ms']:.3f} ms, p99 {pub['p99_ms']:.3f} ms; the delivery of the command adds "
            f"{lat['p50_ms'] - pub['p50_ms']:.3f} ms at the median. Median latency in the first "
            f"tenth of the window {lat['first_tenth_p50_ms']:.2f} ms, in the last "
            f"{lat['last_tenth_p50_ms']:.2f} ms. ")
    if lat['p50_ms'] > 2.0:
        note += ('Latencies of many samples: the controller takes every state queued when it '
                 'wakes and answers only the newest (`HotPathExecutor`, newest-only; the others '
                 'count as `skipped_states` on its /diagnostics), so no backlog builds up in '
                 'it; what is left is the per-sample work of both processes (figure 3: the '
                 'plant\'s 2 publishes per tick and the decimated /clock, the controller\'s 1) '
                 'exceeding the 1 ms tick on '
                 'a machine shared with other processes, and the middleware\'s own queues. '
                 + ('The bare pacer/echo pair, with one publish per side, falls behind the same '
                    'way here.' if base['latency']['p50_ms'] > 2.0 else
                    f"The bare pacer/echo pair, one publish per side, keeps up (p50 "
                    f"{base['latency']['p50_ms']:.2f} ms)."))
    else:
        note += ('The tail is scheduling: a Python process that is not running when its '
                 'message arrives waits for a core.')
    return note
