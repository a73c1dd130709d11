"""Figure 7: peak RSS of the nodes and the recorder in a lockstep run, and of ``flm analyze``."""

from __future__ import annotations

import time

from bench.harness import Row, load_average
from bench.procs import Processes, python_module, run_json
from bench.rosmon import Monitor
from bench.synthetic_bag import cached_bag, returned_array_bytes
from flm_ros_common.interface import TOPICS

NAME = 'memory'
TITLE = 'Memory, peak RSS'
GOAL_NODE = 'no growth during the run'
GOAL_ANALYZE = '<= imports + 2x the returned arrays'
METHOD = ('Peak resident set size: `VmHWM` of `/proc/<pid>/status` (the high-water mark of the '
          'process\'s own image), read just before the stop, or by the process itself at its end '
          '(`ru_maxrss` from `wait4` is not used: a forked child\'s starts from the size of the '
          'bench process at the fork). Nodes: `plant_node` (lockstep, 1 kHz, '
          '`stop_time` 10 s, 4 s under --quick), `ismc_node` and `recorder` as shipped, run until '
          'the plant reaches its stop time; `VmRSS` of each sampled every 0.5 s to see whether it '
          'grows. Baseline: a bare rclpy node process (the ping-pong echo of figure 3, one '
          'JointState subscription and publisher), stopped 1 s after it appears on the graph. '
          '`flm analyze` of the 10-minute bag: the run of figure 6 (or one of its own if '
          'figure 6 did not run), against a '
          'process that imports what `flm analyze` imports and fills arrays of the size '
          '`analyze_bag` returns (`bench/analysis_driver.py arrays`): what an analyzer that kept '
          'nothing else would need. One run of each: a peak is a maximum over the run, not a '
          'rate, and varies little between runs.')


def _mb(kib) -> float | None:
    return None if kib is None else kib / 1024.0


