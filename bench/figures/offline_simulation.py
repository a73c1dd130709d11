"""Figure 1: the four Table 3 cases, our simulator against a plain solve_ivp loop (same run)."""

from __future__ import annotations

from bench.baselines.solve_ivp_sim import ATOL, RTOL, simulate_case
from bench.harness import Row, interleaved, median, timed

NAME = 'offline_simulation'
TITLE = 'Offline simulation, Table 3 (4 cases)'
GOAL = '>= 20x faster, RMS within 1e-4'
CASES = (('csmc', False), ('csmc', True), ('ismc', False), ('ismc', True))
METHOD = ('Wall time of the four cases (C-SMC, I-SMC, without and with the eq 27 disturbance; '
          'K = 5, lambda = 2, exponent 0.5, x0 = [0.1, 0, 0, 0], 1 kHz) with '
          '`flm_core.simulation.simulate` against `bench/baselines/solve_ivp_sim.py`: the same '
          'sampled-data loop, the controller written out and `solve_ivp` (RK45, '
          f'rtol {RTOL:g}, atol {ATOL:g}) integrating `flm_core.model.dynamics` over each 1 ms '
          'sample with the voltage held. The timed repeats run the first 5 s of each case (2 s '
          'under --quick), ours and the baseline alternating, repeat by repeat: the baseline '
          'over the full 30 s takes about a minute per repeat on an idle machine, five of them '
          'alone would take a third of the suite\'s 15 minutes. The full 30 s horizon (5 s under '
          '--quick) runs once each, after the repeats, for the RMS agreement of Table 3; its '
          'own time ratio is reported beside the repeats\'.')


def measure(ctx) -> list[Row]:
    from flm_core.references import make_reference
    from flm_core.simulation import simulate

    duration = 5.0 if ctx.quick else 30.0
    timed_horizon = 2.0 if ctx.quick else 5.0

    def ours(horizon):
        return lambda: [simulate(c, {'disturbance.enabled': d, 'duration': horizon}
                                 ).metrics['rms_error'] for c, d in CASES]

    def baseline(horizon):
        return lambda: [simulate_case(c, d, horizon) for c, d in CASES]

    mine, theirs = interleaved(ctx.repeats, ours(timed_horizon), baseline(timed_horizon))
    full_ours, full_base = timed(ours(duration)), timed(baseline(duration))
    rms_ours, rms_base = full_ours.value, full_base.value
    worst = max(abs(a - b) for a, b in zip(rms_ours, rms_base))
    ours_s = median(t.wall for t in mine)
    base_s = median(t.wall for t in theirs)
    ratio = median(b.wall / a.wall for a, b in zip(mine, theirs))
    full_ratio = full_base.wall / full_ours.wall
    cases = [f"{c}{'+d' if d else ''}" for c, d in CASES]
    details = {
        'duration_s': duration, 'timed_horizon_s': timed_horizon, 'cases': cases,
        'ours_wall_s': [t.wall for t in mine], 'ours_cpu_s': [t.cpu for t in mine],
        'baseline_wall_s': [t.wall for t in theirs], 'baseline_cpu_s': [t.cpu for t in theirs],
        'full_horizon_wall_s': {'ours': full_ours.wall, 'baseline': full_base.wall,
                                'ratio': full_ratio},
        'rms_ours': rms_ours, 'rms_baseline': rms_base, 'max_rms_difference': worst,
        'steps_per_second_ours': len(CASES) * timed_horizon * 1000.0 / ours_s,
    }
    print(f'   {timed_horizon:g} s horizon: ours {ours_s:.3f} s, solve_ivp {base_s:.3f} s, '
          f'ratio {ratio:.1f}x')
    print(f'   {duration:g} s: ours {full_ours.wall:8.3f} s  RMS ' + '  '.join(f'{v:.6f}' for v in rms_ours))
    print(f'   {duration:g} s: solve_ivp {full_base.wall:8.3f} s  RMS '
          + '  '.join(f'{v:.6f}' for v in rms_base))
    print(f'   full-horizon ratio {full_ratio:.1f}x, largest RMS difference {worst:.2e}')
    samples = len(CASES) * timed_horizon * 1000.0
    us_per_sample = ours_s / samples * 1e6
    reference = make_reference({})
    times = [k * 1e-3 for k in range(int(duration * 1000))]
    ref_us = median(timed(lambda: [reference(t) for t in times]).wall
                    for _ in range(3)) / len(times) * 1e6
    details['reference_us_per_sample'] = ref_us
    bound = (f'Ours: {us_per_sample:.1f} us per sample, all of it the Python interpreter running one '
             'sample of the law and the plant on floats: the one definition the nodes and the batch '
             'run too (`SlidingModeController.step` and `FlexibleLinkPlant.step` with the float '
             'backend of `flm_core.backend`; the exact ZOH map `flm_core.stepper.zoh_map` is a 4 x 4 '
             'multiply-add, the disturbance term is precomputed for the run), about 15 Python calls '
             f'per sample; calling the reference generator alone takes {ref_us:.1f} us of it. Set-up (the '
             'matrix exponential, settings validation) is under 5 %. The baseline pays one '
             '`solve_ivp` call per sample (about 8 right-hand-side evaluations plus the solver set-up). '
             f'Over the full {duration:g} s, once: ours {full_ours.wall:.2f} s, solve_ivp '
             f'{full_base.wall:.1f} s, {full_ratio:.1f}x. '
             f'RMS difference between the two over {duration:g} s: {worst:.1e} rad (goal 1e-4).')
    title = f'{TITLE[:-1]}, {timed_horizon:g} s timed, RMS over {duration:g} s)'
    return [Row(title, ours_s, base_s, 's', ratio, GOAL,
                ratio >= 20.0 and full_ratio >= 20.0 and worst < 1e-4, bound, details)]
