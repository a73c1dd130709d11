"""Figure 2: ``flm sweep`` (1000 plants, 20 s at 1 kHz, vectorized) against looping simulate()."""

from __future__ import annotations

import numpy as np

from bench.harness import Row, interleaved, median

NAME = 'batch_sweep'
TITLE = 'Batch robustness sweep, 1000 runs x 20 s'
GOAL = '1000 runs <= 10 s'
METHOD = ('Wall time of `flm_core.sweep.sweep("ismc", runs=1000, uncertainty=0.2, seed=0)` over '
          '20 s at 1 kHz (what `flm sweep --runs 1000 --duration 20` runs, without printing) against '
          'looping the single-run `simulate` over the same parameter sets. The loop is timed on its '
          'first 10 runs and extrapolated to 1000 (the full loop would take minutes); the looped runs '
          "are also checked against the batch's (the same numbers, to rounding of the sums).")


def measure(ctx) -> list[Row]:
    from flm_core.simulation import simulate
    from flm_core.sweep import MODEL_PARAMETERS, draw_factors, sweep

    runs, duration, looped = (200, 5.0, 4) if ctx.quick else (1000, 20.0, 10)
    factors = draw_factors(runs, 0.2, seed=0)
    settings = {'duration': duration}

    def ours():
        return sweep('ismc', runs, 0.2, 0, settings)

    def baseline():
        return [simulate('ismc', {**settings, **{f'uncertainty.{n}': float(v)
                                                 for n, v in zip(MODEL_PARAMETERS, factors[i])}}
                         ).metrics['rms_error'] for i in range(looped)]

    mine, theirs = interleaved(ctx.repeats, ours, baseline)
    batch_rms = mine[0].value.batch.metrics['rms_error'][:looped]
    agreement = float(np.max(np.abs(batch_rms - np.array(theirs[0].value)) / np.abs(batch_rms)))
    ours_s = median(t.wall for t in mine)
    per_run = [t.wall / looped for t in theirs]
    base_s = median(per_run) * runs
    ratio = median(b.wall / looped * runs / a.wall for a, b in zip(mine, theirs))
    summary = mine[0].value.summary['rms_error']
    batch = mine[0].value.batch
    failed = batch.metrics['rms_error'] > 0.05
    unstable = float(np.mean(failed))
    # input gain C = eta_m eta_g k_t k_g / (j_eq r_m) of each run, relative to nominal
    f = dict(zip(batch.names, batch.factors.T))
    gain = f['eta_m'] * f['eta_g'] * f['k_t'] * f['k_g'] / (f['j_eq'] * f['r_m'])
    gain_failed = float(np.median(gain[failed])) if failed.any() else float('nan')
    gain_ok = float(np.median(gain[~failed])) if (~failed).any() else float('nan')
    cpu = median(t.cpu for t in mine)
    details = {
        'runs': runs, 'duration_s': duration, 'looped_runs_timed': looped,
        'ours_wall_s': [t.wall for t in mine], 'ours_cpu_s': [t.cpu for t in mine],
        'loop_wall_s_per_run': per_run, 'baseline_extrapolated_s': base_s,
        'rms_error_distribution': summary, 'fraction_rms_above_0.05': unstable,
        'looped_vs_batch_rms_relative_difference': agreement,
        'matvec_grouping': batch.matvec,
        'median_input_gain_ratio_failed_vs_ok': [gain_failed, gain_ok],
    }
    print(f'   batch {ours_s:.2f} s wall ({cpu:.2f} s CPU); loop {median(per_run):.3f} s/run -> '
          f'{base_s:.0f} s for {runs} (extrapolated); ratio {ratio:.1f}x; looped runs agree to '
          f'{agreement:.1e}')
    bound = (f'Ours: {ours_s / (runs * duration * 1000.0) * 1e9:.0f} ns per run-sample '
             f'({cpu:.1f} s of CPU for the {ours_s:.1f} s of wall time). The Python loop is over '
             f'samples only; each sample is ~70 numpy operations on arrays of {runs} (the law and '
             'the plant of `flm sim`, the same expressions on the array backend of `flm_core.backend`), '
             'so per-call overhead and memory traffic bound it, not arithmetic. The largest single '
             'item is |s|^0.5: it must be the C library pow bit for bit (`flm_core.backend.libm_power`: '
             'correctly rounded sqrt, plus pow for the ~10 % of elements near a rounding midpoint). '
             'The baseline is bounded by the per-sample Python work of one run at a time '
             f'({median(per_run) / duration / 1000.0 * 1e6:.1f} us per sample). The sweep itself: '
             f"I-SMC rms_error p50 {summary['p50']:.4f}, p95 {summary['p95']:.3g}, max "
             f"{summary['max']:.3g} rad; {100 * unstable:.0f} % of the +/-20 % plants end above "
             f'0.05 rad: their input gain C is a median {gain_failed:.2f}x nominal, against '
             f'{gain_ok:.2f}x for the others.')
    return [Row(TITLE, ours_s, base_s, 's', ratio, GOAL, ours_s <= 10.0, bound, details)]
