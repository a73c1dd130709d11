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
METHOD = ('One rig per variant (recorder, plant_node, ismc_node: every per-sample topic has a '
          'reader, as in `flm run`), each on a ROS domain of its own: '
          'the shipped nodes and each candidate '
          'of `bench/candidate_node.py` (the shipped node with one change: `depth1`, the '
          "controller's state subscription KEEP_LAST 1 handed each message instead of our "
          'newest-only take of the queue; `fewer_publishes`, per sample only the command, the state '
          'and (every 10th sample) /clock published, the sensors and the live copies muted; '
          '`best_effort`, every per-sample topic best effort). Lockstep: all '
          'pairs running, paused but the one measured; after one untimed window each, per repeat '
          'one window of W = 2 s per '
          'variant (0.3 s settle after the resume; the order rotates by one each repeat); the rate '
          'is the plant\'s sim time over the window. Real time (1 kHz, idle): one pair at a time '
          '(an idle pair\'s timers and middleware threads, about 6 % of a core per process, were '
          'load on the measured one), started for one window of 10 s (1 s settle, a probe on '
          'flm/joint_states -> flm/voltage_command, best effort for best_effort), late + missing '
          "from the plant's counters. Ratios: the median over repeats of the paired ratio (lockstep: "
          'candidate rate over shipped rate; real time: shipped late fraction over the '
          'candidate\'s), so > 1 is better.')

_SETTLE = 0.3

#: Why each candidate stays out of src/ whatever its speed: what it would cost the rig.
VERDICTS = {
    'depth1': 'Not kept: its paired ratios straddle 1 (the noise of this shared machine, not a '
              'gain), and our newest-only take counts what it skips (skipped_states on '
              '/diagnostics), where with depth 1 the middleware drops those unseen.',
    'fewer_publishes': 'Not kept: the bag would lack flm/measured_joint_states, which the '
                       'observer reads and flm analyze and Table 3\'s observer rows need from a '
                       'bag (the reference and the controller\'s internals are off the '
                       'per-sample path already, publish_internals being off); this is the upper '
                       'bound of moving the sensors off it too.',
    'best_effort': 'Not kept: a best-effort sample lost on the way is lost to the bag (issue 15 '
                   'item 3: every realtime sample in the bag) and, in lockstep, stalls the plant '
                   'until its re-send 0.2 s later; reliable delivery is what makes a lockstep run '
                   'the offline run sample for sample.',
}


def _start_pair(procs, variant: str, mode: str, bag):
    """The recorder (every per-sample topic has a reader, as in ``flm run``), the controller, the
    plant (paused)."""
    extra = (['-p', 'mode:=realtime', '-p', 'rate:=1000'] if mode == 'realtime'
             else ['-p', 'command_timeout:=5.0'])
    procs.start(f'recorder_{mode}_{variant}', python_module(
        'flm_tools.recorder', '--ros-args', '-p', f'bag:={bag}'))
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


def _lockstep(ctx, envs, base, window, results) -> None:
    """Every variant's pair alive (paused but the one measured); one window each per repeat."""
    monitors, pairs = {}, {}
    with Processes(base, ctx.scratch / 'candidates_lockstep') as procs:
        try:
            for variant in VARIANTS:
                procs.env['ROS_DOMAIN_ID'] = envs[variant]['ROS_DOMAIN_ID']
                pairs[variant] = _start_pair(procs, variant, 'lockstep',
                                             ctx.scratch / f'candidates_lockstep_{variant}.mcap')
            for variant in VARIANTS:
                monitors[variant] = Monitor(envs[variant], name=f'bench_candidates_{variant}')
                monitors[variant].wait_loop_ready(90.0)
            # One untimed window each first: the first windows after the start ran at half speed
            # (discovery and first-call costs), which the first variant of a repeat would carry.
            for variant in VARIANTS:
                _lockstep_window(monitors[variant], window, pairs[variant])
            for repeat in range(ctx.repeats):
                line = []
                for variant in _order(repeat):
                    rate, cpu = _lockstep_window(monitors[variant], window, pairs[variant])
                    results['lockstep'][variant].append(rate)
                    results['cpu'][variant].append(cpu)
                    line.append(f'{variant} {rate:.0f}/s')
                print('   lockstep: ' + ', '.join(line), flush=True)
        finally:
            for monitor in monitors.values():
                monitor.close()


