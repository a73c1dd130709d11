"""Exact zero-order-hold stepping against a fine reference integration, and its linearity."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from flm_core.errors import FlmParameterError
from flm_core.model import FlexibleLinkParameters, dynamics
from flm_core.stepper import PAPER_DISTURBANCE, SinusoidalDisturbance, ZeroOrderHoldStepper

SETTINGS = settings(deadline=None, database=None, max_examples=50)
finite = st.floats(-5.0, 5.0, allow_nan=False)
vectors = st.lists(finite, min_size=4, max_size=4).map(np.array)

#: A disturbance exercising every exosystem path: bias, different frequencies, phases, zero frequency.
MIXED = SinusoidalDisturbance(amplitude=(0.02, -0.05, 0.3, 0.1), frequency=(1.0, 3.0, 0.0, 7.5),
                              phase=(0.0, 0.5, 1.0, -2.0), bias=(0.001, 0.0, -0.2, 0.05))
DT = 0.02
HORIZON = 10.0
LINEAR = ZeroOrderHoldStepper(FlexibleLinkParameters(), 1e-3)


def held_voltage(k: int) -> float:
    """A varied sequence of held voltages (deterministic): the ZOH input of sample k."""
    t = k * DT
    return 0.8 * math.sin(0.7 * t) + 0.3 * math.sin(5.0 * t + 1.0) + (0.2 if k % 7 == 0 else 0.0)


def reference_run(params, disturbance, x0):
    """solve_ivp (rtol 1e-12) over each sample with the voltage held; states at the sample times."""
    x = np.array(x0, dtype=float)
    out = [x]
    for k in range(int(round(HORIZON / DT))):
        u = held_voltage(k)
        sol = solve_ivp(dynamics, (k * DT, (k + 1) * DT), x, method='DOP853', rtol=1e-12, atol=1e-13,
                        args=(u, params, disturbance))
        x = sol.y[:, -1]
        out.append(x)
    return np.array(out)


@pytest.mark.parametrize('disturbance', [None, PAPER_DISTURBANCE, MIXED],
                         ids=['none', 'eq27', 'mixed'])
def test_zoh_matches_fine_integration_over_10_s(disturbance):
    params = FlexibleLinkParameters()
    x0 = [0.1, 0.01, -0.2, 0.3]
    expected = reference_run(params, disturbance, x0)
    stepper = ZeroOrderHoldStepper(params, DT, disturbance)
    steps = expected.shape[0] - 1
    x = np.array(x0)
    got = [x]
    for k in range(steps):
        x = stepper.step(x, held_voltage(k), k * DT)
        got.append(x)
    got = np.array(got)
    assert np.max(np.abs(got - expected)) < 1e-9
    # The vectorized increments give the same run as step().
    increments = stepper.disturbance_increment(np.arange(steps) * DT)
    x = np.array(x0)
    for k in range(steps):
        x = stepper.phi @ x + stepper.gamma * held_voltage(k) + increments[k]
    assert_allclose(x, got[-1], rtol=0, atol=1e-12)


@SETTINGS
@given(x1=vectors, x2=vectors, u1=finite, u2=finite, a=finite, b=finite)
def test_step_is_linear_in_state_and_input(x1, x2, u1, u2, a, b):
    stepper = LINEAR
    combined = stepper.step(a * x1 + b * x2, a * u1 + b * u2)
    assert_allclose(combined, a * stepper.step(x1, u1) + b * stepper.step(x2, u2),
                    rtol=1e-10, atol=1e-10)


@settings(deadline=None, database=None, max_examples=25)
@given(x=vectors, u=finite, t=st.floats(0.0, 1.0e3), dt=st.floats(1e-4, 0.1))
def test_disturbance_response_is_additive(x, u, t, dt):
    """With the disturbance the map is affine: step(x, u, t) = step_free(x, u) + step(0, 0, t)."""
    params = FlexibleLinkParameters()
    free = ZeroOrderHoldStepper(params, dt)
    disturbed = ZeroOrderHoldStepper(params, dt, MIXED)
    assert_allclose(disturbed.step(x, u, t), free.step(x, u) + disturbed.step(np.zeros(4), 0.0, t),
                    rtol=1e-10, atol=1e-12)
    assert_allclose(disturbed.step(np.zeros(4), 0.0, t), disturbed.disturbance_increment(t),
                    rtol=0, atol=1e-15)


def test_zero_hold_of_a_constant_voltage_composes():
    """Two half samples equal one whole sample (the map is the exact flow, not an approximation)."""
    params = FlexibleLinkParameters()
    whole = ZeroOrderHoldStepper(params, 2e-3, PAPER_DISTURBANCE)
    half = ZeroOrderHoldStepper(params, 1e-3, PAPER_DISTURBANCE)
    x = np.array([0.1, 0.02, -0.3, 0.4])
    t = 12.345
    assert_allclose(whole.step(x, 0.7, t), half.step(half.step(x, 0.7, t), 0.7, t + 1e-3),
                    rtol=1e-12, atol=1e-14)


@SETTINGS
@given(t=st.floats(0.0, 1.0e3))
def test_exosystem_generates_the_disturbance(t):
    emat, smat = MIXED.exosystem()
    w = MIXED.exogenous(t)
    assert_allclose(emat @ w, MIXED.value(t), rtol=1e-12, atol=1e-12)
    h = 1e-6
    derivative = (MIXED.exogenous(t + h) - MIXED.exogenous(t - h)) / (2 * h)
    assert_allclose(derivative, smat @ w, atol=1e-6)


def test_paper_disturbance_is_eq_27():
    assert_allclose(PAPER_DISTURBANCE.value(1.3), [0.02 * math.sin(1.3)] * 4, rtol=1e-15)


@pytest.mark.parametrize('dt', [0.0, -1e-3, float('nan'), float('inf')], ids=['zero', 'neg', 'nan', 'inf'])
def test_stepper_rejects_bad_sample_time(dt):
    with pytest.raises(ValueError, match="'dt'"):
        ZeroOrderHoldStepper(FlexibleLinkParameters(), dt)


@pytest.mark.parametrize('field,value', [
    ('amplitude', (0.1, 0.1, 0.1)),
    ('frequency', (1.0, 1.0, float('nan'), 1.0)),
    ('phase', (0.0, 0.0, float('inf'), 0.0)),
    ('frequency', (-1.0, 1.0, 1.0, 1.0)),
], ids=['length', 'nan', 'inf', 'range'])
def test_disturbance_rejects_bad_vectors_naming_them(field, value):
    with pytest.raises(FlmParameterError, match=rf"'disturbance\.{field}'"):
        SinusoidalDisturbance(**{field: value})
