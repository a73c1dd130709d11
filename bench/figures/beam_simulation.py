"""Figure: ``flm sim`` on the beam with N = 5 against the lumped model's time (same run).

Issue 26's goal: the beam (2N + 2 = 12 states) costs at most twice the lumped link (4 states).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from bench.harness import Row, interleaved, median, timed

NAME = 'beam_simulation'
TITLE = 'flm sim, beam N = 5 vs lumped (I-SMC, disturbance, 35 s, 1 kHz)'
GOAL = '<= 2x the lumped time'
BEAM = {'link_model': 'beam', 'link_modes': 5, 'modal_damping': 0.02}
METHOD = ('Wall time of `flm_core.simulation.simulate` (what `flm sim` runs) for I-SMC with eq 27\'s '
          'disturbance over 35 s at 1 kHz, on the lumped link and on the beam with N = 5 modes and '
          'zeta = 0.02 (the same law, reference and sensors: only link_model differs), alternating '
          'repeat by repeat so both see the same load; then one `flm sim` console-script run of each '
          '(process start and imports included, which both pay alike). Ratio: beam time / lumped '
          'time; the goal is at most 2.')


def _console(duration: float, beam: bool) -> float:
    flm = Path(sys.executable).parent / 'flm'
    argv = [str(flm), 'sim', '--controller', 'ismc', '--disturbance', '--duration', f'{duration:g}',
            '--json']
    if beam:
        argv += [item for name, value in BEAM.items() for item in ('--set', f'{name}={value}')]
    done = timed(lambda: subprocess.run(argv, capture_output=True, text=True, check=True,
                                        env={**os.environ, 'OPENBLAS_NUM_THREADS': '1'}))
    return done.wall


def measure(ctx) -> list[Row]:
    from flm_core.simulation import simulate

    duration = 5.0 if ctx.quick else 35.0

    def run(plant):
        return lambda: simulate('ismc', {'disturbance.enabled': True, 'duration': duration, **plant})

    lumped, beam = interleaved(ctx.repeats, run({}), run(BEAM))
    lumped_s = median(t.wall for t in lumped)
    beam_s = median(t.wall for t in beam)
    ratio = median(b.wall / a.wall for a, b in zip(lumped, beam))
    console_lumped, console_beam = _console(duration, False), _console(duration, True)
    console_ratio = console_beam / console_lumped
    load = os.getloadavg()
    details = {'duration_s': duration, 'lumped_wall_s': [t.wall for t in lumped],
               'beam_wall_s': [t.wall for t in beam], 'ratio_beam_over_lumped': ratio,
               'console_wall_s': {'lumped': console_lumped, 'beam': console_beam,
                                  'ratio': console_ratio},
               'load_average': list(load)}
    print(f'   {duration:g} s: lumped {lumped_s:.3f} s, beam N=5 {beam_s:.3f} s, ratio {ratio:.2f}x; '
          f'flm sim {console_lumped:.2f} s vs {console_beam:.2f} s ({console_ratio:.2f}x); '
          f'load {load[0]:.1f}')
    bound = (f'The beam steps a 12-state exact ZOH map where the lumped link steps 4 x 4: one '
             f'generated Python expression of 144 float multiply-adds per sample instead of 16 '
             f'(`flm_core.backend.ordered_rows`, written out in a fixed order so that a single run, a '
             f'batch and the node give the same bits), which is what the extra time is; the law, '
             f'reference and sensors are the same. Simulation time: lumped {lumped_s:.3f} s, beam '
             f'{beam_s:.3f} s ({ratio:.2f}x). `flm sim` through the console script: '
             f'{console_lumped:.2f} s lumped, {console_beam:.2f} s beam ({console_ratio:.2f}x). '
             f'Load average {load[0]:.1f} during the run.')
    # Row.ratio is oriented larger-is-better: lumped / beam; the goal is beam <= 2 x lumped.
    return [Row(TITLE, beam_s, lumped_s, 's', lumped_s / beam_s, GOAL,
                ratio <= 2.0 and console_ratio <= 2.0, bound, details)]
