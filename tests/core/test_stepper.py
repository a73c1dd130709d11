"""Exact zero-order-hold stepping against a fine reference integration, and its linearity, for the
lumped model and models of any size (the fixed summation orders of zoh_map and zoh_map_n)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from modal_models import oscillator_link_model
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from flm_core.backend import halving_tree, ordered_dot, ordered_matvec, ordered_rows
from flm_core.errors import FlmParameterError
from flm_core.link_model import lumped_link_model
from flm_core.model import FlexibleLinkParameters, dynamics
from flm_core.stepper import (
    PAPER_DISTURBANCE,
    SinusoidalDisturbance,
    ZeroOrderHoldStepper,
    zoh_map_n,
    zoh_matrices,
)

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


# ------------------------------------------------------------------------------ models of any size
MODELS = {'lumped': lambda p: lumped_link_model(p), '6-state': lambda p: oscillator_link_model(p, 1),
          '8-state': lambda p: oscillator_link_model(p, 2)}


def model_dynamics(t, x, u, model, disturbance):
    """``A x + B u + G d(t)`` of a LinkModel, for solve_ivp."""
    dx = model.amat @ x + model.bvec * u
    if disturbance is not None:
        dx = dx + model.disturbance_map @ disturbance.value(t)
    return dx


@pytest.mark.parametrize('disturbance', [None, MIXED], ids=['none', 'mixed'])
@pytest.mark.parametrize('name', MODELS, ids=MODELS.keys())
def test_n_state_zoh_matches_expm_and_fine_integration(name, disturbance):
    """The augmented (n + 1 + 9) expm is the exact flow: phi, gamma from scipy's expm of
    [[A, B], [0, 0]] alone, and 10 s of held voltages against solve_ivp (rtol 1e-12)."""
    model = MODELS[name](FlexibleLinkParameters())
    n = model.n_states
    stepper = ZeroOrderHoldStepper(model, DT, disturbance)
    small = np.zeros((n + 1, n + 1))
    small[:n, :n], small[:n, n] = model.amat, model.bvec
    transfer = expm(small * DT)
    assert_allclose(stepper.phi, transfer[:n, :n], rtol=0, atol=1e-13 * np.abs(transfer).max())
    assert_allclose(stepper.gamma, transfer[:n, n], rtol=1e-12, atol=1e-18)
    x0 = model.initial_state([0.1, 0.01, -0.2, 0.3])
    x0[n - 2:] += 0.001 * (n > 4)                   # start the extra oscillators moving
    x = expected = x0.copy()
    worst = 0.0
    for k in range(int(round(HORIZON / DT))):
        u = held_voltage(k)
        expected = solve_ivp(model_dynamics, (k * DT, (k + 1) * DT), expected, method='DOP853',
                             rtol=1e-12, atol=1e-13, args=(u, model, disturbance)).y[:, -1]
        x = stepper.step(x, u, k * DT)
        worst = max(worst, np.max(np.abs(x - expected)))
    assert worst < 1e-9
    assert x.shape == (n,)


@pytest.mark.parametrize('extra', [1, 2], ids=['6-state', '8-state'])
def test_n_state_disturbance_response_is_additive(extra):
    model = oscillator_link_model(FlexibleLinkParameters(), extra)
    free = ZeroOrderHoldStepper(model, 1e-3)
    disturbed = ZeroOrderHoldStepper(model, 1e-3, MIXED)
    x = np.linspace(-0.3, 0.4, model.n_states)
    for t in (0.0, 1.234, 987.6):
        assert_allclose(disturbed.step(x, 0.7, t),
                        free.step(x, 0.7) + disturbed.step(np.zeros(model.n_states), 0.0, t),
                        rtol=1e-10, atol=1e-12)
        assert_allclose(disturbed.step(np.zeros(model.n_states), 0.0, t),
                        disturbed.disturbance_increment(t), rtol=0, atol=1e-15)
    assert disturbed.disturbance_increment(np.arange(5) * 1e-3).shape == (5, model.n_states)


def test_lumped_model_and_parameters_give_the_same_stepper():
    """Parameters stand for their lumped model: the same matrices to the last bit."""
    params = FlexibleLinkParameters(k_stiff=1.7)
    by_params = ZeroOrderHoldStepper(params, 1e-3, MIXED)
    by_model = ZeroOrderHoldStepper(lumped_link_model(params), 1e-3, MIXED)
    for name in ('phi', 'gamma', 'psi'):
        np.testing.assert_array_equal(getattr(by_model, name), getattr(by_params, name))
    assert by_params.params is params and by_model.params is None


def test_zoh_map_n_is_zoh_map_for_four_states():
    """The order of any size, on four states, is zoh_map's: the 4-state map is its unrolled form."""
    assert halving_tree(4) == ((0, 2), (1, 3))
    rng = np.random.default_rng(4)
    stepper = ZeroOrderHoldStepper(FlexibleLinkParameters(), 1e-3)
    for v in rng.standard_normal((200, 4)) * 10.0 ** rng.uniform(-6, 1, (200, 4)):
        u, increment = float(rng.normal()), (rng.normal(size=4) * 1e-5).tolist()
        floats = stepper.step_values(v.tolist(), u, increment)
        rows = [zoh_map_n(row, g, v.tolist(), u, i)
                for row, g, i in zip(stepper.phi.tolist(), stepper.gamma.tolist(), increment)]
        assert rows == list(floats)
        columns = [stepper.phi[:, j] for j in range(4)]
        assert zoh_map_n(columns, stepper.gamma, v, u, np.array(increment)).tolist() == list(floats)


