"""Figure: `make run`, the main job: the four paper cases through the ROS graph, each against real time."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path
from statistics import median

from bench.baselines.rclpy_pingpong import PingPongSession
from bench.harness import Row, StealMeter, load_average

NAME = 'make_run'
TITLE = "make run: the four cases' speed against real time"
GOAL = 'each case >= 2x real time (issue 24)'
METHOD = ('What `make run` runs, `flm table --ros --out DIR --duration 35` (5 s under --quick): for '
          'each of the four cases a recorder and `composed_loop` (`plant_node`, lockstep at 1 kHz, '
          'and the controller in one process on one executor; `flm table` composes by default), '
          'started paused and resumed once the recorder has matched the '
          "plant's tap (it reads no per-sample topic), then the bag analysed. Per case, from "
          "`flm table`'s own lines on "
          'stderr: sim seconds over the wall seconds it reports for the case (start, run, drain and '
          'stop of the processes), and sim seconds over the wall seconds of its progress bar at the '
          'end of the run (the loop alone, from the resume). One run of the command; an absolute '
          'figure (the issue states it so), with the load average and the share of the '
          "machine's CPU time the hypervisor stole over the command (harness.StealMeter) "
          'beside it. Then the same command with `--no-compose` (a process per node, as `flm run` '
          'and the launch file start a rig), its slowest case reported beside the composed one: '
          'that ratio is the figure that travels between machines; and the composed command once '
          'more with every process pinned to one core (`taskset -c 0`, a stand-in for a machine '
          'half as fast), its slowest case reported. Beside each, in the same run, '
          'the floor that absolute figure has on this machine at this moment: the bare ping-pong '
          "of figure `per_sample_budget` (a JointState each way on rclpy's `EventsExecutor`, no "
          "work of ours, and no third reader: the loop's shape, since the recorder reads the "
          "plant's tap, not the loop's topics), both nodes in one process for the composed "
          'command and in two for the other, 3 windows of 2 s (1 s under --quick) right before '
          'the command and 3 right after it, asleep while it runs; the floor of a case is its sim '
          'seconds over what its wall time would be with the loop at the median ping-pong rate '
          '(a round trip a sample, 1 kHz) and its own time beside the loop (start, drain), and '
          "`loop/pp` the loop's samples/s over that rate.")

_CASE = re.compile(r'\[(\d)/4\] (.+?): ([\d.]+) s of sim in ([\d.]+) s wall')
_BAR = re.compile(r'\[(\d)/4\] [^\[]*\[[#.]+\]\s+([\d.]+)/([\d.]+) s sim\s+([\d.]+) s wall')


def floor_factor(sim: float, wall: float, loop_factor: float, pingpong_rate: float,
                 rate: float = 1000.0) -> tuple[float, float]:
    """A case's time beside its loop (s) and its factor against real time had its loop run at the
    bare ping-pong's rate (one round trip a sample at ``rate`` Hz), that time beside unchanged.

    ``sim`` and ``wall`` are the case's sim and wall seconds, ``loop_factor`` its loop's sim over
    wall seconds.
    """
    beside = wall - sim / loop_factor
    return beside, sim / (sim * rate / pingpong_rate + beside)


def _pingpong_windows(session: PingPongSession, seconds: float, count: int) -> list[float]:
    return [session.window(seconds) for _ in range(count)]


def _table(ctx, out: Path, duration: float, options: list[str], two_process: bool,
           pp_window: float, cpus: str | None = None) -> dict:
    """One ``flm table --ros`` between ping-pong windows; its cases, loops and same-run floor.
    ``cpus``: run the command and every process it starts on these CPUs only (``taskset -c``);
    the ping-pong is not pinned.
    """
    flm = Path(sys.executable).with_name('flm')
    pinned = ['taskset', '-c', cpus] if cpus is not None else []
    session = PingPongSession(two_process, ctx.ros_env(), executor='events', tap=False)
    try:
        rates = _pingpong_windows(session, pp_window, 3)
        load = load_average()
        start = time.monotonic()
        steal = StealMeter()
        done = subprocess.run([*pinned, str(flm), 'table', '--ros', '--out', str(out), '--duration',
                               f'{duration:g}', *options],
                              env=ctx.ros_env(), capture_output=True, text=True, timeout=1800)
        total = time.monotonic() - start
        stolen = steal.share()
        rates += _pingpong_windows(session, pp_window, 3)
    finally:
        session.close()
    if done.returncode != 0:
        raise RuntimeError(f"flm table --ros {' '.join(options)} exited {done.returncode}: "
                           f'{done.stderr[-2000:]}')
    pp_rate = median(rates)
    cases = {int(m[1]): (m[2], float(m[3]), float(m[4])) for m in _CASE.finditer(done.stderr)}
    loops = {}
    for m in _BAR.finditer(done.stderr):
        if float(m[2]) >= float(m[3]):
            loops[int(m[1])] = float(m[2]) / float(m[4])
    result = {'cases': [], 'pp_rate': pp_rate, 'rates': rates, 'load': load, 'steal': stolen,
              'total': total}
    for index in sorted(cases):
        label, sim, wall = cases[index]
        case = {'label': label, 'sim_s': sim, 'wall_s': wall, 'factor': sim / wall,
                'loop_factor': loops.get(index)}
        if case['loop_factor']:
            beside, floor = floor_factor(sim, wall, case['loop_factor'], pp_rate)
            case.update(beside_loop_s=beside, floor_factor=floor,
                        loop_vs_pingpong=1000.0 * case['loop_factor'] / pp_rate)
        result['cases'].append(case)
    shape = 'two processes' if two_process else 'one process'
    where = f' pinned to CPU {cpus}' if cpus is not None else ''
    print(f"   flm table --ros {' '.join(options)}{where}: bare ping-pong ({shape}) {pp_rate:.0f} round "
          'trips/s (median of ' + ', '.join(f'{r:.0f}' for r in rates) + ')')
    for case in result['cases']:
        print(f"   {case['label']}: {_described(case)}")
    print(f'   the whole command: {total:.1f} s wall, load {load:.1f} at its start, '
          f'{100 * stolen:.1f} % of the CPU time stolen by the hypervisor over it')
    return result


def _described(case: dict) -> str:
    loop = case['loop_factor']
    text = (f"{case['sim_s']:g} s of sim in {case['wall_s']:.1f} s wall ({case['factor']:.2f}x real "
            f"time; the loop alone {float('nan') if loop is None else loop:.2f}x")
    if loop:
        text += (f"; {case['beside_loop_s']:.1f} s beside it; at the ping-pong's rate "
                 f"{case['floor_factor']:.2f}x, loop/pp {case['loop_vs_pingpong']:.2f}")
    return text + ')'


def measure(ctx) -> list[Row]:
    duration = 5.0 if ctx.quick else 35.0
    pp_window = 1.0 if ctx.quick else 2.0
    composed = _table(ctx, ctx.scratch / 'make_run', duration, [], False, pp_window)
    separate = _table(ctx, ctx.scratch / 'make_run_separate', duration, ['--no-compose'], True,
                      pp_window)
    pinned = _table(ctx, ctx.scratch / 'make_run_pinned', duration, [], False, pp_window, cpus='0')
    rows = []
    for case in composed['cases']:
        factor = case['factor']
        details = {**case, 'load': composed['load'], 'pingpong_rt_per_s': composed['pp_rate'],
                   'steal': composed['steal']}
        rows.append(Row(f"make run: {case['label']} ({case['sim_s']:g} s, per case)", factor, 1.0,
                        'x real time', factor, GOAL, factor >= 2.0, bound=(
                            f"{_described(case)}, against the one-process ping-pong; the "
                            f"hypervisor stole {100 * composed['steal']:.1f} % of the machine's "
                            f"CPU time over the command, load average {composed['load']:.1f} at "
                            'its start.'),
                        details=details))
    floors = [case['floor_factor'] for case in composed['cases'] if 'floor_factor' in case]
    if floors:
        rows.append(Row(f"make run: the floor, a case at the one-process ping-pong's rate "
                        f'({duration:g} s, same run)', min(floors), 1.0, 'x real time', min(floors),
                        'report', None,
                        details={'pingpong_rt_per_s': composed['pp_rate'],
                                 'pingpong_windows': composed['rates'], 'floor_factors': floors}))
    slow = min(composed['cases'], key=lambda case: case['factor'], default=None)
    if slow is not None and separate['cases']:
        slow_separate = min(separate['cases'], key=lambda case: case['factor'])
        rows.append(Row(f'make run composed against --no-compose (a process per node), the slowest '
                        f'case of each ({duration:g} s, same run)', slow['factor'],
                        slow_separate['factor'], 'x real time',
                        slow['factor'] / slow_separate['factor'], 'report', None, bound=(
                            f"--no-compose: {slow_separate['label']}, {_described(slow_separate)}, "
                            'against the two-process ping-pong; its cases '
                            + ', '.join(f"{case['factor']:.2f}x" for case in separate['cases'])
                            + f"; load average {separate['load']:.1f} at its start. Composed: "
                            f"{slow['label']}, {slow['factor']:.2f}x."),
                        details={'cases': separate['cases'], 'pingpong_rt_per_s':
                                 separate['pp_rate'], 'pingpong_windows': separate['rates'],
                                 'load': separate['load'], 'steal': separate['steal']}))
    if slow is not None and pinned['cases']:
        slow_pinned = min(pinned['cases'], key=lambda case: case['factor'])
        rows.append(Row(f'make run pinned to one core (a machine half as fast), its slowest case '
                        f'({duration:g} s, same run)', slow_pinned['factor'], slow['factor'],
                        'x real time', slow_pinned['factor'] / slow['factor'], 'report', None, bound=(
                            f"`taskset -c 0 flm table --ros`: {slow_pinned['label']}, "
                            f"{slow_pinned['sim_s']:g} s of sim in {slow_pinned['wall_s']:.1f} s wall; "
                            'its cases ' + ', '.join(f"{case['factor']:.2f}x" for case in pinned['cases'])
                            + f"; load average {pinned['load']:.1f} at its start. Unpinned: "
                            f"{slow['label']}, {slow['factor']:.2f}x."),
                        details={'cases': pinned['cases'], 'load': pinned['load'],
                                 'steal': pinned['steal']}))
    return rows
