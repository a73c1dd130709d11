"""The plant model against the paper's equations 7-15, computed independently of the code."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from flm_core.errors import FlmParameterError
from flm_core.model import (
    PHYSICAL_SPECS,
    FlexibleLinkParameters,
    coefficients,
    dynamics,
    motor_torque,
    open_loop_poles,
    state_space,
)
from flm_core.stepper import SinusoidalDisturbance

SETTINGS = settings(deadline=None, database=None, max_examples=60)
finite = st.floats(-10.0, 10.0, allow_nan=False)
vectors = st.lists(finite, min_size=4, max_size=4).map(np.array)


def paper_coefficients(p: dict) -> tuple[float, float, float, float]:
    """A, B, C, D as printed below eqs 12-16, with K_t in C as eq 9 gives (equal to K_m in Table 1)."""
    a = p['k_stiff'] / p['j_eq']
    b = (p['eta_m'] * p['eta_g'] * p['k_m'] * p['k_t'] * p['k_g'] ** 2 + p['b_eq'] * p['r_m']) / (
        p['j_eq'] * p['r_m'])
    c = p['eta_m'] * p['eta_g'] * p['k_t'] * p['k_g'] / (p['j_eq'] * p['r_m'])
    d = p['k_stiff'] * (p['j_eq'] + p['j_link']) / (p['j_eq'] * p['j_link'])
    return a, b, c, d


def test_coefficients_match_hand_computed_table1_values(params):
    # By hand from Table 1: A = 1.3522/0.0026, B = (0.621*0.00767^2*4900 + 0.0104)/0.00676, ...
    assert_allclose(coefficients(params), [520.08, 28.019, 49.322, 875.92], rtol=5e-5)


def test_coefficients_match_the_printed_formulas(params, table1):
    assert_allclose(coefficients(params), paper_coefficients(table1), rtol=1e-14)


def test_d_minus_a_is_stiffness_over_link_inertia(params, table1):
    a, _, _, d = coefficients(params)
    assert_allclose(d - a, table1['k_stiff'] / table1['j_link'], rtol=1e-12)


def test_input_gain_uses_torque_constant_and_damping_uses_both(table1):
    """Eq 9: the voltage enters through K_t, the back emf through K_m (eq 10 prints K_m in C)."""
    values = dict(table1, k_t=0.01, k_m=0.005)
    a, b, c, d = coefficients(FlexibleLinkParameters(**values))
    assert_allclose([a, b, c, d], paper_coefficients(values), rtol=1e-14)
    assert_allclose(c, 0.69 * 0.9 * 0.01 * 70.0 / (0.0026 * 2.6), rtol=1e-14)


def test_state_space_entries_are_eq_10(matrices, params):
    a, b, c, d = coefficients(params)
    amat, bvec = matrices
    expected = np.array([
        [0, 0, 1, 0],
        [0, 0, 0, 1],
        [0, a, -b, 0],
        [0, -d, b, 0],
    ])
    assert_allclose(amat, expected, rtol=0, atol=0)
    assert_allclose(bvec, [0, 0, c, -c], rtol=0, atol=0)


def test_motor_torque_is_eq_9(params):
    voltage, rate = 2.0, 0.5
    expected = 0.69 * 0.9 * 0.00767 * 70.0 * (voltage - 70.0 * 0.00767 * rate) / 2.6
    assert_allclose(motor_torque(params, voltage, rate), expected, rtol=1e-14)
    # The back emf cancels the voltage at the no-load speed V / (K_g K_m).
    assert_allclose(motor_torque(params, 1.0, 1.0 / (70.0 * 0.00767)), 0.0, atol=1e-15)


def test_open_loop_poles_one_integrator_one_real_and_a_complex_pair(params):
    """det(sI - A) = s [s^3 + B s^2 + D s + B (D - A)], derived by hand from eqs 14-15."""
    a, b, _, d = coefficients(params)
    cubic = np.roots([1.0, b, d, b * (d - a)])
    expected = np.concatenate([[0.0], cubic])
    poles = open_loop_poles(params)
    assert_allclose(np.sort_complex(poles), np.sort_complex(expected), atol=1e-9)
    assert_allclose(np.sort_complex(poles), np.sort_complex(
        [0.0, -14.66085107, -6.67922386 + 25.20834752j, -6.67922386 - 25.20834752j]), atol=1e-6)
    real = poles[np.abs(poles.imag) < 1e-9]
    assert np.count_nonzero(np.abs(poles) < 1e-9) == 1
    assert real.size == 2 and np.all(real.real <= 1e-9)
    assert np.count_nonzero(poles.imag > 1e-6) == 1


def test_characteristic_polynomial_of_state_matrix(matrices, params):
    a, b, _, d = coefficients(params)
    assert_allclose(np.poly(matrices[0]), [1.0, b, d, b * (d - a), 0.0], rtol=1e-9, atol=1e-6)


@SETTINGS
@given(x=vectors, u=finite, t=st.floats(0.0, 100.0))
def test_dynamics_from_lagrange_equals_state_space(x, u, t):
    params = FlexibleLinkParameters()
    amat, bvec = state_space(params)
    assert_allclose(dynamics(t, x, u, params), amat @ x + bvec * u, rtol=1e-12, atol=1e-9)
    disturbance = SinusoidalDisturbance((0.1, 0.2, 0.3, 0.4), (1.0, 2.0, 3.0, 0.5),
                                        (0.0, 1.0, -1.0, 2.0), (0.01, 0.0, -0.02, 0.0))
    assert_allclose(dynamics(t, x, u, params, disturbance),
                    amat @ x + bvec * u + disturbance.value(t), rtol=1e-12, atol=1e-9)


@SETTINGS
@given(x=vectors, u=finite, scale=st.floats(0.5, 2.0))
def test_dynamics_satisfy_lagrange_equations_7_and_8(x, u, scale):
    params = FlexibleLinkParameters().scaled({'k_stiff': scale, 'j_link': 1.0 / scale})
    p = params
    dx = dynamics(0.0, x, u, params)
    theta_dot, alpha = x[2], x[1]
    theta_ddot, alpha_ddot = dx[2], dx[3]
    torque = motor_torque(params, u, theta_dot)
    eq7 = p.j_eq * theta_ddot + p.j_link * (theta_ddot + alpha_ddot) - (torque - p.b_eq * theta_dot)
    eq8 = p.j_link * (theta_ddot + alpha_ddot) + p.k_stiff * alpha
    assert_allclose([eq7, eq8], [0.0, 0.0], atol=1e-12)
    assert_allclose(dx[:2], [x[2], x[3]], rtol=0, atol=0)


@pytest.mark.parametrize('name', [s.name for s in PHYSICAL_SPECS])
@pytest.mark.parametrize('bad', [float('nan'), float('inf'), -1.0, 1.0e6], ids=['nan', 'inf', 'neg', 'big'])
def test_parameters_reject_bad_values_naming_them(name, bad):
    with pytest.raises(FlmParameterError, match=rf"'{name}'"):
        FlexibleLinkParameters(**{name: bad})


def test_scaled_applies_factors_and_keeps_the_nominal(params):
    scaled = params.scaled({'uncertainty.k_stiff': 1.2, 'j_eq': 0.5})
    assert_allclose([scaled.k_stiff, scaled.j_eq], [1.3522 * 1.2, 0.0013], rtol=1e-14)
    assert params.k_stiff == 1.3522
    with pytest.raises(FlmParameterError, match='uncertainty.k_stiff'):
        params.scaled({'k_stiff': 20.0})
