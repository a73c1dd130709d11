"""The beam link model: the lumped identity, the integrals, the gauge, the lift and the frequencies."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flm_core.beam import (
    ShapeIntegrals,
    beam_link_model,
    beam_properties,
    beam_shape_integrals,
    clamped_free_mode,
    clamped_free_mode_slope,
    clamped_free_roots,
    exact_hub_beam_frequencies,
    gauge_gain,
    hub_beam_boundary_matrix,
    hub_beam_frequency_function,
    hub_link_state_space,
    link_deflection,
    mode_table,
    natural_frequencies,
    shape_integrals,
    static_tip_load_errors,
)
from flm_core.errors import FlmParameterError
from flm_core.model import FlexibleLinkParameters, coefficients, state_space

TABLE1 = FlexibleLinkParameters()
#: Textbook clamped-free beta_i L (Blevins, Formulas for Natural Frequency, table 8-1).
TEXTBOOK_ROOTS = [1.87510407, 4.69409113, 7.85475744, 10.99554073, 14.13716839, 17.27875953,
                  20.42035225, 23.56194490]
MODES = range(1, 9)


def rigid_integrals(params):
    """The rigid shape phi(x) = x through the same quadrature as the beam's, k = K_stiff."""
    beam = beam_properties(params)
    rigid = shape_integrals(lambda x: x[None, :], lambda x: np.zeros((1, x.size)), beam)
    return ShapeIntegrals(rigid.h, rigid.m, np.array([[params.k_stiff]]))


@pytest.mark.parametrize('params', [
    TABLE1,
    FlexibleLinkParameters(j_eq=0.01, j_link=0.002, b_eq=0.1, k_stiff=5.0, link_length=0.8),
], ids=['table1', 'other'])
def test_rigid_shape_is_the_papers_state_space(params):
    rigid = rigid_integrals(params)
    np.testing.assert_allclose(rigid.h, [params.j_link], rtol=1e-14)
    np.testing.assert_allclose(rigid.m, [[params.j_link]], rtol=1e-14)
    amat, bvec = hub_link_state_space(params, rigid)
    paper_a, paper_b = state_space(params)
    np.testing.assert_allclose(amat, paper_a, rtol=1e-12, atol=0)
    np.testing.assert_allclose(bvec, paper_b, rtol=1e-12, atol=0)


def test_clamped_free_roots_are_the_textbook_ones():
    np.testing.assert_allclose(clamped_free_roots(8), TEXTBOOK_ROOTS, rtol=0, atol=5e-9)


def test_stable_mode_form_equals_the_textbook_form_where_that_is_accurate():
    for lam in clamped_free_roots(3):
        xi = np.linspace(0.0, lam, 11)
        sigma = (math.cosh(lam) + math.cos(lam)) / (math.sinh(lam) + math.sin(lam))
        textbook = np.cosh(xi) - np.cos(xi) - sigma * (np.sinh(xi) - np.sin(xi))
        textbook_2 = np.cosh(xi) + np.cos(xi) - sigma * (np.sinh(xi) + np.sin(xi))
        phi, phi_2 = clamped_free_mode(lam, xi)
        np.testing.assert_allclose(phi, textbook, atol=1e-12)
        np.testing.assert_allclose(phi_2, textbook_2, atol=1e-12)


@pytest.mark.parametrize('lam', clamped_free_roots(8), ids=[f'mode{i}' for i in MODES])
def test_modes_satisfy_the_boundary_conditions(lam):
    phi, phi_2 = clamped_free_mode(lam, [0.0, lam])
    assert phi[0] == pytest.approx(0.0, abs=1e-14)
    assert abs(phi[1]) == pytest.approx(2.0, abs=1e-12)        # the tip value 2 (-1)^(i+1)
    assert phi_2[0] == pytest.approx(2.0, abs=1e-12)           # root curvature
    assert phi_2[1] == pytest.approx(0.0, abs=1e-12)           # free tip: no moment
    # phi'(0) = 0 and phi'''(L) = 0, by central differences of phi and phi''
    step = 1e-5
    slope = (clamped_free_mode(lam, step)[0] - clamped_free_mode(lam, -step)[0]) / (2 * step)
    shear = (clamped_free_mode(lam, lam + step)[1] - clamped_free_mode(lam, lam - step)[1]) / (2 * step)
    assert abs(slope) < 1e-9 and abs(shear) < 1e-6


