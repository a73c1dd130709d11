"""Figure: `make run`, the main job: the four paper cases through the ROS graph, each against real time."""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

from bench.harness import Row, load_average

NAME = 'make_run'
TITLE = "make run: the four cases' speed against real time"
GOAL = 'each case >= 2x real time (issue 24)'
METHOD = ('What `make run` runs, `flm table --ros --out DIR --duration 35` (5 s under --quick): for '
          'each of the four cases a recorder, `plant_node` (lockstep, 1 kHz) and the controller as '
          'separate processes, started paused and resumed once the recorder has matched every '
          'per-sample topic, then the bag analysed. Per case, from `flm table`\'s own lines on '
          'stderr: sim seconds over the wall seconds it reports for the case (start, run, drain and '
          'stop of the processes), and sim seconds over the wall seconds of its progress bar at the '
          'end of the run (the loop alone, from the resume). One run of the command; an absolute '
          'figure (the issue states it so), with the load average beside it.')

_CASE = re.compile(r'\[(\d)/4\] (.+?): ([\d.]+) s of sim in ([\d.]+) s wall')
_BAR = re.compile(r'\[(\d)/4\] [^\[]*\[[#.]+\]\s+([\d.]+)/([\d.]+) s sim\s+([\d.]+) s wall')


def measure(ctx) -> list[Row]:
    duration = 5.0 if ctx.quick else 35.0
    out = ctx.scratch / 'make_run'
    flm = Path(sys.executable).with_name('flm')
    load = load_average()
    start = time.monotonic()
    done = subprocess.run([str(flm), 'table', '--ros', '--out', str(out), '--duration', f'{duration:g}'],
                          env=ctx.ros_env(), capture_output=True, text=True, timeout=1800)
    total = time.monotonic() - start
    if done.returncode != 0:
        raise RuntimeError(f'flm table --ros exited {done.returncode}: {done.stderr[-2000:]}')
    cases = {int(m[1]): (m[2], float(m[3]), float(m[4])) for m in _CASE.finditer(done.stderr)}
    loop = {}
    for m in _BAR.finditer(done.stderr):
        if float(m[2]) >= float(m[3]):
            loop[int(m[1])] = float(m[2]) / float(m[4])
    rows = []
    for index in sorted(cases):
        label, sim, wall = cases[index]
        factor = sim / wall
        print(f'   {label}: {sim:g} s of sim in {wall:.1f} s wall ({factor:.2f}x real time; '
              f'the loop alone {loop.get(index, float("nan")):.2f}x)')
        rows.append(Row(f'make run: {label} ({sim:g} s, per case)', factor, 1.0, 'x real time', factor,
                        GOAL, factor >= 2.0,
                        details={'wall_s': wall, 'sim_s': sim, 'loop_factor': loop.get(index),
                                 'load': load}))
    print(f'   the whole command: {total:.1f} s wall, load {load:.1f} at its start')
    return rows
