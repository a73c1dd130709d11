"""Figure 3: plant_node + ismc_node in lockstep over DDS, against a bare rclpy ping-pong (same run)."""

from __future__ import annotations

import json
import subprocess

import numpy as np

from bench.baselines.rclpy_pingpong import EXECUTORS, PingPongSession
from bench.harness import Row, load_average, median
from bench.procs import Processes, cpu_seconds, python_module
from bench.rosmon import Monitor
from flm_ros_common.transport import TRANSPORT_VAR

NAME = 'closed_loop_lockstep'
TITLE = 'Closed loop over DDS, lockstep, 1 kHz'
GOAL = '>= 0.8x ping-pong; >= 1x real time'
METHOD = ('Two processes: `plant_node` (lockstep, 1 kHz, `diagnostics_period` 0.1 s) and '
          '`ismc_node`, the executables as shipped. The bench process resumes the plant '
          '(`flm/pause`), lets it run 0.3 s, then takes the sim time of the plant\'s latest '
          '`/diagnostics` report at the start and at the end of a window of W wall seconds '
          '(W = 4, 1.5 under --quick; a fixed wall time keeps the suite\'s duration bounded on '
          'a loaded machine), pauses the plant and measures a 2 s window of the bare '
          'two-process rclpy ping-pong (`bench/baselines/rclpy_pingpong.py`, the same JointState '
          'message shapes), once on `SingleThreadedExecutor` and once on the C++ '
          '`EventsExecutor`, both in a `spin_once` loop, the faster of the two taken as the '
          'baseline (the middleware\'s limit here) with its p99 round-trip time: closed-loop '
          'window, ping-pong windows, repeated. Ours is in '
          'samples per second (= 1000 x sim seconds per wall second), the baseline in round '
          'trips per second. The in-process composition (`bench/composed_loop.py`: PlantNode '
          'and IsmcNode in one process on one HotPathExecutor, as the `composed_loop` '
          'executable runs them) is measured the same way '
          'against the one-process ping-pong. One extra window of the composition runs under '
          '`cProfile` (CPU time) for the note on what bounds the loop. The two processes run '
          'once more, after the composition, with `FLM_FASTDDS_TRANSPORT=middleware` (Fast DDS '
          "shared memory beside UDP, rmw_fastrtps's setup for LOCALHOST) instead of the shipped "
          'UDP on the loopback (flm_ros_common/transport.py), the same windows against their own '
          'ping-pong windows: the cost of leaving shared memory out.')

#: Sim seconds a window spends getting back to speed after the plant is resumed.
_SETTLE = 0.3
_PINGPONG_WINDOW = 2.0


