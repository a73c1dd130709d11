"""The offline simulator's bookkeeping and the metrics, against independent computations."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flm_core.metrics import METRIC_NAMES, compute_metrics
from flm_core.model import FlexibleLinkParameters, coefficients
from flm_core.simulation import PAPER_CASES, simulate
from flm_core.stepper import PAPER_DISTURBANCE, ZeroOrderHoldStepper


def test_metric_names_are_the_issue_names():
    assert list(METRIC_NAMES) == ['rms_error', 'max_abs_error', 'peak_voltage', 'peak_deflection',
                                  'rms_voltage', 'chattering']


def test_metrics_of_hand_made_signals():
    time = np.arange(4) * 0.5
    metrics = compute_metrics(time, [1.0, -1.0, 1.0, -3.0], [0.0, 2.0, 0.0, -1.0], [0.1, -0.4, 0.0, 0.2])
    assert_allclose(metrics['rms_error'], math.sqrt(12.0 / 4.0), rtol=1e-15)
    assert metrics['max_abs_error'] == 3.0
    assert metrics['peak_voltage'] == 2.0
    assert metrics['peak_deflection'] == 0.4
    assert_allclose(metrics['rms_voltage'], math.sqrt(5.0 / 4.0), rtol=1e-15)
    # sum |du| = 2 + 2 + 1 = 5 over the horizon of 4 samples of 0.5 s.
    assert_allclose(metrics['chattering'], 5.0 / 2.0, rtol=1e-15)


@pytest.mark.parametrize('args,match', [
    (([], [], [], []), 'no samples'),
    (([0.0, 1.0], [0.0], [0.0, 0.0], [0.0, 0.0]), 'error has shape'),
], ids=['empty', 'shape'])
def test_metrics_refuse_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        compute_metrics(*args)


def test_result_samples_cover_the_horizon_and_are_consistent():
    result = simulate('ismc', {'duration': 2.0, 'rate': 500.0, 'disturbance.enabled': True})
    assert result.time.shape == (1000,)
    assert_allclose(result.time, np.arange(1000) / 500.0, rtol=0, atol=1e-12)
    assert_allclose(result.states[0], [0.1, 0.0, 0.0, 0.0], rtol=0, atol=0)
    assert_allclose(result.error, result.states[:, 0] - result.reference[:, 0], rtol=0, atol=0)
    stepper = ZeroOrderHoldStepper(FlexibleLinkParameters(), 1 / 500.0, PAPER_DISTURBANCE)
    last = stepper.step(result.states[-1], result.voltage[-1], result.time[-1])
    assert_allclose(result.final_state, last, rtol=1e-12, atol=1e-14)
    assert result.metrics == compute_metrics(result.time, result.error, result.voltage,
                                             result.states[:, 1])


def independent_loop(kind: str, disturbance: bool, duration: float) -> float:
    """The paper's case written out from eqs 23/26 and the ZOH map alone: RMS of theta - y_d."""
    a, b, c, _ = coefficients(FlexibleLinkParameters())
    dt = 1e-3
    stepper = ZeroOrderHoldStepper(FlexibleLinkParameters(), dt, PAPER_DISTURBANCE if disturbance else None)
    x = np.array([0.1, 0.0, 0.0, 0.0])
    integral, last, total = 0.0, None, 0.0
    steps = int(round(duration / dt))
    for k in range(steps):
        t = k * dt
        y = 0.3 * math.sin(0.5 * t) + 0.2 * math.cos(0.5 * t)
        dy = 0.15 * math.cos(0.5 * t) - 0.1 * math.sin(0.5 * t)
        e, de = x[0] - y, x[2] - dy
        if last is not None:
            integral += 0.5 * dt * (e + last)
        last = e
        if kind == 'csmc':
            s, feedback = de + 2.0 * e, -2.0 * de
        else:
            s, feedback = de + 4.0 * e + 4.0 * integral, -4.0 * de - 4.0 * e
        u = (-a * x[1] + b * x[2] - 0.25 * y + feedback - 5.0 * math.sqrt(abs(s)) * math.copysign(1, s)) / c
        total += e * e
        x = stepper.step(x, u, t)
    return math.sqrt(total / steps)


@pytest.mark.parametrize('kind,disturbance,_paper', PAPER_CASES,
                         ids=[f"{c}-{'dist' if d else 'plain'}" for c, d, _ in PAPER_CASES])
def test_simulate_matches_an_independent_loop(kind, disturbance, _paper):
    result = simulate(kind, {'disturbance.enabled': disturbance, 'duration': 5.0})
    assert_allclose(result.metrics['rms_error'], independent_loop(kind, disturbance, 5.0), rtol=1e-7)