def test_integrals_are_the_closed_forms_to_eight_modes():
    """With phi(L) = L: m_ij = rho L^3/4 delta_ij, k_ij = omega_i^2 m_ii delta_ij and
    h_i = (-1)^(i+1) rho L^3 / lambda_i^2 (the tip-2 form has int phi^2 = L, int x phi = 2/beta^2)."""
    beam = beam_properties(TABLE1)
    integrals = beam_shape_integrals(TABLE1, 8)
    roots = clamped_free_roots(8)
    sign = np.array([(-1.0) ** i for i in range(8)])            # tip value 2 (-1)^(i+1)
    length = beam.length
    modal_mass = beam.rho * length ** 3 / 4.0
    np.testing.assert_allclose(np.diag(integrals.m), modal_mass, rtol=1e-13)
    np.testing.assert_allclose(integrals.m - np.diag(np.diag(integrals.m)), 0.0,
                               atol=1e-13 * modal_mass)
    stiffness = beam.ei * roots ** 4 / length ** 4 * length ** 3 / 4.0
    assert stiffness[0] == pytest.approx(0.75 * TABLE1.k_stiff, rel=1e-12)
    np.testing.assert_allclose(np.diag(integrals.k), stiffness, rtol=1e-12)
    np.testing.assert_allclose(integrals.k - np.diag(np.diag(integrals.k)), 0.0,
                               atol=1e-12 * stiffness[-1])
    # h_8 is 1/160 of h_1 from an integrand as large as h_1's: 2e-12 relative is its round-off
    np.testing.assert_allclose(integrals.h, sign * beam.rho * length ** 3 / roots ** 2, rtol=5e-12)


@pytest.mark.parametrize('n_modes', MODES)
def test_mass_and_stiffness_are_symmetric_and_positive_definite(n_modes):
    integrals = beam_shape_integrals(TABLE1, n_modes)
    model = beam_link_model(TABLE1, n_modes)
    size = n_modes + 1
    mass = np.block([[np.array([[TABLE1.j_eq + TABLE1.j_link]]), integrals.h[None, :]],
                     [integrals.h[:, None], integrals.m]])
    for matrix in (mass, integrals.m, integrals.k):
        np.testing.assert_array_equal(matrix, matrix.T)
        assert np.linalg.eigvalsh(matrix).min() > 0.0
    assert model.n_states == 2 * size and np.all(np.isfinite(model.amat))
    # the rigid rotation is the one zero eigenvalue; every other is damped by the motor
    poles = np.linalg.eigvals(model.amat)
    assert np.sum(np.abs(poles) < 1e-9) == 1
    assert np.all(poles.real[np.abs(poles) >= 1e-9] < 0.0)


def test_ei_and_rho_give_the_link_inertia_and_the_hub_locked_frequency():
    beam = beam_properties(TABLE1)
    assert beam.rho * beam.length ** 3 / 3.0 == pytest.approx(TABLE1.j_link, rel=1e-15)
    assert beam.ei == pytest.approx(3 * TABLE1.k_stiff * TABLE1.link_length / TEXTBOOK_ROOTS[0] ** 4,
                                    rel=1e-8)
    assert beam.ei == pytest.approx(0.137819, rel=1e-5)


@pytest.mark.parametrize('n_modes', MODES)
def test_hub_locked_frequencies_are_the_clamped_free_ones(n_modes):
    locked = natural_frequencies(TABLE1, n_modes, hub='locked')
    omega_1 = math.sqrt(TABLE1.k_stiff / TABLE1.j_link)
    np.testing.assert_allclose(locked, omega_1 * (np.array(TEXTBOOK_ROOTS[:n_modes]) /
                                                  TEXTBOOK_ROOTS[0]) ** 2, rtol=2e-8)
    assert locked[0] == pytest.approx(omega_1, rel=1e-12)
    assert locked[0] == pytest.approx(18.8638, abs=1e-4)


