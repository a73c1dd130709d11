"""Figure 1: the four Table 3 cases, our simulator against a plain solve_ivp loop (same run)."""

from __future__ import annotations

from bench.baselines.solve_ivp_sim import ATOL, RTOL, simulate_case
from bench.harness import Row, interleaved, median, timed

NAME = 'offline_simulation'
TITLE = 'Offline simulation, Table 3 (4 cases)'
GOAL = '>= 20x faster, RMS within 1e-4'
CASES = (('csmc', False), ('csmc', True), ('ismc', False), ('ismc', True))
METHOD = ('Wall time of the four cases (C-SMC, I-SMC, without and with the eq 27 disturbance; '
          'K = 5, lambda = 2, exponent 0.5, x0 = [0.1, 0, 0, 0], 1 kHz, 30 s) with '
          '`flm_bringup.simulation.simulate` against `bench/baselines/solve_ivp_sim.py`: the same '
          'sampled-data loop, the controller written out and `solve_ivp` (RK45, '
          f'rtol {RTOL:g}, atol {ATOL:g}) integrating `flm_plant.model.dynamics` over each 1 ms '
          'sample with the voltage held. Ours and the baseline alternate, repeat by repeat.')


def measure(ctx) -> list[Row]:
    from flm_bringup.simulation import simulate
    from flm_controller.references import make_reference

    duration = 5.0 if ctx.quick else 30.0

    def ours():
        return [simulate(c, {'disturbance.enabled': d, 'duration': duration}).metrics['rms_error']
                for c, d in CASES]

    def baseline():
        return [simulate_case(c, d, duration) for c, d in CASES]

    mine, theirs = interleaved(ctx.repeats, ours, baseline)
    rms_ours, rms_base = mine[0].value, theirs[0].value
    worst = max(abs(a - b) for a, b in zip(rms_ours, rms_base))
    ours_s = median(t.wall for t in mine)
    base_s = median(t.wall for t in theirs)
    ratio = median(b.wall / a.wall for a, b in zip(mine, theirs))
    cases = [f"{c}{'+d' if d else ''}" for c, d in CASES]
    details = {
        'duration_s': duration, 'cases': cases,
        'ours_wall_s': [t.wall for t in mine], 'ours_cpu_s': [t.cpu for t in mine],
        'baseline_wall_s': [t.wall for t in theirs], 'baseline_cpu_s': [t.cpu for t in theirs],
        'rms_ours': rms_ours, 'rms_baseline': rms_base, 'max_rms_difference': worst,
        'steps_per_second_ours': len(CASES) * duration * 1000.0 / ours_s,
    }
    print(f'   ours     {ours_s:8.3f} s  RMS ' + '  '.join(f'{v:.6f}' for v in rms_ours))
    print(f'   solve_ivp{base_s:8.3f} s  RMS ' + '  '.join(f'{v:.6f}' for v in rms_base))
    print(f'   ratio {ratio:.1f}x, largest RMS difference {worst:.2e}')
    samples = len(CASES) * duration * 1000.0
    us_per_sample = ours_s / samples * 1e6
    reference = make_reference({})
    times = [k * 1e-3 for k in range(int(duration * 1000))]
    ref_us = median(timed(lambda: [reference(t) for t in times]).wall
                    for _ in range(3)) / len(times) * 1e6
    details['reference_us_per_sample'] = ref_us
    bound = (f'Ours: {us_per_sample:.1f} us per sample, all of it the Python interpreter running one '
             'sample of the law and the plant on floats (`flm_bringup.sweep.fast_closed_loop`: the '
             'exact ZOH map is a 4 x 4 multiply-add, the disturbance term is precomputed for the '
             f'run); calling the reference generator alone takes {ref_us:.1f} us of it. Set-up (the '
             'matrix exponential, settings validation) is under 5 %. The baseline pays one '
             '`solve_ivp` call per sample (about 8 right-hand-side evaluations plus the solver set-up). '
             f'RMS difference between the two: {worst:.1e} rad (goal 1e-4).')
    return [Row(TITLE, ours_s, base_s, 's', ratio, GOAL, ratio >= 20.0 and worst < 1e-4, bound, details)]
