"""Figure: issue 15's per-sample candidates against the shipped nodes, interleaved in one run."""

from __future__ import annotations

import math

from bench.candidate_node import VARIANTS
from bench.figures.closed_loop_realtime import _ours as realtime_window
from bench.harness import DomainLease, Row, load_average, median
from bench.procs import Processes, cpu_seconds, python_module
from bench.rosmon import Monitor

NAME = 'per_sample_candidates'
TITLE = 'Per-sample candidates (issue 15)'
CANDIDATES = tuple(v for v in VARIANTS if v != 'shipped')
METHOD = ('One plant_node + ismc_node pair per variant, each pair on a ROS domain of its own, all '
          'running at once, each paused but the one measured: the shipped nodes and each candidate '
          'of `bench/candidate_node.py` (the shipped node with one change: `depth1`, the '
          "controller's state subscription KEEP_LAST 1 handed each message instead of our "
          'newest-only take of the queue; `fewer_publishes`, per sample only the command, the state '
          'and /clock published; `best_effort`, every per-sample topic best effort). Lockstep: per '
          'repeat one window of W = 2 s per variant (0.3 s settle after the resume; the order '
          'rotates by one each repeat); the rate is the plant\'s sim time over the window. Real '
          'time (1 kHz, idle): per repeat one window of 10 s per variant (1 s settle, a probe on '
          'flm/joint_states -> flm/voltage_command, best effort for best_effort), late + missing '
          "from the plant's counters. Ratios: the candidate's median over the shipped median "
          '(lockstep: rate ratio; real time: shipped late fraction over the candidate\'s, so > 1 '
          'is better). The paused realtime plants keep their 1 kHz timers: every variant is '
          'measured beside the same three idle ones, so the late fractions compare with each '
          'other, not with the closed_loop_realtime figure.')

_SETTLE = 0.3


def _start_pair(procs, env, variant: str, mode: str):
    extra = (['-p', 'mode:=realtime', '-p', 'rate:=1000'] if mode == 'realtime'
             else ['-p', 'command_timeout:=5.0'])
    controller = procs.start(f'ismc_{mode}_{variant}', python_module(
        'bench.candidate_node', variant, 'flm_controller.ismc_node'))
    plant = procs.start(f'plant_{mode}_{variant}', python_module(
        'bench.candidate_node', variant, 'flm_plant.plant_node', '--ros-args', '-p', 'start_paused:=true',
        '-p', 'diagnostics_period:=0.1' if mode == 'lockstep' else 'diagnostics_period:=0.5', *extra))
    return plant, controller


def _lockstep_window(monitor: Monitor, window: float, procs_of) -> tuple[float, dict]:
    start_sim = monitor.sim_time()
    monitor.set_paused(False)
    monitor.wait_sim_time(start_sim + 1e-3, 30.0)
    monitor.spin_for(_SETTLE)
    w0, _, r0 = monitor.latest()
    cpu0 = {p.name: cpu_seconds(p.pid) for p in procs_of}
    monitor.spin_for(window)
    w1, _, r1 = monitor.latest()
    cpu1 = {p.name: cpu_seconds(p.pid) for p in procs_of}
    monitor.set_paused(True)
    monitor.spin_for(0.3)
    samples = (float(r1['sim_time']) - float(r0['sim_time'])) * 1000.0
    per_sample = {name.split('_')[0]: 1e6 * (cpu1[name] - cpu0[name]) / samples for name in cpu0
                  if cpu0[name] is not None and cpu1[name] is not None and samples}
    return samples / (w1 - w0), per_sample


