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
          'each of the four cases a recorder, `plant_node` (lockstep, 1 kHz) and the controller as '
          'separate processes, started paused and resumed once the recorder has matched the '
          "plant's tap (it reads no per-sample topic), then the bag analysed. Per case, from "
          "`flm table`'s own lines on "
          'stderr: sim seconds over the wall seconds it reports for the case (start, run, drain and '
          'stop of the processes), and sim seconds over the wall seconds of its progress bar at the '
          'end of the run (the loop alone, from the resume). One run of the command; an absolute '
          'figure (the issue states it so), with the load average and the share of the '
          "machine's CPU time the hypervisor stole over the command (harness.StealMeter) "
          'beside it. Beside it, in the '
          'same run, the floor that absolute figure has on this machine at this moment: the '
          'bare ping-pong of figure `per_sample_budget` (two processes answering a JointState '
          'each way on rclpy\'s `EventsExecutor`; no work of ours, and no third reader: the '
          "loop's shape, since the recorder reads the plant's tap, not the loop's topics), "
          '3 windows of 2 s (1 s under --quick) right before the command and 3 right after it, '
          'asleep while it runs; the floor of a case is its sim seconds over what its wall time '
          'would be with the loop at the median ping-pong rate (a round trip a sample, 1 kHz) and '
          'its own time beside the loop (start, drain), and `loop/pp` the loop\'s samples/s over '
          'that rate (figure `per_sample_budget` measures it over longer windows).')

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


def measure(ctx) -> list[Row]:
    duration = 5.0 if ctx.quick else 35.0
    pp_window = 1.0 if ctx.quick else 2.0
    out = ctx.scratch / 'make_run'
    flm = Path(sys.executable).with_name('flm')
    session = PingPongSession(True, ctx.ros_env(), executor='events', tap=False)
    try:
        rates = _pingpong_windows(session, pp_window, 3)
        load = load_average()
        start = time.monotonic()
        steal = StealMeter()
        done = subprocess.run([str(flm), 'table', '--ros', '--out', str(out), '--duration', f'{duration:g}'],
                              env=ctx.ros_env(), capture_output=True, text=True, timeout=1800)
        total = time.monotonic() - start
        stolen = steal.share()
        rates += _pingpong_windows(session, pp_window, 3)
    finally:
        session.close()
    if done.returncode != 0:
        raise RuntimeError(f'flm table --ros exited {done.returncode}: {done.stderr[-2000:]}')
    pp_rate = median(rates)
    cases = {int(m[1]): (m[2], float(m[3]), float(m[4])) for m in _CASE.finditer(done.stderr)}
    loop = {}
    for m in _BAR.finditer(done.stderr):
        if float(m[2]) >= float(m[3]):
            loop[int(m[1])] = float(m[2]) / float(m[4])
    print(f'   bare ping-pong: {pp_rate:.0f} round trips/s (median of '
          + ', '.join(f'{r:.0f}' for r in rates) + ')')
    rows = []
    floors = []
    for index in sorted(cases):
        label, sim, wall = cases[index]
        factor = sim / wall
        loop_factor = loop.get(index)
        details = {'wall_s': wall, 'sim_s': sim, 'loop_factor': loop_factor, 'load': load,
                   'pingpong_rt_per_s': pp_rate, 'steal': stolen}
        note = ''
        if loop_factor:
            beside, floor = floor_factor(sim, wall, loop_factor, pp_rate)
            floors.append(floor)
            details.update(beside_loop_s=beside, floor_factor=floor,
                           loop_vs_pingpong=1000.0 * loop_factor / pp_rate)
            note = (f'; {beside:.1f} s beside it; at the ping-pong\'s rate {floor:.2f}x, '
                    f'loop/pp {details["loop_vs_pingpong"]:.2f}')
        print(f'   {label}: {sim:g} s of sim in {wall:.1f} s wall ({factor:.2f}x real time; '
              f'the loop alone {float("nan") if loop_factor is None else loop_factor:.2f}x{note})')
        rows.append(Row(f'make run: {label} ({sim:g} s, per case)', factor, 1.0, 'x real time', factor,
                        GOAL, factor >= 2.0, bound=(
                            f'{sim:g} s of sim in {wall:.1f} s wall, the loop alone '
                            f'{float("nan") if loop_factor is None else loop_factor:.2f}x{note}; '
                            f"the hypervisor stole {100 * stolen:.1f} % of the machine's CPU "
                            f'time over the command, load average {load:.1f} at its start.'),
                        details=details))
    if floors:
        floor = min(floors)
        rows.append(Row(f'make run: the floor, a case at the bare ping-pong\'s rate ({duration:g} s, '
                        'same run)', floor, 1.0, 'x real time', floor, 'report', None,
                        details={'pingpong_rt_per_s': pp_rate, 'pingpong_windows': rates,
                                 'floor_factors': floors}))
    print(f'   the whole command: {total:.1f} s wall, load {load:.1f} at its start, '
          f'{100 * stolen:.1f} % of the CPU time stolen by the hypervisor over it')
    return rows