def test_table1_frequencies_are_the_ones_the_docs_state():
    np.testing.assert_allclose(natural_frequencies(TABLE1, 4, hub='locked'),
                               [18.8638, 118.217, 331.012, 648.651], rtol=1e-5)
    np.testing.assert_allclose(exact_hub_beam_frequencies(TABLE1, 5),
                               [28.9629, 120.394, 331.779, 649.041, 1072.50], rtol=1e-5)


def test_boundary_determinant_is_the_closed_form_frequency_function():
    mu = TABLE1.j_eq / (3 * TABLE1.j_link)
    for lam in np.linspace(0.3, 12.0, 37):
        det = np.linalg.det(hub_beam_boundary_matrix(lam, mu))
        assert det / (2 * math.cosh(lam)) == pytest.approx(
            float(hub_beam_frequency_function(lam, mu)), rel=1e-9, abs=1e-12)
    for root in exact_hub_beam_frequencies(TABLE1, 6):
        lam = math.sqrt(root / math.sqrt(TABLE1.k_stiff / TABLE1.j_link)) * TEXTBOOK_ROOTS[0]
        singular = np.linalg.svd(hub_beam_boundary_matrix(lam, mu), compute_uv=False)
        assert singular[-1] < 1e-9 * singular[0]


def test_exact_equation_has_the_clamped_and_pinned_limits():
    heavy = FlexibleLinkParameters(j_eq=10.0)
    omega_1 = math.sqrt(heavy.k_stiff / heavy.j_link)
    clamped = exact_hub_beam_frequencies(heavy, 6) / omega_1
    np.testing.assert_allclose(clamped, (np.array(TEXTBOOK_ROOTS[:6]) / TEXTBOOK_ROOTS[0]) ** 2,
                               rtol=2e-3)
    light = FlexibleLinkParameters(j_eq=1e-6, j_link=10.0)
    omega_1 = math.sqrt(light.k_stiff / light.j_link)
    pinned = np.sqrt(exact_hub_beam_frequencies(light, 3) / omega_1) * TEXTBOOK_ROOTS[0]
    # tan(lambda) = tanh(lambda): 3.9266, 7.0686, 10.2102
    np.testing.assert_allclose(pinned, [3.92660231, 7.06858275, 10.21017612], rtol=1e-4)


@pytest.mark.parametrize('params', [TABLE1, FlexibleLinkParameters(j_eq=0.0005, j_link=0.006)],
                         ids=['table1', 'light-hub'])
def test_hub_free_frequencies_converge_to_the_exact_ones_from_above(params):
    exact = exact_hub_beam_frequencies(params, 8)
    previous = None
    for n_modes in MODES:
        free = natural_frequencies(params, n_modes)
        assert np.all(np.diff(free) > 0)
        assert np.all(free >= exact[:n_modes] * (1 - 1e-13)), n_modes
        if previous is not None:
            assert np.all(free[:-1] <= previous * (1 + 1e-13)), n_modes
        previous = free


def test_six_modes_give_the_first_four_hub_free_frequencies_within_1e_4():
    error = natural_frequencies(TABLE1, 6)[:4] / exact_hub_beam_frequencies(TABLE1, 4) - 1.0
    assert np.all(error >= 0.0) and np.all(error < 1e-4)


def test_first_hub_free_mode_is_below_the_lumped_models():
    lumped = math.sqrt(coefficients(TABLE1).d)
    assert lumped == pytest.approx(29.5959, abs=1e-4)
    assert natural_frequencies(TABLE1, 1)[0] < lumped
    assert exact_hub_beam_frequencies(TABLE1, 1)[0] == pytest.approx(28.9629, abs=1e-4)