class _Baselines:
    """A ping-pong session on each executor; :meth:`window` measures both and keeps the faster."""

    def __init__(self, two_process: bool, env: dict) -> None:
        self.sessions = {}
        try:
            for kind in EXECUTORS:
                self.sessions[kind] = PingPongSession(two_process, env, executor=kind)
        except BaseException:
            self.close()
            raise
        self.windows = {kind: [] for kind in EXECUTORS}
        self.p99_us = {kind: [] for kind in EXECUTORS}

    def window(self, seconds: float) -> float:
        for kind, session in self.sessions.items():
            self.windows[kind].append(session.window(seconds))
            rtts = session.rtts()
            self.p99_us[kind].append(1e6 * float(np.percentile(rtts, 99)) if rtts else float('nan'))
        return max(rates[-1] for rates in self.windows.values())

    def best(self) -> str:
        """The executor with the higher median round-trip rate."""
        return max(self.windows, key=lambda kind: median(self.windows[kind]))

    def summary(self) -> dict:
        return {kind: {'rt_per_s': median(self.windows[kind]), 'p99_us': median(self.p99_us[kind]),
                       'windows': self.windows[kind]} for kind in self.windows}

    def close(self) -> None:
        for session in self.sessions.values():
            session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _two_process(ctx, env, procs, window: float):
    ismc = procs.start('ismc_node', python_module('flm_controller.ismc_node'))
    plant = procs.start('plant_node', python_module(
        'flm_plant.plant_node', '--ros-args', '-p', 'start_paused:=true',
        '-p', 'diagnostics_period:=0.1', '-p', 'command_timeout:=5.0'))
    monitor = Monitor(env)
    ours, theirs, shares = [], [], []
    try:
        monitor.wait_loop_ready(60.0)
        with _Baselines(True, env) as pingpong:
            for _ in range(ctx.repeats):
                start_sim = monitor.sim_time()
                monitor.set_paused(False)
                monitor.wait_sim_time(start_sim + 1e-3, 30.0)
                monitor.spin_for(_SETTLE)
                w0, _, r0 = monitor.latest()
                cpu0 = {p.name: cpu_seconds(p.pid) for p in (plant, ismc)}
                monitor.spin_for(window)
                w1, _, r1 = monitor.latest()
                cpu1 = {p.name: cpu_seconds(p.pid) for p in (plant, ismc)}
                monitor.set_paused(True)
                rate = (float(r1['sim_time']) - float(r0['sim_time'])) / (w1 - w0) * 1000.0
                ours.append(rate)
                shares.append({name: (cpu1[name] - cpu0[name]) / (w1 - w0) for name in cpu0
                               if cpu0[name] is not None and cpu1[name] is not None})
                monitor.spin_for(0.3)  # the pause has taken effect: no stepping during the baseline
                theirs.append(pingpong.window(_PINGPONG_WINDOW))
                print(f'   2 processes: {rate:.0f} samples/s, ping-pong {theirs[-1]:.0f} rt/s, '
                      'CPU ' + ', '.join(f'{k} {100 * v:.0f} %' for k, v in shares[-1].items()),
                      flush=True)
            baselines = pingpong.summary()
        counters = monitor.latest()[2]
    finally:
        monitor.close()
    for managed in (plant, ismc):
        managed.stop()
    return ours, theirs, shares, counters, baselines


def _ask(proc, command: str) -> dict:
    proc.popen.stdin.write(command + '\n')
    proc.popen.stdin.flush()
    return _answer(proc)


def _answer(proc) -> dict:
    line = proc.popen.stdout.readline()
    if not line:
        raise RuntimeError(f'composed loop ended: {proc.output()}')
    answer = json.loads(line)
    if 'error' in answer:
        raise RuntimeError(f"composed loop: {answer['error']}: {proc.output()}")
    return answer


def _composed(ctx, env, procs, window: float, profile_seconds: float):
    proc = procs.start('composed_loop', python_module('bench.composed_loop'),
                       stdin=subprocess.PIPE, stdout_pipe=True)
    ours, theirs, cpu_share = [], [], []
    entities = _answer(proc)['entities']
    _ask(proc, f'window {_SETTLE}')
    with _Baselines(False, env) as pingpong:
        for _ in range(ctx.repeats):
            answer = _ask(proc, f'window {window}')
            ours.append(answer['sim'] / answer['wall'] * 1000.0)
            cpu_share.append(answer['cpu'] / answer['wall'])
            theirs.append(pingpong.window(_PINGPONG_WINDOW))
            print(f'   composed: {ours[-1]:.0f} samples/s ({100 * cpu_share[-1]:.0f} % CPU), '
                  f'ping-pong (1 process) {theirs[-1]:.0f} rt/s', flush=True)
        baselines = pingpong.summary()
    profiled = _ask(proc, f'profile {profile_seconds}')
    proc.popen.stdin.write('quit\n')
    proc.popen.stdin.flush()
    proc.wait(10.0)
    proc.stop()
    profiled['entities'] = entities
    return ours, theirs, cpu_share, profiled, baselines


