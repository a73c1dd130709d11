"""Figure: the per-sample CPU budget of the recorded rig against the bare and tapped ping-pong
(issue 24), lockstep and real time, in one run."""

from __future__ import annotations

from bench.baselines.rclpy_pingpong import PingPongSession
from bench.figures.closed_loop_realtime import SAMPLE_TAP, _recorder_reads_all
from bench.figures.closed_loop_realtime import _ours as realtime_window
from bench.figures.per_sample_candidates import _lockstep_window
from bench.harness import Row, load_average, median
from bench.procs import Processes, python_module
from bench.rosmon import Monitor
from flm_ros_common.scheduling import RIG_REALTIME_PRIORITY

NAME = 'per_sample_budget'
TITLE = 'Per-sample budget'
GOAL_CPU = 'sum <= 3x the tapped ping-pong'
GOAL_RATE = '>= 0.8x the tapped ping-pong'
#: The rig's processes as the bench names them, and the role each plays.
ROLES = {'plant': 'plant_node', 'ismc': 'controller (ismc_node)', 'recorder': 'recorder'}
METHOD = ('The rig `flm run` starts (recorder `flm_tools.recorder` writing every per-sample '
          "message into a bag from the plant's batches, `sample_tap` on both as `flm run` sets "
          'it, `plant_node`, `ismc_node`; no observer: the default I-SMC feeds back the '
          'state), started as shipped but paused, beside two ping-pongs in the same domain, all '
          'on rclpy\'s `EventsExecutor` in a spin_once loop (`bench/baselines/rclpy_pingpong.py`): '
          'the bare one (two processes, JointState ping and pong) and the tapped one (the same '
          'with a third process reading both topics through `raw=True` subscriptions, the least a '
          'recorder can cost). Lockstep first: per repeat one rig window of W = 4 s (2 s under '
          '--quick; 0.3 s settle after the resume, the rate is the plant\'s sim time over the '
          'window, as figure closed_loop_lockstep), then a 2 s window of each ping-pong (1 s '
          'under --quick). Then the lockstep rig is stopped and a realtime plant (1 kHz), its '
          'controller and a new recorder started, plant and controller as `flm run --mode '
          'realtime` starts them (`realtime_priority` 50, SCHED_FIFO): per repeat one rig window '
          'of R = 10 s (3 s under --quick; 1 s settle; no latency probe, which would be a fourth '
          'reader), then the two ping-pong windows again. CPU: user + system seconds of each process '
          '(`/proc/<pid>/stat`, every thread) over its window, per sample stepped for the rig, '
          'per round trip for the ping-pongs (the pinger runs in the bench process, whose other '
          'nodes are idle then). Ratios: the median over repeats of the paired ratio (the rig\'s '
          'window against the ping-pong windows right after it): the CPU ratio is the tapped '
          'ping-pong\'s CPU per round trip over the rig\'s summed CPU per sample (larger is '
          'better; the goal, sum <= 3x, is a ratio >= 0.333x), the rate ratio recorded lockstep '
          'samples/s over tapped round trips/s. Those ratios are what carries from one machine to '
          'another; the absolute microseconds depend on the machine and its load (load average '
          'beside each row).')

_PINGPONG = ('bare', 'tapped')


#: What rig_plan gives a realtime rig's loop nodes (flm_ros_common.scheduling).
REALTIME_PRIORITY = ('-p', f'realtime_priority:={RIG_REALTIME_PRIORITY}')


def _start_rig(procs: Processes, mode: str, bag) -> dict:
    """Recorder, plant (paused) and controller of one mode, by :data:`ROLES` key."""
    rig = {'recorder': procs.start(f'recorder_{mode}', python_module(
        'flm_tools.recorder', '--ros-args', *SAMPLE_TAP, '-p', f'bag:={bag}'))}
    extra = (['-p', 'mode:=realtime', '-p', 'rate:=1000', '-p', 'diagnostics_period:=0.5',
              *REALTIME_PRIORITY] if mode == 'realtime'
             else ['-p', 'command_timeout:=5.0', '-p', 'diagnostics_period:=0.1'])
    rig['plant'] = procs.start(f'plant_{mode}', python_module(
        'flm_plant.plant_node', '--ros-args', *SAMPLE_TAP, '-p', 'start_paused:=true', *extra))
    # As flm run starts it: the loop nodes of a realtime rig under SCHED_FIFO (rig_plan).
    rig['ismc'] = procs.start(f'ismc_{mode}', python_module(
        'flm_controller.ismc_node', *(['--ros-args', *REALTIME_PRIORITY] if mode == 'realtime' else [])))
    return rig


def _pingpong_windows(sessions: dict, seconds: float, into: dict) -> None:
    for kind, session in sessions.items():
        rate = session.window(seconds)
        into[kind]['rt_per_s'].append(rate)
        into[kind]['cpu_us'].append(session.cpu_us_per_round_trip())