def test_gauge_gain_makes_the_exact_static_bend_read_alpha():
    """The calibration itself, on the exact tip-load bend w = P x^2 (3L - x)/(6 EI)."""
    length = TABLE1.link_length
    load_over_ei = 0.07
    alpha = load_over_ei * length ** 3 / 3.0 / length           # w(L)/L
    for x_g in (0.0, 0.1, 0.35, 0.41):
        curvature = load_over_ei * (length - x_g)                # w''(x_g)
        assert gauge_gain(length, x_g) * curvature == pytest.approx(alpha, rel=1e-14)
    assert gauge_gain(length, 0.0) == length / 3.0
    # and the model's row is that gain times the modes' curvature at x_g
    model = beam_link_model(TABLE1, 2, gauge_position=0.1)
    lam = clamped_free_roots(2)
    scale = length / np.array([clamped_free_mode(value, value)[0] for value in lam])
    curvature = scale * (lam / length) ** 2 * np.array(
        [clamped_free_mode(value, value * 0.1 / length)[1] for value in lam])
    np.testing.assert_allclose(model.gauge_row[1:3], gauge_gain(length, 0.1) * curvature,
                               rtol=1e-14)


def test_model_static_bend_reads_alpha_to_the_truncation():
    """The N-mode bend's tip converges from below (Ritz is stiff), its curvature slower."""
    tip_errors, root_errors = zip(*(static_tip_load_errors(TABLE1, n, 0.0) for n in MODES))
    assert np.all(np.diff(tip_errors) > 0) and -1e-4 < tip_errors[-1] < 0
    assert np.all(np.diff(np.abs(root_errors)) < 0)
    assert abs(root_errors[0]) == pytest.approx(0.172, abs=1e-3)
    assert abs(root_errors[-1]) < 3.2e-3
    for x_g in (0.1, 0.3):
        assert abs(static_tip_load_errors(TABLE1, 8, x_g)[1]) < 0.02


def test_root_gauge_weighs_mode_i_by_lambda_squared_over_three():
    model = beam_link_model(TABLE1, 8)
    roots = clamped_free_roots(8)
    sign = np.array([(-1.0) ** i for i in range(8)])
    np.testing.assert_allclose(model.gauge_row[1:9], sign * roots ** 2 / 3, rtol=1e-13)


@pytest.mark.parametrize('n_modes', MODES)
def test_lift_is_exact_and_is_the_static_shape(n_modes):
    model = beam_link_model(TABLE1, n_modes)
    np.testing.assert_array_equal(model.joint_map @ model.lift, np.eye(4))
    x0 = model.initial_state([0.1, 0.02, 0.3, -0.5])
    np.testing.assert_allclose(model.joint_map @ x0, [0.1, 0.02, 0.3, -0.5], rtol=1e-15)
    shape = model.lift[1:n_modes + 1, 1]
    assert shape[0] > 0.97 and np.all(np.abs(shape[1:]) < 0.03)
    # the static tip-load shape is what the beam settles to under a steady tip load: its static
    # solution k^-1 (1..1) is proportional to the lifted shape within the truncation
    static = np.linalg.solve(beam_shape_integrals(TABLE1, n_modes).k, np.ones(n_modes))
    np.testing.assert_allclose(shape, static / static.sum(), atol=2e-3)


def test_disturbance_acts_on_the_hub_rows_only():
    model = beam_link_model(TABLE1, 3)
    expected = np.zeros((8, 4))
    expected[0, 0] = 1.0
    expected[4, 2] = 1.0
    np.testing.assert_array_equal(model.disturbance_map, expected)
    assert model.name == 'beam'