def _growth(samples: list) -> float:
    """RSS growth (MB) over the second half of the sampled run."""
    if len(samples) < 4:
        return 0.0
    half = samples[len(samples) // 2:]
    return (half[-1][1] - half[0][1]) / 1024.0


def _bare_node(procs, monitor: Monitor):
    """The ping-pong echo, stopped 1 s after it is on the graph (imports done, node spinning)."""
    echo = procs.start('bare_echo', python_module('bench.baselines.rclpy_pingpong', 'echo'))
    node = monitor.node
    monitor.spin_until(lambda: (node.count_publishers('/bench/pong') >= 1
                                and node.count_subscribers('/bench/ping') >= 1),
                       60.0, 'the bare echo node did not appear')
    monitor.spin_for(1.0)
    echo.stop()
    return echo


def _lockstep(ctx, monitor: Monitor, procs, stop_time: float):
    bag = ctx.scratch / 'memory' / 'lockstep.mcap'
    recorder = procs.start('recorder', python_module(
        'flm_tools.recorder', '--ros-args', '-p', f'bag:={bag}'))
    ismc = procs.start('ismc_node', python_module('flm_controller.ismc_node'))
    plant = procs.start('plant_node', python_module(
        'flm_plant.plant_node', '--ros-args', '-p', 'start_paused:=true',
        '-p', f'stop_time:={float(stop_time)!r}', '-p', 'diagnostics_period:=0.5'))
    nodes = (plant, ismc, recorder)
    monitor.wait_loop_ready(60.0)
    # (the sensors: in a rig without an observer only the recorder reads them)
    monitor.spin_until(lambda: monitor.node.count_subscribers('/' + TOPICS['measured']) >= 1,
                       30.0, 'the recorder did not subscribe')
    for proc in nodes:
        proc.sample_rss()
    monitor.set_paused(False)
    deadline = time.monotonic() + 60.0 + 40.0 * stop_time
    while (monitor.sim_time() or 0.0) < stop_time - 1e-9:
        if time.monotonic() > deadline:
            raise TimeoutError('the lockstep run did not reach its stop time')
        monitor.spin_for(0.5)
        for proc in nodes:
            proc.sample_rss()
    monitor.spin_for(1.0)  # the recorder takes the last samples
    recorder.stop(grace=15.0)
    plant.stop()
    ismc.stop()
    return nodes


def measure(ctx) -> list[Row]:
    stop_time = 4.0 if ctx.quick else 10.0
    env = ctx.ros_env()
    load0 = load_average()
    with Processes(env, ctx.scratch / 'memory') as procs:
        monitor = Monitor(env)
        try:
            echo = _bare_node(procs, monitor)
            nodes = _lockstep(ctx, monitor, procs, stop_time)
        finally:
            monitor.close()
        analyze = ctx.cache.get('analyze')
        if analyze is None:
            path, info = cached_bag(60.0 if ctx.quick else 600.0)
            analyze = run_json(procs, 'analyze', python_module('bench.analysis_driver', 'analyze',
                                                                str(path)), timeout=600.0)
        arrays = run_json(procs, 'arrays', python_module('bench.analysis_driver', 'arrays',
                                                          str(analyze['samples'])))
    load1 = load_average()
    base = _mb(echo.peak_kib)
    rows = []
    for proc in nodes:
        peak = _mb(proc.peak_kib)
        growth = _growth(proc.rss_samples)
        rss = [round(v / 1024.0, 1) for _, v in proc.rss_samples]
        bound = (f'{proc.name}: peak {peak:.0f} MB, '
                 f'against {base:.0f} MB for a bare rclpy node process; VmRSS over the '
                 f'{stop_time:g} s lockstep run (MB, every 0.5 s): {rss[0]:.0f} at the start, '
                 f'{rss[-1]:.0f} at the end, {growth:+.1f} over its second half. Most of it is '
                 'the interpreter with rclpy and Fast DDS, as in the bare node; ours add numpy '
                 '(and the plant scipy, for its matrix exponential).')
        if proc.name == 'recorder':
            bound += (' The recorder holds at most one open chunk (4 MB or 1 s of messages) '
                      'plus the chunk and message indexes of the file, which grow with it '
                      '(a few bytes per message).')
        rows.append(Row(f'{TITLE}: {proc.name} (lockstep run)', peak, base, 'MB',
                        base / peak if peak else None, GOAL_NODE, growth <= 2.0, bound,
                        {'rss_samples_mb': rss, 'wait4_maxrss_mb': _mb(proc.maxrss_kib),
                         'growth_second_half_mb': growth, 'stop_time_s': stop_time}))
    peak = _mb(analyze['peak_kib'])
    lean = _mb(arrays['peak_kib'])
    array_mb = returned_array_bytes(analyze['samples']) / 2 ** 20
    imports = lean - array_mb
    allowed = imports + 2 * array_mb
    beyond = peak - imports
    bound = (f"flm analyze of {analyze['samples']} samples: peak {peak:.0f} MB; the arrays it "
             f'returns take {array_mb:.0f} MB, and imports plus those arrays alone {lean:.0f} MB, '
             f'so it needs {beyond:.0f} MB beyond its imports, {beyond / array_mb:.0f}x the '
             'returned arrays: more than the per-topic buffers `analyze_bag` should need '
             '(flm_tools/analysis.py decodes each message into array buffers as it reads '
             f'it). Load average {load0:.1f} -> {load1:.1f}.') if beyond > 2 * array_mb else (
             f"flm analyze of {analyze['samples']} samples: peak {peak:.0f} MB; the arrays it "
             f'returns take {array_mb:.0f} MB, imports plus those arrays alone {lean:.0f} MB. '
             '`analyze_bag` decodes each message to its few numbers as it reads it, into '
             'per-topic array buffers (about 160 B per sample at the end of the scan, with the '
             'stamps and log times), dedupes and aligns them with numpy, and the reader drops '
             'the pages of the mapped file it has read; the rest is one chunk of messages at a '
             f'time. Load average {load0:.1f} -> {load1:.1f}.')
    rows.append(Row(f"{TITLE}: flm analyze ({analyze['samples'] // 60000:g}-minute bag)", peak,
                    lean, 'MB', lean / peak if peak else None, GOAL_ANALYZE, peak <= allowed,
                    bound, {'analyze': analyze, 'arrays_only': arrays,
                            'returned_array_mb': array_mb, 'load_average': [load0, load1]}))
    return rows