def _table(summary: dict, loads: dict) -> str:
    """The budget as a plain-text table (printed by the figure)."""
    head = (f"{'':<27}{'plant':>8}{'ismc':>8}{'recorder':>10}{'sum':>8}   {'bare pp':>8}"
            f"{'tapped pp':>10}   {'sum/tapped':>10}{'rate/tapped':>12}{'load':>6}")
    lines = ['CPU us per sample (rig) and per round trip (ping-pong), medians:', head]
    for mode, s in summary.items():
        per = s['rig_cpu_us']
        rate = f"{s['rate_ratio']:.2f}x" if s.get('rate_ratio') is not None else ''
        lines.append(f"{mode:<27}{per.get('plant', float('nan')):>8.0f}"
                     f"{per.get('ismc', float('nan')):>8.0f}{per.get('recorder', float('nan')):>10.0f}"
                     f"{s['rig_sum_us']:>8.0f}   {s['bare_us']:>8.0f}{s['tapped_us']:>10.0f}   "
                     f"{s['cpu_multiple']:>9.2f}x{rate:>12}{loads[mode][0]:>6.1f}")
    return '\n'.join(lines)


def measure(ctx) -> list[Row]:
    window = 2.0 if ctx.quick else 4.0
    rt_window = 3.0 if ctx.quick else 10.0
    pp_window = 1.0 if ctx.quick else 2.0
    env = ctx.ros_env()
    runs = {mode: {'rig': [], 'pp': {k: {'rt_per_s': [], 'cpu_us': []} for k in _PINGPONG}}
            for mode in ('lockstep', 'realtime')}
    loads = {}
    with Processes(env, ctx.scratch / 'per_sample_budget') as procs:
        sessions = {}
        monitor = None
        try:
            sessions['bare'] = PingPongSession(True, env, executor='events')
            sessions['tapped'] = PingPongSession(True, env, executor='events', tap=True)
            for mode in ('lockstep', 'realtime'):
                rig = _start_rig(procs, mode, ctx.scratch / f'per_sample_budget_{mode}.mcap')
                monitor = Monitor(env, name=f'bench_budget_{mode}')
                monitor.wait_loop_ready(90.0)
                monitor.spin_until(lambda m=monitor: _recorder_reads_all(m), 60.0,
                                   "the recorder did not read the plant's tap")
                loads[mode] = [load_average()]
                # One untimed window first: the first after the start runs slower (discovery,
                # first calls), which the first repeat would carry.
                if mode == 'lockstep':
                    _lockstep_window(monitor, window, rig.values())
                else:
                    realtime_window(monitor, 1.0, 1000.0)
                for _ in range(ctx.repeats):
                    if mode == 'lockstep':
                        rate, cpu = _lockstep_window(monitor, window, rig.values())
                        runs[mode]['rig'].append({'samples_per_s': rate, 'cpu_us': cpu})
                        what = f'{rate:.0f} samples/s'
                    else:
                        r = realtime_window(monitor, rt_window, 1000.0, rig=rig.values())
                        cpu = {name.split('_')[0]: v for name, v in r['cpu_us_per_sample'].items()}
                        runs[mode]['rig'].append({'samples_per_s': r['rate_hz'], 'cpu_us': cpu,
                                                  'late_fraction': r['late_fraction'],
                                                  'overruns': r['overruns'], 'samples': r['samples']})
                        what = (f"{r['rate_hz']:.0f} Hz, {100 * r['late_fraction']:.2f} % late + "
                                f"missing, {r['overruns']} overruns")
                    _pingpong_windows(sessions, pp_window, runs[mode]['pp'])
                    pp = runs[mode]['pp']
                    print(f'   {mode}: rig {what}, CPU us/sample '
                          + ', '.join(f'{k} {v:.0f}' for k, v in cpu.items())
                          + f' (sum {sum(cpu.values()):.0f}); ping-pong bare '
                          f"{pp['bare']['rt_per_s'][-1]:.0f} rt/s "
                          f"{sum(pp['bare']['cpu_us'][-1].values()):.0f} us/rt, tapped "
                          f"{pp['tapped']['rt_per_s'][-1]:.0f} rt/s "
                          f"{sum(pp['tapped']['cpu_us'][-1].values()):.0f} us/rt", flush=True)
                loads[mode].append(load_average())
                monitor.close()
                monitor = None
                for role in ('plant', 'recorder', 'ismc'):
                    rig[role].stop()
        finally:
            if monitor is not None:
                monitor.close()
            for session in sessions.values():
                session.close()
    return _rows(runs, loads, window, rt_window, pp_window, env['ROS_DOMAIN_ID'])