def test_modal_damping_is_two_zeta_omega_m_and_decays_the_hub_locked_modes_at_zeta():
    zeta, n_modes = 0.05, 4
    model = beam_link_model(TABLE1, n_modes, modal_damping=zeta)
    undamped = beam_link_model(TABLE1, n_modes)
    integrals = beam_shape_integrals(TABLE1, n_modes)
    size = n_modes + 1
    mass = np.block([[np.array([[TABLE1.j_eq + TABLE1.j_link]]), integrals.h[None, :]],
                     [integrals.h[:, None], integrals.m]])
    # the damping matrix back from A's velocity block: C = -M A_vv, less the hub's own friction
    damping = -mass @ (model.amat[size:, size:] - undamped.amat[size:, size:])
    locked = natural_frequencies(TABLE1, n_modes, hub='locked')
    np.testing.assert_allclose(damping[1:, 1:], np.diag(2 * zeta * locked * np.diag(integrals.m)),
                               rtol=1e-9, atol=1e-12 * damping.max())
    np.testing.assert_allclose(damping[0], 0.0, atol=1e-12 * damping.max())
    # each hub-locked mode, m q'' + c q' + k q = 0, then decays at zeta
    system = np.block([[np.zeros((n_modes, n_modes)), np.eye(n_modes)],
                       [-np.linalg.solve(integrals.m, integrals.k),
                        -np.linalg.solve(integrals.m, damping[1:, 1:])]])
    poles = np.linalg.eigvals(system)
    poles = poles[poles.imag > 0]
    poles = poles[np.argsort(np.abs(poles))]
    np.testing.assert_allclose(-poles.real / np.abs(poles), zeta, rtol=1e-8)
    np.testing.assert_allclose(np.abs(poles), locked, rtol=1e-9)


def test_eight_modes_are_numerically_sound():
    model = beam_link_model(TABLE1, 8, modal_damping=0.02, gauge_position=0.2)
    for matrix in (model.amat, model.bvec, model.gauge_row, model.lift):
        assert np.all(np.isfinite(matrix))
    for hub in ('free', 'locked'):
        frequencies = natural_frequencies(TABLE1, 8, hub=hub)
        assert np.all(np.isfinite(frequencies)) and np.all(np.diff(frequencies) > 0)
    np.testing.assert_array_equal(model.bvec[:9], 0.0)


def test_hub_input_gain_approaches_the_papers_c_from_below():
    """The hub's acceleration per volt is g_v / (J_eq + J_l - h^T m^-1 h): the root of the beam
    moves with the hub, so it is below C = g_v / J_eq, and tends to it as the modes fill in x."""
    gains = [beam_link_model(TABLE1, n).bvec[n + 1] for n in MODES]
    paper_c = coefficients(TABLE1).c
    assert np.all(np.diff(gains) > 0) and gains[-1] < paper_c
    assert gains[0] == pytest.approx(47.2956, abs=1e-4)
    assert gains[-1] / paper_c - 1 == pytest.approx(-1e-4, abs=5e-5)


@pytest.mark.parametrize('kwargs, message', [
    (dict(n_modes=0), r"parameter 'link_modes' = 0 is outside the allowed range \[1, 8\]"),
    (dict(n_modes=9), r"parameter 'link_modes' = 9 is outside the allowed range \[1, 8\]"),
    (dict(n_modes=2.0), r"parameter 'link_modes' = 2.0 must be an integer"),
    (dict(n_modes=True), r"parameter 'link_modes' = True must be an integer"),
    (dict(n_modes=3, modal_damping=-0.1),
     r"parameter 'modal_damping' = -0.1 is outside the allowed range \[0, 1\]"),
    (dict(n_modes=3, modal_damping=math.nan), r"parameter 'modal_damping' = nan must be finite"),
    (dict(n_modes=3, modal_damping=1.5),
     r"parameter 'modal_damping' = 1.5 is outside the allowed range \[0, 1\]"),
    (dict(n_modes=3, gauge_position=-0.01),
     r"parameter 'gauge_position' = -0.01 is outside the allowed range \[0, 0.42\) \(below "),
    (dict(n_modes=3, gauge_position=0.42),
     r"parameter 'gauge_position' = 0.42 is outside the allowed range \[0, 0.42\) \(below "
     r"link_length"),
    (dict(n_modes=3, gauge_position=math.inf),
     r"parameter 'gauge_position' = inf must be finite, allowed \[0, 0.42\)"),
    (dict(n_modes=3, gauge_position='0.1'),
     r"parameter 'gauge_position' = '0.1' must be a number"),
], ids=['zero', 'nine', 'float', 'bool', 'negative-zeta', 'nan-zeta', 'big-zeta', 'negative-gauge',
        'tip-gauge', 'inf-gauge', 'text-gauge'])