def measure(ctx) -> list[Row]:
    window = 1.0 if ctx.quick else 2.0
    rt_window = 3.0 if ctx.quick else 10.0
    load0 = load_average()
    rows = []
    results = {'lockstep': {v: [] for v in VARIANTS}, 'cpu': {v: [] for v in VARIANTS},
               'realtime': {v: [] for v in VARIANTS}}
    base = ctx.ros_env()
    leases = []
    try:
        envs = {}
        for index, variant in enumerate(VARIANTS):
            if index == 0:
                envs[variant] = base
                continue
            lease = DomainLease(ctx.domain_ids)
            leases.append(lease)
            envs[variant] = {**base, 'ROS_DOMAIN_ID': str(lease.domain_id)}
        for mode in ('lockstep', 'realtime'):
            monitors, pairs = {}, {}
            with Processes(base, ctx.scratch / f'candidates_{mode}') as procs:
                try:
                    for variant in VARIANTS:
                        procs.env['ROS_DOMAIN_ID'] = envs[variant]['ROS_DOMAIN_ID']
                        pairs[variant] = _start_pair(procs, envs[variant], variant, mode)
                    for variant in VARIANTS:
                        if mode == 'lockstep':
                            monitors[variant] = Monitor(envs[variant], name=f'bench_candidates_{variant}')
                        else:
                            monitors[variant] = Monitor(
                                envs[variant], probe=('/flm/joint_states', '/flm/voltage_command'),
                                name=f'bench_candidates_rt_{variant}',
                                probe_best_effort=variant == 'best_effort')
                        monitors[variant].wait_loop_ready(90.0)
                        if mode == 'realtime':
                            monitors[variant].spin_until(monitors[variant].probe_matched, 30.0,
                                                         f'the probe did not match {variant}')
                    for repeat in range(ctx.repeats):
                        order = VARIANTS[repeat % len(VARIANTS):] + VARIANTS[:repeat % len(VARIANTS)]
                        line = []
                        for variant in order:
                            monitor = monitors[variant]
                            if mode == 'lockstep':
                                rate, cpu = _lockstep_window(monitor, window, pairs[variant])
                                results['lockstep'][variant].append(rate)
                                results['cpu'][variant].append(cpu)
                                line.append(f'{variant} {rate:.0f}/s')
                            else:
                                r = realtime_window(monitor, rt_window, 1000.0)
                                results['realtime'][variant].append(r)
                                line.append(f"{variant} {100 * r['late_fraction']:.2f} % "
                                            f"p99 {r['latency']['p99_ms']:.2f} ms")
                        print(f'   {mode}: ' + ', '.join(line), flush=True)
                finally:
                    for monitor in monitors.values():
                        monitor.close()
    finally:
        for lease in leases:
            lease.release()
    load1 = load_average()

    shipped_rate = median(results['lockstep']['shipped'])
    shipped_late = median([r['late_fraction'] for r in results['realtime']['shipped']])
    shipped_p99 = median([r['latency']['p99_ms'] for r in results['realtime']['shipped']])

    def cpu_note(variant):
        shares = results['cpu'][variant]
        return ', '.join(f'{name} {median([s[name] for s in shares if name in s]):.0f} us'
                         for name in ('plant', 'ismc'))

    for variant in CANDIDATES:
        rate = median(results['lockstep'][variant])
        per_repeat = [a / b for a, b in zip(results['lockstep'][variant], results['lockstep']['shipped'])]
        late = median([r['late_fraction'] for r in results['realtime'][variant]])
        p99 = median([r['latency']['p99_ms'] for r in results['realtime'][variant]])
        bound = (f'Lockstep: {rate:.0f} against {shipped_rate:.0f} samples/s shipped (per repeat '
                 f'{min(per_repeat):.2f}-{max(per_repeat):.2f}x); CPU per sample {cpu_note(variant)} '
                 f'against {cpu_note("shipped")} shipped. Real time 1 kHz idle: late + missing '
                 f'{100 * late:.2f} % against {100 * shipped_late:.2f} % shipped, state->command p99 '
                 f'{p99:.2f} against {shipped_p99:.2f} ms. Load average {load0:.1f} at the start, '
                 f'{load1:.1f} at the end.')
        details = {'lockstep_samples_per_s': results['lockstep'][variant],
                   'shipped_samples_per_s': results['lockstep']['shipped'],
                   'cpu_us_per_sample': results['cpu'][variant],
                   'shipped_cpu_us_per_sample': results['cpu']['shipped'],
                   'realtime': results['realtime'][variant],
                   'shipped_realtime': results['realtime']['shipped'],
                   'window_s': window, 'realtime_window_s': rt_window, 'load_average': [load0, load1]}
        rows.append(Row(f'{TITLE}: {variant}, lockstep rate', rate, shipped_rate, 'samples/s',
                        rate / shipped_rate, 'kept only if faster and correct', None, bound, details))
        rows.append(Row(f'{TITLE}: {variant}, real time late + missing', 100 * late, 100 * shipped_late,
                        '%',
                        shipped_late / late if late else math.inf, 'kept only if fewer and correct', None,
                        bound, {}))
    return rows