def _realtime(ctx, envs, base, window, results) -> None:
    """One pair at a time (an idle pair's timers and middleware threads would be load on the
    one measured): started, one window, stopped; the order rotates each repeat."""
    for repeat in range(ctx.repeats):
        line = []
        for variant in _order(repeat):
            with Processes(envs[variant], ctx.scratch / f'candidates_realtime_{repeat}') as procs:
                _start_pair(procs, variant, 'realtime',
                            ctx.scratch / f'candidates_realtime_{repeat}_{variant}.mcap')
                monitor = Monitor(envs[variant], probe=('/flm/joint_states', '/flm/voltage_command'),
                                  name=f'bench_candidates_rt_{variant}',
                                  probe_best_effort=variant == 'best_effort')
                try:
                    monitor.wait_loop_ready(90.0)
                    monitor.spin_until(monitor.probe_matched, 30.0, f'the probe did not match {variant}')
                    r = realtime_window(monitor, window, 1000.0)
                finally:
                    monitor.close()
            results['realtime'][variant].append(r)
            line.append(f"{variant} {100 * r['late_fraction']:.2f} % p99 {r['latency']['p99_ms']:.2f} ms")
        print('   realtime: ' + ', '.join(line), flush=True)


def _order(repeat: int) -> tuple[str, ...]:
    shift = repeat % len(VARIANTS)
    return VARIANTS[shift:] + VARIANTS[:shift]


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
        envs = {VARIANTS[0]: base}
        for variant in VARIANTS[1:]:
            lease = DomainLease(ctx.domain_ids)
            leases.append(lease)
            envs[variant] = {**base, 'ROS_DOMAIN_ID': str(lease.domain_id)}
        _lockstep(ctx, envs, base, window, results)
        _realtime(ctx, envs, base, rt_window, results)
    finally:
        for lease in leases:
            lease.release()
    load1 = load_average()

    shipped_rate = median(results['lockstep']['shipped'])
    shipped_rt = results['realtime']['shipped']
    shipped_late = median([r['late_fraction'] for r in shipped_rt])
    shipped_p99 = median([r['latency']['p99_ms'] for r in shipped_rt])

    def cpu_note(variant):
        shares = results['cpu'][variant]
        return ', '.join(f'{name} {median([s[name] for s in shares if name in s]):.0f} us'
                         for name in ('plant', 'ismc'))

    for variant in CANDIDATES:
        rate = median(results['lockstep'][variant])
        # Paired per repeat: the load of the moment falls on both windows of a repeat alike.
        per_repeat = [a / b for a, b in zip(results['lockstep'][variant], results['lockstep']['shipped'])]
        runs = results['realtime'][variant]
        late = median([r['late_fraction'] for r in runs])
        p99 = median([r['latency']['p99_ms'] for r in runs])
        late_ratios = [b['late_fraction'] / r['late_fraction'] if r['late_fraction'] else math.inf
                       for r, b in zip(runs, shipped_rt)]
        fewer = sum(r['late_fraction'] < b['late_fraction'] for r, b in zip(runs, shipped_rt))
        bound = (f'Lockstep: {rate:.0f} against {shipped_rate:.0f} samples/s shipped (paired per '
                 f'repeat {min(per_repeat):.2f}-{max(per_repeat):.2f}x, median {median(per_repeat):.3f}x); '
                 f'CPU per sample {cpu_note(variant)} against {cpu_note("shipped")} shipped. Real time '
                 f'1 kHz idle: late + missing {100 * late:.2f} % against {100 * shipped_late:.2f} % '
                 f'shipped (fewer in {fewer} of {len(runs)} paired repeats), state->command p99 '
                 f'{p99:.2f} against {shipped_p99:.2f} ms. Load average {load0:.1f} at the start, '
                 f'{load1:.1f} at the end. {VERDICTS[variant]}')
        details = {'lockstep_samples_per_s': results['lockstep'][variant],
                   'shipped_samples_per_s': results['lockstep']['shipped'],
                   'cpu_us_per_sample': results['cpu'][variant],
                   'shipped_cpu_us_per_sample': results['cpu']['shipped'],
                   'realtime': runs, 'shipped_realtime': shipped_rt,
                   'window_s': window, 'realtime_window_s': rt_window, 'load_average': [load0, load1]}
        rows.append(Row(f'{TITLE}: {variant}, lockstep rate', rate, shipped_rate, 'samples/s',
                        median(per_repeat), 'kept only if faster and correct', None, bound, details))
        rt_bound = (f'Late + missing {100 * late:.2f} % against {100 * shipped_late:.2f} % shipped (fewer '
                    f'in {fewer} of {len(runs)} paired repeats); the rest under the lockstep row above.')
        rows.append(Row(f'{TITLE}: {variant}, real time late + missing', 100 * late, 100 * shipped_late,
                        '%', median(late_ratios), 'kept only if fewer and correct', None, rt_bound, {}))
    return rows