def test_bad_arguments_are_refused_by_name(kwargs, message):
    with pytest.raises(FlmParameterError, match=message):
        beam_link_model(TABLE1, **kwargs)


def test_frequency_functions_refuse_bad_arguments():
    with pytest.raises(FlmParameterError, match=r"hub = 'fixed' must be 'free' or 'locked'"):
        natural_frequencies(TABLE1, 3, hub='fixed')
    with pytest.raises(FlmParameterError, match=r"'link_modes' = 12"):
        natural_frequencies(TABLE1, 12)
    with pytest.raises(FlmParameterError, match=r'count = 0 must be an integer in \[1, 50\]'):
        exact_hub_beam_frequencies(TABLE1, 0)


DOC = Path(__file__).resolve().parents[2] / 'docs' / 'beam.md'


def static_table_markdown() -> list[str]:
    """docs/beam.md's static tip-load table, from the code (this is what wrote it)."""
    lines = ['| N | tip α / exact − 1 | root gauge / α − 1 | gauge at 0.1 m / α − 1 '
             '| gauge at 0.3 m / α − 1 |', '|---:|---:|---:|---:|---:|']
    for n_modes in MODES:
        tip, root = static_tip_load_errors(TABLE1, n_modes, 0.0)
        cells = [f'{tip:+.2e}', f'{root:+.2e}'] + [
            f'{static_tip_load_errors(TABLE1, n_modes, x_g)[1]:+.2e}' for x_g in (0.1, 0.3)]
        lines.append(f'| {n_modes} | ' + ' | '.join(cells) + ' |')
    return lines


def test_docs_static_table_is_the_codes():
    text = DOC.read_text(encoding='utf-8')
    assert '\n'.join(static_table_markdown()) + '\n' in text


@pytest.mark.parametrize('kwargs', [dict(), dict(j_eq=10.0, j_link=1e-6), dict(j_eq=1e-6, j_link=10.0),
                                    dict(j_eq=1e-6, j_link=1e-6, link_length=10.0)],
                         ids=['table1', 'heavy-hub', 'light-hub', 'tiny-long'])
def test_fifty_exact_roots_interlace_clamped_free_and_pinned_free(kwargs):
    """Each hub-free root lies between the clamped-free root (J_eq infinite) and the pinned-free one
    (J_eq = 0, below (i + 1/4) pi): none is missed or found twice, over the parameters' ranges."""
    params = FlexibleLinkParameters(**kwargs)
    beam = beam_properties(params)
    lam = np.sqrt(exact_hub_beam_frequencies(params, 50) / math.sqrt(beam.ei / (beam.rho * beam.length ** 4)))
    assert lam.size == 50 and np.all(np.diff(lam) > 0)
    assert np.all(lam >= clamped_free_roots(50) * (1 - 1e-12))
    assert np.all(lam <= (np.arange(1, 51) + 0.25) * math.pi)


def test_mode_table_rows_are_the_functions_and_overdamped_modes_have_no_pole():
    rows = mode_table(TABLE1, 3, modal_damping=1.0, gauge_position=0.0)
    assert [row.mode for row in rows] == [1, 2, 3]
    np.testing.assert_array_equal([row.hub_free for row in rows], natural_frequencies(TABLE1, 3))
    np.testing.assert_array_equal([row.hub_locked for row in rows],
                                  natural_frequencies(TABLE1, 3, hub='locked'))
    np.testing.assert_array_equal([row.hub_free_exact for row in rows],
                                  exact_hub_beam_frequencies(TABLE1, 3))
    np.testing.assert_array_equal([row.gauge_weight for row in rows],
                                  beam_link_model(TABLE1, 3).gauge_row[1:4])
    # critical modal damping on top of the coupling leaves two oscillatory pairs, not three
    assert rows[1].damping_ratio == pytest.approx(0.9788, abs=1e-4)
    assert math.isnan(rows[2].damped_frequency) and math.isnan(rows[2].damping_ratio)
    undamped = mode_table(TABLE1, 3)
    assert undamped[0].damping_ratio == pytest.approx(0.2406, abs=1e-4)     # the back-emf's
    assert undamped[0].damped_frequency == pytest.approx(25.7035, abs=1e-4)