def _profile_note(profiled: dict) -> str:
    cpu = profiled['cpu']
    groups = profiled['groups']
    samples = profiled['sim'] * 1000.0

    def share(label):
        return groups[label]['share']

    def per_sample(label):
        return groups[label]['share'] * cpu / samples * 1e6

    publish = groups['Publisher.publish']
    entities = profiled.get('entities', {})
    walked = '; '.join(f"{node}: " + ', '.join(f'{v} {k}' for k, v in counts.items() if v)
                       for node, counts in entities.items())
    top = ', '.join(f"{p['function'].split(' (')[0]} {100 * p['tottime_s'] / cpu:.0f} %"
                    for p in profiled['profile'][:5])
    wait = share('executor: _wait_for_ready_callbacks')
    housekeeping = groups.get('housekeeping (general wait set)', {'calls': 0})['calls']
    return (f'Profile of the composition (cProfile, CPU time, {samples:.0f} samples, '
            f'{1e6 * cpu / samples:.0f} us of CPU per sample with the profiler on): the general '
            f"wait set (`_wait_for_ready_callbacks`: rebuilding it, taking the ready entities) "
            f'{100 * wait:.0f} %, {housekeeping / samples:.2f} housekeeping passes per sample, '
            f'each walking every entity of both nodes ({walked}); the hot path (the lean wait '
            f"and the callbacks it runs) {100 * share('hot path: lean wait and callbacks'):.0f} %; "
            f"`Publisher.publish` {100 * share('Publisher.publish'):.0f} % "
            f"({publish['calls'] / samples:.1f} publishes per sample, "
            f"{publish['us_per_call']:.0f} us each: serialization and the Fast DDS write); "
            f"the plant's command callback {100 * share('plant callback _on_command'):.0f} % "
            f"(of which the ZOH step {per_sample('plant step (FlexibleLinkPlant.step)'):.0f} us "
            f"per sample), the controller's state callback "
            f"{100 * share('controller callback _on_state'):.0f} % (the law "
            f"{per_sample('control law update'):.0f} us per sample), the /clock callback of the "
            f"controller's TimeSource {100 * share('TimeSource clock callback'):.0f} %. "
            f'Largest own times: {top}.')


def _cpu_us_per_sample(shares: list[dict], rates: list[float]) -> dict[str, float]:
    """CPU microseconds per sample of each process, median over the windows: its CPU share over
    a window divided by the window's samples per second."""
    return {k: median(s[k] / (r / 1e6) for s, r in zip(shares, rates))
            for k in (shares[0] if shares else {})}