@pytest.mark.parametrize('n', [1, 2, 3, 5, 6, 7, 8, 12, 13])
def test_ordered_matvec_is_the_same_alone_and_in_a_batch(n):
    """Run r of a batch (matrices (rows, n, R), vectors (n, R)) is the single product, bit for bit,
    padded or not, and the product is ``matrix @ x`` to rounding."""
    rng = np.random.default_rng(n)
    runs = 7
    matrices = rng.standard_normal((runs, 3, n)) * 10.0 ** rng.uniform(-3, 3, (runs, 3, n))
    vectors = rng.standard_normal((runs, n))
    batch = ordered_matvec(np.transpose(matrices, (1, 2, 0)), vectors.T)
    width = 1 << (n - 1).bit_length()
    for r in range(runs):
        single = ordered_matvec(matrices[r], vectors[r])
        np.testing.assert_array_equal(batch[:, r], single)
        padded = np.zeros((3, width))
        padded[:, :n] = matrices[r]
        np.testing.assert_array_equal(
            ordered_matvec(padded, np.concatenate((vectors[r], np.zeros(width - n)))), single)
        assert_allclose(single, matrices[r] @ vectors[r], rtol=1e-12,
                        atol=1e-14 * np.abs(matrices[r]).max())


@pytest.mark.parametrize('n', [1, 3, 6, 8, 12])
def test_ordered_rows_is_ordered_dot_row_by_row(n):
    """The whole-matrix float expression is the one-row one for every row, bit for bit."""
    rng = np.random.default_rng(20 + n)
    matrix = rng.standard_normal((5, n)) * 10.0 ** rng.uniform(-4, 4, (5, n))
    x, g, inc = rng.standard_normal(n).tolist(), rng.standard_normal(5).tolist(), rng.normal(size=5).tolist()
    flat = tuple(matrix.ravel().tolist())
    dot = ordered_dot(n)
    assert ordered_rows(5, n)(flat, x) == tuple(dot(row, x) for row in matrix.tolist())
    assert ordered_rows(5, n, affine=True)(flat, g, x, 0.7, inc) == tuple(
        zoh_map_n(row, gi, x, 0.7, ii) for row, gi, ii in zip(matrix.tolist(), g, inc))


def test_step_values_of_n_states_is_the_batch_map():
    """The single stepper's n-state floats are zoh_map_n on the (n, R) arrays of a batch."""
    model = oscillator_link_model(FlexibleLinkParameters(), 2)
    stepper = ZeroOrderHoldStepper(model, 1e-3, MIXED)
    rng = np.random.default_rng(8)
    states = rng.standard_normal((8, 5)) * 10.0 ** rng.uniform(-5, 1, (8, 5))
    increments = stepper.disturbance_increment(np.arange(5) * 0.37)
    columns = [np.repeat(stepper.phi[:, j, None], 5, axis=1) for j in range(8)]
    batch = zoh_map_n(columns, np.repeat(stepper.gamma[:, None], 5, axis=1), states, 0.3,
                      increments.T)
    for r in range(5):
        single = stepper.step_values(tuple(states[:, r].tolist()), 0.3, increments[r].tolist())
        assert list(single) == batch[:, r].tolist()
    assert_allclose(batch, stepper.phi @ states + stepper.gamma[:, None] * 0.3 + increments.T,
                    rtol=1e-13, atol=1e-15)


def test_a_batch_of_models_of_different_sizes_is_refused():
    params = FlexibleLinkParameters()
    with pytest.raises(ValueError, match=r'differ in size: \[4, 6\] states'):
        zoh_matrices([params, oscillator_link_model(params, 1)], 1e-3)
    with pytest.raises(TypeError, match='not dict'):
        zoh_matrices([{}], 1e-3)