@pytest.mark.parametrize('lam', clamped_free_roots(8), ids=[f'mode{i}' for i in MODES])
def test_mode_slope_is_the_derivative_of_the_mode(lam):
    xi = np.linspace(0.0, lam, 41)
    step = 1e-6
    central = (clamped_free_mode(lam, xi + step)[0] - clamped_free_mode(lam, xi - step)[0]) / (2 * step)
    np.testing.assert_allclose(clamped_free_mode_slope(lam, xi), central, atol=1e-8)
    assert clamped_free_mode_slope(lam, 0.0) == pytest.approx(0.0, abs=1e-14)


@pytest.mark.parametrize('n_modes', [1, 3, 5, 8])
def test_link_deflection_is_the_models_shapes_clamped_at_the_hub_with_tip_l_alpha(n_modes):
    length = TABLE1.link_length
    rng = np.random.default_rng(n_modes)
    q = rng.normal(scale=0.01, size=n_modes)
    x = np.linspace(0.0, length, 23)
    w, slope = link_deflection(x, q, length)
    # The very shapes the model's integrals and gauge use (beam_link_model's phi_i, phi_i(L) = L).
    model = beam_link_model(TABLE1, n_modes)
    state = np.concatenate([[0.0], q, np.zeros(n_modes + 1)])
    assert w[-1] == pytest.approx(length * q.sum(), rel=1e-12)
    assert w[-1] == pytest.approx(length * (model.joint_map @ state)[1], rel=1e-12)
    assert w[0] == pytest.approx(0.0, abs=1e-15)
    assert slope[0] == pytest.approx(0.0, abs=1e-15)
    # the slope is w's derivative, and the curvature (by differences of it) is the gauge's
    step = 1e-6
    ahead, behind = link_deflection(x[1:-1] + step, q, length), link_deflection(x[1:-1] - step, q, length)
    np.testing.assert_allclose(slope[1:-1], (ahead[0] - behind[0]) / (2 * step), atol=1e-7)
    curvature = (link_deflection([step], q, length)[1] - link_deflection([-step], q, length)[1]) / (2 * step)
    root_gauge = model.gauge_row @ state / gauge_gain(length, 0.0)
    assert curvature[0] == pytest.approx(root_gauge, rel=1e-6)


def test_link_deflection_of_one_mode_is_that_mode_scaled_to_tip_l():
    length = 0.8
    lam = clamped_free_roots(2)[1]
    x = np.linspace(0.0, length, 9)
    w, _ = link_deflection(x, [0.0, 0.02], length)
    phi = clamped_free_mode(lam, lam * x / length)[0]
    np.testing.assert_allclose(w, 0.02 * length * phi / phi[-1], atol=1e-15)
    assert np.any(w < 0.0) and w[-1] > 0.0                   # mode 2 crosses the chord once


@pytest.mark.parametrize('q, length, message', [
    ([], 0.42, 'must be 1 to 8 finite modal coordinates'),
    (np.zeros(9), 0.42, 'must be 1 to 8'),
    ([0.0, math.nan], 0.42, 'finite'),
    ([0.01], 0.0, 'length = 0.0 must be a positive number'),
], ids=['none', 'nine', 'nan', 'length'])
def test_link_deflection_refuses_bad_input_with_a_reason(q, length, message):
    with pytest.raises(FlmParameterError, match=message):
        link_deflection([0.1], q, length)
