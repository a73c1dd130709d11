"""Link-damping sliding surfaces: pole placement, closed-loop poles (numerical), the law itself."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flm_core import laws
from flm_core.damping import (
    DampingDesign,
    SurfaceGains,
    closed_loop_matrix,
    design_poles,
    design_surface,
    exact_tracking_deflection,
    sampled_loop_matrix,
    sliding_matrix,
)
from flm_core.errors import FlmParameterError
from flm_core.laws import DAMPED_KINDS, DampedConventionalSmc, DampedIntegralSmc, SmcGains, make_controller
from flm_core.model import FlexibleLinkParameters, coefficients
from flm_core.observers import KalmanObserver
from flm_core.references import PaperReference
from flm_core.simulation import simulate
from flm_core.stepper import PAPER_DISTURBANCE

NOMINAL = FlexibleLinkParameters()
COEFFS = coefficients(NOMINAL)
LINK_FREQUENCY = math.sqrt(COEFFS.d - COEFFS.a)
#: The tuned laws of the extended comparison (flm_core.extended.VARIANTS).
TUNED = {
    'dcsmc': SmcGains(lambda_=10.0, switching='boundary_layer', boundary_layer=0.3),
    'dismc': SmcGains(lambda_=10.0, switching='boundary_layer', boundary_layer=1.0),
}
CLASSES = {'dcsmc': DampedConventionalSmc, 'dismc': DampedIntegralSmc}
#: Corners of +/-20 % on the parameters that move the link and the motor gain.
CORNERS = [dict(zip(('k_stiff', 'j_eq', 'j_link', 'k_t'), f))
           for f in itertools.product((0.8, 1.2), repeat=4)]


def zero_reference(t):
    return 0.0, 0.0, 0.0


def sorted_poles(values):
    values = np.asarray(values, dtype=complex)
    return values[np.lexsort((values.imag.round(6), values.real.round(6)))]


def test_open_loop_link_frequency_is_the_issue_value():
    assert_allclose(LINK_FREQUENCY, 18.87, atol=0.01)


@pytest.mark.parametrize('integral', [False, True], ids=['conventional', 'integral'])
@pytest.mark.parametrize('lam, frequency, zeta', [(2.0, 0.0, 0.7), (10.0, 0.0, 0.7), (4.0, 25.0, 1.0),
                                                  (1.0, 15.0, 0.3)],
                         ids=['paper-lambda', 'tuned', 'stiffer', 'soft'])
def test_surface_places_the_sliding_poles(integral, lam, frequency, zeta):
    cls = DampedIntegralSmc if integral else DampedConventionalSmc
    controller = cls(SmcGains(lambda_=lam), NOMINAL, zero_reference, frequency, zeta)
    wanted = design_poles(controller.design, COEFFS)
    assert wanted.shape == ((4,) if integral else (3,))
    got = np.linalg.eigvals(sliding_matrix(controller))
    assert_allclose(sorted_poles(got), sorted_poles(wanted), rtol=1e-6, atol=1e-6)
    assert np.all(got.real < 0.0)
    # The characteristic polynomial of docs/damping.md, from the surface coefficients.
    g = controller.surface
    w = COEFFS.d - COEFFS.a
    if integral:
        poly = [g.beta, g.c1 - g.k_p, g.c0 + w, g.c1 * w, g.c0 * w]
    else:
        poly = [g.beta, g.c1 - g.k_p, w, g.c1 * w]
    assert_allclose(sorted_poles(np.roots(poly)), sorted_poles(wanted), rtol=1e-6, atol=1e-6)


def test_tuned_surface_coefficients():
    conventional = design_surface(DampingDesign(10.0, 0.0, 0.7, False), COEFFS)
    integral = design_surface(DampingDesign(10.0, 0.0, 0.7, True), COEFFS)
    assert_allclose(conventional, (5.73999, 0.0, -15.1589, 0.426001), rtol=1e-5)
    assert_allclose(integral, (11.0379, 40.2524, -7.64298, 0.597476), rtol=1e-5)


@pytest.mark.parametrize('kind', DAMPED_KINDS)
def test_continuous_closed_loop_poles_are_in_the_left_half_plane(kind):
    controller = CLASSES[kind](TUNED[kind], NOMINAL, zero_reference)
    poles = np.linalg.eigvals(closed_loop_matrix(controller))
    reaching = -TUNED[kind].switching_gain / TUNED[kind].boundary_layer
    expected = np.append(design_poles(controller.design, COEFFS), reaching)
    assert_allclose(sorted_poles(poles), sorted_poles(expected), rtol=1e-6, atol=1e-6)
    assert np.max(poles.real) < -1.0
    for corner in CORNERS:
        perturbed = np.linalg.eigvals(closed_loop_matrix(controller, NOMINAL.scaled(corner)))
        assert np.max(perturbed.real) < -1.0, (corner, perturbed)


@pytest.mark.parametrize('kind', DAMPED_KINDS)
def test_sampled_loop_with_and_without_the_kalman_observer_is_stable(kind):
    controller = CLASSES[kind](TUNED[kind], NOMINAL, zero_reference)
    observer = KalmanObserver(NOMINAL, 1e-3)
    true_state = np.linalg.eigvals(sampled_loop_matrix(controller, 1e-3))
    # The sampled loop keeps the continuous design: slowest pole within 2 % of it.
    slowest = np.max(np.log(np.abs(true_state[np.abs(true_state) > 1e-6]))) / 1e-3
    design_slowest = np.max(np.linalg.eigvals(closed_loop_matrix(controller)).real)
    assert_allclose(slowest, design_slowest, rtol=0.02)
    with_observer = np.linalg.eigvals(sampled_loop_matrix(controller, 1e-3, observer=observer))
    # Separation: the observer's error poles join the controller's.
    observer_poles = np.linalg.eigvals(observer.error_dynamics())
    for z in observer_poles:
        assert np.min(np.abs(with_observer - z)) < 1e-6
    worst = max(np.max(np.abs(np.linalg.eigvals(
        sampled_loop_matrix(controller, 1e-3, NOMINAL.scaled(corner), observer))))
        for corner in CORNERS)
    assert worst < 0.999


def test_paper_laws_leave_the_link_mode_undamped():
    # The reason for this module: C-SMC and I-SMC on s = 0 give alpha'' = -(D - A) alpha - theta''.
    # With the boundary layer the paper's I-SMC is linear; its closed loop has the link pair on the
    # imaginary axis.
    gains = SmcGains(switching='boundary_layer')
    paper = make_controller('ismc', {'switching': 'boundary_layer'})
    assert paper.gains == gains
    a, b, c, d = COEFFS
    lam, k = gains.lambda_, gains.switching_gain / gains.boundary_layer
    # u = [-a alpha + b th' - 2 lam th' - lam^2 th - k (th' + 2 lam th + lam^2 E)] / c
    gain = np.array([-lam * lam - 2 * lam * k, -a, b - 2 * lam - k, 0.0, -k * lam * lam]) / c
    amat = np.zeros((5, 5))
    from flm_core.model import state_space
    base, bvec = state_space(NOMINAL)
    amat[:4, :4] = base
    amat[:4] += np.outer(bvec, gain)
    amat[4, 0] = 1.0
    poles = np.linalg.eigvals(amat)
    link = poles[np.argmin(np.abs(poles - 1j * LINK_FREQUENCY))]
    assert_allclose(link, 1j * LINK_FREQUENCY, atol=1e-6)


@pytest.mark.parametrize('kind', DAMPED_KINDS)
def test_linear_feedback_is_the_law_inside_the_boundary_layer(kind):
    controller = CLASSES[kind](TUNED[kind], NOMINAL, zero_reference, start_on_surface=False)
    gain = controller.linear_feedback()
    x = np.array([1e-4, -2e-5, 3e-4, 5e-4])
    out = controller.update(0.0, x)
    assert abs(out.sliding) < TUNED[kind].boundary_layer
    assert_allclose(out.voltage, gain[:4] @ x, rtol=1e-12)
    assert_allclose(out.equivalent + out.switching, out.voltage, rtol=1e-12)


def test_update_matches_the_equivalent_control_formula():
    reference = PaperReference()
    controller = DampedIntegralSmc(SmcGains(lambda_=5.0, switching='power'), NOMINAL, reference,
                                   start_on_surface=False)
    x = [0.12, 0.003, -0.2, 0.4]
    out = controller.update(1.0, x)
    a, b, c, d = COEFFS
    g = controller.surface
    y, dy, ddy = reference(1.0)
    e, de = x[0] - y, x[2] - dy
    s = de + g.c1 * e + g.k_p * x[1] + g.k_v * x[3]
    u_eq = (-(a - g.k_v * d) * x[1] + g.beta * b * x[2] + ddy - g.c1 * de - g.c0 * e
            - g.k_p * x[3]) / (g.beta * c)
    u_sw = -5.0 * math.sqrt(abs(s)) * math.copysign(1.0, s) / (g.beta * c)
    assert_allclose([out.sliding, out.equivalent, out.switching], [s, u_eq, u_sw], rtol=1e-12)


def test_integral_law_starts_on_the_surface():
    controller = DampedIntegralSmc(TUNED['dismc'], NOMINAL, PaperReference())
    first = controller.update(0.0, [0.1, 0.0, 0.0, 0.0])
    assert_allclose(first.sliding, 0.0, atol=1e-15)
    assert_allclose(first.error_integral, -(-0.15 + controller.surface.c1 * -0.1)
                    / controller.surface.c0, rtol=1e-12)
    controller.reset()
    assert_allclose(controller.update(0.0, [0.1, 0.0, 0.0, 0.0]).sliding, 0.0, atol=1e-15)
    off = DampedIntegralSmc(TUNED['dismc'], NOMINAL, PaperReference(), start_on_surface=False)
    assert_allclose(off.update(0.0, [0.1, 0.0, 0.0, 0.0]).error_integral, 0.0)


def test_integral_anti_windup_holds_the_integral_while_saturated():
    controller = DampedIntegralSmc(SmcGains(lambda_=10.0, voltage_limit=0.5), NOMINAL,
                                   zero_reference, start_on_surface=False)
    for k in range(50):
        out = controller.update(k * 1e-3, [0.5, 0.0, 0.0, 0.0])
    assert out.voltage == -0.5
    # Saturated low with a positive error: integrating would push further down, so it is held.
    assert_allclose(out.error_integral, 0.0)


def test_retune_redesigns_the_surface_and_refuses_bad_designs():
    controller = DampedConventionalSmc(SmcGains(lambda_=2.0), NOMINAL, zero_reference)
    before = controller.surface
    controller.retune(SmcGains(lambda_=10.0))
    assert_allclose(controller.surface, design_surface(DampingDesign(10.0, 0.0, 0.7, False), COEFFS))
    controller.retune(link_damping=1.0)
    assert controller.link_damping == 1.0
    assert controller.surface != before
    integral = DampedIntegralSmc(SmcGains(lambda_=100.0), NOMINAL, zero_reference)
    kept = integral.surface
    with pytest.raises(FlmParameterError, match="'damping.link_frequency' = 56.6 cannot be placed"):
        integral.retune(link_frequency=56.6)
    assert integral.surface == kept and integral.link_frequency == 0.0
    with pytest.raises(FlmParameterError, match="'law' = 'paper' must be 'model'"):
        integral.retune(SmcGains(law='paper'))
    with pytest.raises(FlmParameterError, match="'damping.link_damping' = 0.0 is outside"):
        integral.retune(link_damping=0.0)


def test_non_finite_state_is_refused():
    controller = DampedConventionalSmc(SmcGains(), NOMINAL, zero_reference)
    with pytest.raises(ValueError, match='non-finite entry'):
        controller.update(0.0, [0.0, 0.0, 0.0, math.nan])


def test_make_controller_builds_the_damped_kinds():
    assert set(DAMPED_KINDS) <= set(laws.CONTROLLER_KINDS)
    law = make_controller('dismc', {'lambda': 10.0, 'damping.link_damping': 0.9,
                                    'reference.type': 'step', 'boundary_layer': 0.5})
    assert isinstance(law, DampedIntegralSmc)
    assert law.link_damping == 0.9 and law.gains.boundary_layer == 0.5
    assert law.reference(0.0) == (0.0, 0.0, 0.0)
    with pytest.raises(FlmParameterError, match='is not one of csmc, ismc, dcsmc, dismc'):
        make_controller('dsmc')


def test_exact_tracking_deflection_solves_the_forced_link_equation():
    plant = NOMINAL.scaled({'k_stiff': 1.2, 'j_eq': 0.8})
    reference = PaperReference()
    t = np.linspace(0.0, 30.0, 30001)
    alpha = exact_tracking_deflection(plant, reference, PAPER_DISTURBANCE, t)
    a, _, _, d = coefficients(plant)
    # alpha'' + w alpha = d3 + d4 + d1' + d2' - y_d''  (central differences for alpha'').
    dt = t[1] - t[0]
    second = (alpha[2:] - 2 * alpha[1:-1] + alpha[:-2]) / dt ** 2
    tm = t[1:-1]
    y = 0.3 * np.sin(0.5 * tm) + 0.2 * np.cos(0.5 * tm)
    forcing = 0.04 * np.sin(tm) + 0.04 * np.cos(tm) + 0.25 * y
    assert_allclose(second + (d - a) * alpha[1:-1], forcing, atol=1e-6)
    with pytest.raises(ValueError, match='resonates'):
        exact_tracking_deflection(plant, PaperReference(frequency=math.sqrt(d - a)), None, t)


def test_damped_law_stops_the_ringing_the_paper_law_leaves():
    # Nominal plant, ideal sensors: the paper's I-SMC rings at 18.9 rad/s for ever; the damped law
    # leaves only the forced deflection of exact tracking.
    settings = {'duration': 20.0}
    paper = simulate('ismc', settings)
    damped = simulate('dismc', {**settings, 'lambda': 10.0, 'switching': 'boundary_layer',
                                'boundary_layer': 1.0})
    tail = paper.time >= 10.0
    floor = exact_tracking_deflection(NOMINAL, PaperReference(), None, paper.time[tail])
    paper_rms = np.sqrt(np.mean(paper.states[tail, 1] ** 2))
    damped_rms = np.sqrt(np.mean(damped.states[tail, 1] ** 2))
    floor_rms = np.sqrt(np.mean(floor ** 2))
    assert paper_rms > 20 * floor_rms
    assert_allclose(damped_rms, floor_rms, rtol=0.02)
    assert_allclose(damped.states[tail, 1], floor, atol=2e-5)
    assert damped.metrics['rms_error'] < paper.metrics['rms_error']


#: ControlOutput fields compared between a damped law with zero link gains and the paper's law.
_OUTPUT_FIELDS = ('voltage', 'equivalent', 'switching', 'sliding', 'error', 'error_rate', 'error_integral')


def _outputs(controller, states) -> np.ndarray:
    rows = [controller.update(k * 1e-3, x) for k, x in enumerate(states)]
    return np.array([[getattr(out, name) for name in _OUTPUT_FIELDS] for out in rows])


@pytest.mark.parametrize('switching', ['power', 'boundary_layer', 'super_twisting'])
@pytest.mark.parametrize('voltage_limit', [1000.0, 1.0], ids=['free', 'saturating'])
def test_damped_law_with_zero_link_gains_is_the_paper_law(switching, voltage_limit):
    """With ``k_p = k_v = 0`` the composite surface is the paper's and so is the law (law='model').

    Conventional: bit for bit. Integral: surface, switching term, integral (anti-windup included)
    bit for bit; the equivalent control adds the same terms in another order, so it may differ in
    the last bit.
    """
    rng = np.random.default_rng(1)
    states = np.cumsum(rng.normal(scale=[0.01, 0.001, 0.05, 0.2], size=(2000, 4)), axis=0)
    gains = SmcGains(lambda_=3.0, switching=switching, voltage_limit=voltage_limit)
    lam = gains.lambda_
    pairs = [(DampedConventionalSmc, laws.ConventionalSmc, SurfaceGains(lam, 0.0, 0.0, 0.0)),
             (DampedIntegralSmc, laws.IntegralSmc, SurfaceGains(2.0 * lam, lam * lam, 0.0, 0.0))]
    for damped_class, paper_class, surface in pairs:
        damped = damped_class(gains, NOMINAL, PaperReference(), start_on_surface=False)
        damped.surface = surface
        ours = _outputs(damped, states)
        paper = _outputs(paper_class(gains, NOMINAL, PaperReference()), states)
        saturated = np.count_nonzero(np.abs(paper[:, 0]) >= voltage_limit)
        assert (saturated > 0) == (voltage_limit == 1.0), saturated  # the clamp path is exercised
        if damped_class is DampedConventionalSmc:
            np.testing.assert_array_equal(ours, paper)
        else:
            exact = [_OUTPUT_FIELDS.index(n) for n in ('switching', 'sliding', 'error', 'error_rate',
                                                      'error_integral')]
            np.testing.assert_array_equal(ours[:, exact], paper[:, exact])
            assert_allclose(ours[:, :2], paper[:, :2], rtol=0.0, atol=1e-12)