def _rows(runs: dict, loads: dict, window: float, rt_window: float, pp_window: float,
          domain_id: str) -> list[Row]:
    rows, summary = [], {}
    for mode, run in runs.items():
        rig, pp = run['rig'], run['pp']
        sums = [sum(r['cpu_us'].values()) for r in rig]
        bare = [sum(c.values()) for c in pp['bare']['cpu_us']]
        tapped = [sum(c.values()) for c in pp['tapped']['cpu_us']]
        per_role = {k: median(r['cpu_us'][k] for r in rig if k in r['cpu_us']) for k in ROLES}
        pp_parts = {kind: {k: median(c[k] for c in pp[kind]['cpu_us'] if k in c)
                           for k in pp[kind]['cpu_us'][0]} for kind in _PINGPONG}
        multiples = [s / t for s, t in zip(sums, tapped)]
        label = ('lockstep, recorded' if mode == 'lockstep' else 'real time 1 kHz, recorded')
        s = summary[label] = {'rig_cpu_us': per_role, 'rig_sum_us': median(sums),
                              'bare_us': median(bare), 'tapped_us': median(tapped),
                              'cpu_multiple': median(multiples)}
        loads[label] = loads[mode]
        rate = median(r['samples_per_s'] for r in rig)
        tapped_rate = median(pp['tapped']['rt_per_s'])
        rate_ratios = [r['samples_per_s'] / t for r, t in zip(rig, pp['tapped']['rt_per_s'])]
        if mode == 'lockstep':
            s['rate_ratio'] = median(rate_ratios)
        load = f'Load average {loads[mode][0]:.1f} at the start, {loads[mode][-1]:.1f} at the end.'
        pp_note = (f"Ping-pong, CPU per round trip: bare {median(bare):.0f} us ("
                   + ', '.join(f'{k} {v:.0f}' for k, v in pp_parts['bare'].items())
                   + f") at {median(pp['bare']['rt_per_s']):.0f} rt/s; tapped {median(tapped):.0f} "
                   "us (" + ', '.join(f'{k} {v:.0f}' for k, v in pp_parts['tapped'].items())
                   + f') at {tapped_rate:.0f} rt/s.')
        rig_note = ('The rig, CPU per sample: '
                    + ', '.join(f'{ROLES[k]} {v:.0f} us' for k, v in per_role.items())
                    + f', sum {median(sums):.0f} us, {median(multiples):.2f}x the tapped '
                    f'ping-pong\'s CPU per round trip (paired per repeat '
                    f'{min(multiples):.2f}-{max(multiples):.2f}x), at {rate:.0f} samples/s')
        if mode == 'realtime':
            late = median(r['late_fraction'] for r in rig)
            overruns = median(r['overruns'] for r in rig)
            rig_note += (f' ({100 * late:.2f} % late + missing, {overruns:.0f} overruns per '
                         f'{rt_window:g} s window, medians)')
        bound = (rig_note + '. ' + pp_note + ' Per sample the plant publishes 2 messages (and /clock '
                 'every 10th sample) and takes 1, the controller takes 1 and publishes 1, the '
                 "recorder takes the plant's batch, one per 20 samples (flm_ros_common.sample_tap), "
                 'and the decimated /clock, and writes 3 messages and the /clock; '
                 'per round trip the ping-pong publishes 2 and its tap takes 2. ' + load)
        details = {'rig': rig, 'pingpong': pp, 'window_s': rt_window if mode == 'realtime' else window,
                   'pingpong_window_s': pp_window, 'load_average': loads[mode],
                   'domain_id': domain_id, 'cpu_multiple_per_repeat': multiples}
        for key, role in ROLES.items():
            rows.append(Row(f'{TITLE}, {label}: {role}, CPU per sample', per_role[key],
                            median(tapped), 'us', None, 'report', None,
                            '', {}))
        rows.append(Row(f'{TITLE}, {label}: sum over the rig, CPU per sample', median(sums),
                        median(tapped), 'us', median(t / s for s, t in zip(sums, tapped)),
                        GOAL_CPU if mode == 'lockstep' else 'report',
                        median(multiples) <= 3.0 if mode == 'lockstep' else None, bound, details))
        if mode == 'lockstep':
            rows.append(Row(f'{TITLE}, {label}: samples/s against tapped round trips/s', rate,
                            tapped_rate, '/s', median(rate_ratios), GOAL_RATE,
                            median(rate_ratios) >= 0.8,
                            f'{rate:.0f} recorded lockstep samples/s against {tapped_rate:.0f} '
                            f'tapped round trips/s (paired per repeat {min(rate_ratios):.2f}-'
                            f'{max(rate_ratios):.2f}x); bare ping-pong '
                            f"{median(pp['bare']['rt_per_s']):.0f} rt/s. " + load,
                            {'rate_ratio_per_repeat': rate_ratios}))
    print(_table(summary, loads), flush=True)
    return rows