def measure(ctx) -> list[Row]:
    window = 1.5 if ctx.quick else 4.0
    env = ctx.ros_env()
    load0 = load_average()
    with Processes(env, ctx.scratch / 'closed_loop_lockstep') as procs:
        ours2, base2, shares, counters, pp2 = _two_process(ctx, env, procs, window)
        ours1, base1, cpu1, profiled, pp1 = _composed(ctx, env, procs, window,
                                                      1.0 if ctx.quick else 2.0)
    shm_env = {**env, TRANSPORT_VAR: 'middleware'}
    with Processes(shm_env, ctx.scratch / 'closed_loop_lockstep_shm') as procs:
        ours_shm, base_shm, shares_shm, counters_shm, pp_shm = _two_process(ctx, shm_env, procs,
                                                                            window)
    load1 = load_average()
    rows = []
    for label, ours, base, extra in (
            ('2 processes', ours2, base2, {'cpu_share_per_process': shares,
                                           'plant_counters_at_end': counters, 'pingpong': pp2}),
            ('composed, 1 process', ours1, base1, {'cpu_share': cpu1, 'profile': profiled,
                                                   'pingpong': pp1}),
            ('2 processes, shared memory', ours_shm, base_shm,
             {'cpu_share_per_process': shares_shm, 'plant_counters_at_end': counters_shm,
              'pingpong': pp_shm})):
        rate, baseline = median(ours), median(base)
        ratio = median(a / b for a, b in zip(ours, base))
        realtime = rate / 1000.0
        pp = extra['pingpong']
        pp_note = ('Ping-pong baseline, the faster executor each window: ' + '; '.join(
            f"{kind} {v['rt_per_s']:.0f} rt/s (p99 RTT {v['p99_us']:.0f} us)"
            for kind, v in pp.items()) + '. ')
        details = {'samples_per_s': ours, 'pingpong_rt_per_s': base, 'window_wall_s': window,
                   'realtime_factor': realtime, 'load_average': [load0, load1],
                   'domain_id': env['ROS_DOMAIN_ID'], **extra}
        if label == '2 processes':
            share = {k: median(s[k] for s in shares) for k in shares[0]} if shares else {}
            per_sample = _cpu_us_per_sample(shares, ours)
            busy = sum(per_sample.values())
            bound = (pp_note + f'{realtime:.2f}x real time ({1e6 / rate:.0f} us per sample) against '
                     f'{1e6 / baseline:.0f} us per bare round trip. Both nodes spin '
                     '`HotPathExecutor` (flm_ros_common/executor.py): the command and state '
                     'subscriptions on a wait set of their own, the dozen services, timers and '
                     'waitables of each node every 20 ms; the default executor rebuilt a wait set '
                     'of all of them on every wake-up, which cost each process about half its CPU '
                     'per sample (1050-1250 us per sample per process before, same machine). Per '
                     'sample the plant publishes 2 messages as CDR bytes (joint_states first, '
                     'then measured_joint_states while the controller computes, both with the '
                     'applied voltage in their effort) and /clock every 10th sample '
                     '(clock_decimation), and takes 1 as bytes; the controller takes 1 as bytes '
                     '(and the decimated /clock) and publishes 1 (voltage_command; reference and '
                     'controller_state only with publish_internals, off here, their live copies '
                     'at the display rate); the '
                     'ping-pong publishes and takes 1 each, on the default executor. A reliable '
                     'publish to another process costs about 0.1 ms of CPU here (measured '
                     'alone: 130 us with its middleware threads, 90 us best-effort). CPU per '
                     'sample (median over the windows): '
                     + ', '.join(f'{k} {v:.0f} us ({100 * share[k]:.0f} % of a core)'
                                 for k, v in per_sample.items())
                     + f'. The two overlap only while the plant publishes after the state, so '
                     f'{busy:.0f} us of CPU per sample against a {1e6 / rate:.0f} us sample period'
                     + (': the rest is waiting for a core on a machine others loaded, and for '
                        'the middleware\'s wake-ups' if busy < 0.8e6 / rate else
                        ': the loop is bound by the per-message middleware and Python work')
                     + '. rclpy\'s experimental EventsExecutor (a C++ executor, driven by a '
                     'spin_once loop under our own signal handlers) runs the bare ping-pong '
                     'fastest, but the lockstep loop slower than HotPathExecutor (1487 against '
                     '2206 samples/s, interleaved, 2026-12-16): it takes an event for each of '
                     'the dozen services, timers and parameter events of a node. '
                     f'Load average {load0:.1f} at the start, {load1:.1f} at the end.')
            details['cpu_us_per_sample'] = per_sample
        elif label == '2 processes, shared memory':
            udp = median(ours2)
            per_sample = _cpu_us_per_sample(shares_shm, ours_shm)
            udp_per_sample = _cpu_us_per_sample(shares, ours2)
            details['cpu_us_per_sample'] = per_sample
            bound = (pp_note + f'The two processes with Fast DDS shared memory '
                     f'(`{TRANSPORT_VAR}=middleware`): {rate:.0f} samples/s, against {udp:.0f} '
                     f'over the shipped UDP on the loopback in this run (UDP at '
                     f'{udp / rate:.2f}x; the UDP windows ran first, the composition between). '
                     'CPU per sample, shared memory against UDP: '
                     + ', '.join(f'{k} {v:.0f} us against {udp_per_sample.get(k, float("nan")):.0f}'
                                 for k, v in per_sample.items()) + '. '
                     'Shared memory is left out because a process killed inside a push, or '
                     'started again after a kill, can wedge the ports of the others '
                     '(flm_ros_common/transport.py).')
        else:
            cpu_per_sample = median(c / (r / 1e6) for c, r in zip(cpu1, ours))
            details['cpu_us_per_sample'] = cpu_per_sample
            bound = (pp_note + f'{realtime:.2f}x real time ({1e6 / rate:.0f} us per sample, '
                     f'{100 * median(cpu1):.0f} % of a core: {cpu_per_sample:.0f} us of CPU per '
                     f'sample) against {1e6 / baseline:.0f} us per '
                     'bare round trip on one executor. One process runs both nodes\' callbacks '
                     'serially on one HotPathExecutor, and messages still go through Fast DDS '
                     '(rclpy has no intra-process path), which delivers within the process '
                     'without waking another: no wait for another process, but all the work on '
                     'one core. ' + _profile_note(profiled))
        met = ratio >= 0.8 and realtime >= 1.0
        rows.append(Row(f'{TITLE} ({label})', rate, baseline, 'samples/s vs rt/s', ratio, GOAL,
                        met, bound, details))
    return rows
