"""C-SMC and I-SMC: the equivalent control cancels the model, sliding is reached and kept, I-SMC removes
an offset, the printed law fails, anti-windup and validation."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from flm_core.errors import FlmParameterError
from flm_core.laws import ConventionalSmc, IntegralSmc, SmcGains, make_controller
from flm_core.model import FlexibleLinkParameters, coefficients
from flm_core.plant import FlexibleLinkPlant, PlantSettings
from flm_core.references import PaperReference, SmoothStep
from flm_core.simulation import simulate

SETTINGS = settings(deadline=None, database=None, max_examples=100)
NOMINAL = FlexibleLinkParameters()
A, B, C, D = coefficients(NOMINAL)
K, LAMBDA, DT = 5.0, 2.0, 1e-3
states = st.lists(st.floats(-1.0, 1.0, allow_nan=False), min_size=4, max_size=4)


def model_s_dot(kind: str, law, t: float, x, u: float) -> float:
    """ds/dt at t from the model theta'' = A alpha - B theta' + C u (eq 14), computed here, not by the law."""
    y_d, dy_d, ddy_d = law.reference(t)
    theta_ddot = A * x[1] - B * x[2] + C * u
    e, e_dot, e_ddot = x[0] - y_d, x[2] - dy_d, theta_ddot - ddy_d
    if kind == 'csmc':
        return e_ddot + LAMBDA * e_dot
    return e_ddot + 2 * LAMBDA * e_dot + LAMBDA ** 2 * e


@SETTINGS
@given(x=states, t=st.floats(0.0, 50.0), kind=st.sampled_from(['csmc', 'ismc']))
def test_model_law_gives_the_reaching_law_exactly(x, t, kind):
    """u of eq 23 / 26 (with the model's sign of B x3) makes ds/dt = -K |s|^0.5 sgn(s)."""
    law = make_controller(kind)
    out = law.update(t, x)
    assert_allclose(model_s_dot(kind, law, t, x, out.voltage),
                    -K * math.sqrt(abs(out.sliding)) * math.copysign(1.0, out.sliding),
                    rtol=1e-9, atol=1e-9)


@SETTINGS
@given(x=states, t=st.floats(0.0, 50.0), kind=st.sampled_from(['csmc', 'ismc']))
def test_printed_law_leaves_minus_two_b_x3_in_s_dot(x, t, kind):
    model, paper = make_controller(kind), make_controller(kind, {'law': 'paper'})
    u_model, u_paper = model.update(t, x).voltage, paper.update(t, x).voltage
    assert_allclose(C * (u_paper - u_model), -2 * B * x[2], rtol=1e-9, atol=1e-12)
    assert_allclose(model_s_dot(kind, paper, t, x, u_paper) - model_s_dot(kind, model, t, x, u_model),
                    -2 * B * x[2], rtol=1e-9, atol=1e-9)


def test_sliding_variables_are_the_printed_surfaces():
    x = [0.15, 0.01, -0.2, 0.3]
    t = 1.7
    y_d, dy_d, _ = PaperReference()(t)
    e, e_dot = x[0] - y_d, x[2] - dy_d
    assert_allclose(make_controller('csmc').update(t, x).sliding, e_dot + 2.0 * e, rtol=1e-14)
    # The integral starts at zero: at the first sample s2 = e' + 2 lambda e.
    assert_allclose(make_controller('ismc').update(t, x).sliding, e_dot + 4.0 * e, rtol=1e-14)


def hold_drift_bound(result, kind: str, disturbance: bool, start: float) -> float:
    r"""Band that the sampled power law keeps |s| in, from the sampling and the disturbance.

    With the voltage held over a sample, s advances by
    :math:`s_{k+1} = s_k - h\,|s_k|^{1/2}\operatorname{sgn}s_k + \delta_k`, :math:`h = K\,dt`:

    * alone, the map keeps :math:`|s| \le h^2/4` once there (with :math:`r = |s_k|^{1/2} \le h`,
      :math:`|s_{k+1}| = r(h - r) \le h^2/4`);
    * :math:`\delta_k` is what ds/dt changes by inside the sample, :math:`\le \tfrac12 dt^2 M` with
      :math:`M \ge |\ddot s|`; ``M = A|alpha'| + (B + lambda)|theta''| + |y_d'''| + lambda |y_d''|``
      is dominated by the undamped link ring (A |alpha'| ~ 100 /s^3). Balancing
      :math:`h|s|^{1/2} = \delta + dt\,d` gives :math:`|s| \le ((dt M / 2 + d)/K)^2`;
    * ``d`` is the part of the eq 27 disturbance the law cannot see: d3 + lambda d1 for C-SMC and
      d3 + 2 lambda d1 for I-SMC (0.06 and 0.1); d2 and d4 act through alpha, which is measured.
    """
    late = result.time >= start
    theta_ddot = np.diff(result.states[:, 2]) / DT
    reference_bound = 0.3606 * (0.5 ** 3 + LAMBDA * 0.5 ** 2)
    m = (A * np.abs(result.states[late, 3]).max() + (B + LAMBDA) * np.abs(theta_ddot[late[:-1]]).max()
         + reference_bound)
    unseen = 0.02 * (1.0 + (LAMBDA if kind == 'csmc' else 2.0 * LAMBDA)) if disturbance else 0.0
    return ((DT * m / 2.0 + unseen) / K) ** 2 + (K * DT) ** 2 / 4.0


@pytest.mark.parametrize('disturbance', [False, True], ids=['plain', 'eq27'])
@pytest.mark.parametrize('kind', ['csmc', 'ismc'])
def test_power_law_reaches_and_keeps_the_sampling_band(kind, disturbance):
    result = simulate(kind, {'disturbance.enabled': disturbance, 'duration': 20.0})
    s = np.abs(result.sliding)
    # Continuous-time reaching time of ds/dt = -K |s|^(1/2) sgn s from s(0) to 0: 2 |s(0)|^(1/2) / K;
    # to the band: 2 (|s(0)|^(1/2) - band^(1/2)) / K.
    reach = 2.0 * math.sqrt(s[0]) / K
    band = hold_drift_bound(result, kind, disturbance, start=reach)
    inside = np.flatnonzero(s <= band)
    first = result.time[inside[0]]
    # The reaching phase follows |s|^(1/2) = |s(0)|^(1/2) - K t / 2 (to 2 % of |s(0)|^(1/2); the
    # drift inside each sample, largest while the first voltage step rings the link, is the rest).
    early = result.time <= 0.75 * reach
    assert_allclose(np.sqrt(s[early]), math.sqrt(s[0]) - K * result.time[early] / 2.0,
                    atol=0.025 * math.sqrt(s[0]))
    assert_allclose(first, 2.0 * (math.sqrt(s[0]) - math.sqrt(band)) / K, atol=0.02)
    assert s[inside[0]:].max() <= band
    # ... and the band is the right size, not a loose bound: |s| comes within a factor 2 of it.
    assert s[inside[0]:].max() >= 0.5 * band


@pytest.mark.parametrize('kind', ['csmc', 'ismc'])
def test_boundary_layer_keeps_s_inside_the_layer(kind):
    result = simulate(kind, {'duration': 10.0, 'switching': 'boundary_layer',
                             'disturbance.enabled': True})
    assert np.abs(result.sliding[result.time >= 1.0]).max() < 0.05


@pytest.mark.parametrize('disturbance', [False, True], ids=['plain', 'eq27'])
@pytest.mark.parametrize('kind', ['csmc', 'ismc'])
def test_super_twisting_accuracy_is_of_order_dt_squared(kind, disturbance):
    """Levant's sampled super-twisting keeps |s| = O(dt^2); the constant here is K2 = 10, times 3."""
    result = simulate(kind, {'duration': 10.0, 'switching': 'super_twisting',
                             'disturbance.enabled': disturbance})
    assert np.abs(result.sliding[result.time >= 1.0]).max() < 3.0 * 10.0 * DT ** 2


BIAS = 0.5
OFFSET_CASE = {'reference.type': 'step', 'initial_state': [0.0] * 4, 'duration': 20.0,
               'disturbance.enabled': True, 'disturbance.amplitude': [0.0] * 4,
               'disturbance.bias': [0.0, 0.0, BIAS, 0.0]}


def test_constant_disturbance_leaves_an_offset_under_csmc():
    r"""ds/dt = -K|s|^{1/2} sgn s + b settles at s = (b/K)^2, so e = s / lambda = 0.005 rad."""
    result = simulate('csmc', OFFSET_CASE)
    offset = result.error[result.time >= 15.0].mean()
    assert_allclose(offset, (BIAS / K) ** 2 / LAMBDA, rtol=0.03)


def test_integral_smc_removes_the_offset():
    result = simulate('ismc', OFFSET_CASE)
    late = result.time >= 15.0
    assert abs(result.error[late].mean()) < 1e-4
    # s2 still settles at (b/K)^2: the integral, not e, carries it.
    assert_allclose(result.sliding[late].mean(), (BIAS / K) ** 2, rtol=0.03)


@pytest.mark.parametrize('kind', ['csmc', 'ismc'])
def test_printed_law_fails_to_track_and_model_law_tracks(kind):
    paper = simulate(kind, {'law': 'paper', 'duration': 30.0})
    model = simulate(kind, {'law': 'model', 'duration': 30.0})
    assert paper.metrics['rms_error'] > 0.1
    assert model.metrics['rms_error'] < 0.015


def anti_windup_run(anti_windup: bool, limit: float = 0.2, amplitude: float = 2.0, steps: int = 30_000):
    """I-SMC on a 2 rad step with the output clamped to 0.2 V: about 20 s in saturation."""
    settings = {'reference.type': 'step', 'reference.amplitude': amplitude,
                'reference.start_time': 0.5, 'voltage_limit': limit, 'anti_windup': anti_windup}
    law = make_controller('ismc', settings)
    plant = FlexibleLinkPlant(PlantSettings.from_mapping({'initial_state': [0.0] * 4}), DT)
    outputs = []
    for k in range(steps):
        out = law.update(k * DT, plant.state)
        outputs.append(out)
        plant.step(out.voltage)
    return law, outputs


def test_anti_windup_keeps_the_integral_bounded_and_without_it_winds_up():
    _, held = anti_windup_run(True)
    _, wound = anti_windup_run(False)
    held_integral = np.array([o.error_integral for o in held])
    wound_integral = np.array([o.error_integral for o in wound])
    voltage = np.array([o.voltage for o in held])
    assert np.abs(voltage).max() <= 0.2
    assert np.count_nonzero(np.abs(voltage) == 0.2) > 5_000
    assert np.abs(held_integral).max() < 0.5
    assert np.abs(wound_integral).max() > 4.0
    # While saturated high with e < 0 nothing is integrated.
    saturated = [i for i, o in enumerate(held[:-1]) if o.voltage == 0.2 and held[i + 1].error < 0]
    assert all(held[i + 1].error_integral == held[i].error_integral for i in saturated[:1000])
    # Wind-up shows as overshoot: > 1.5 rad without, < 0.2 rad with anti-windup.
    assert max(o.error for o in wound) > 1.5
    assert max(o.error for o in held) < 0.2


def test_reset_clears_the_integral():
    law, outputs = anti_windup_run(False, steps=5001)
    assert abs(outputs[5000].error_integral) > 1.0
    law.reset()
    x = [0.4, 0.0, 0.1, 0.0]
    out = law.update(1.0, x)
    assert out.error_integral == 0.0
    e, e_dot = 0.4 - law.reference(1.0)[0], 0.1 - law.reference(1.0)[1]
    assert_allclose(out.sliding, e_dot + 2 * LAMBDA * e, rtol=1e-14)


def test_integral_is_trapezoidal_and_ignores_repeated_stamps():
    law = IntegralSmc(SmcGains(), NOMINAL, lambda t: (0.0, 0.0, 0.0))
    for t in np.linspace(0.0, 1.0, 11):
        law.update(t, [t, 0.0, 1.0, 0.0])
        out = law.update(t, [t, 0.0, 1.0, 0.0])  # a resend with the same stamp
    assert_allclose(out.error_integral, 0.5, rtol=1e-12)  # int_0^1 t dt, exact for a linear e


def test_controller_clamps_its_output_and_reports_the_parts():
    law = ConventionalSmc(SmcGains(voltage_limit=0.5), NOMINAL, SmoothStep(0.0, 3.0, 0.0, 0.5))
    out = law.update(0.25, [0.0, 0.0, 0.0, 0.0])
    assert out.voltage == 0.5
    assert out.equivalent + out.switching > 0.5


def test_non_finite_state_is_refused():
    with pytest.raises(ValueError, match='non-finite'):
        make_controller('csmc').update(0.0, [math.nan, 0.0, 0.0, 0.0])


@pytest.mark.parametrize('values,name', [
    ({'exponent': 0.0}, 'exponent'),
    ({'exponent': 1.0}, 'exponent'),
    ({'exponent': -0.5}, 'exponent'),
    ({'exponent': math.nan}, 'exponent'),
    ({'switching_gain': -1.0}, 'switching_gain'),
    ({'switching_gain': math.inf}, 'switching_gain'),
    ({'lambda': 0.0}, 'lambda'),
    ({'lambda': -2.0}, 'lambda'),
    ({'super_twisting_gain': -1.0}, 'super_twisting_gain'),
    ({'law': 'printed'}, 'law'),
    ({'switching': 'sign'}, 'switching'),
    ({'j_eq': 0.0}, 'j_eq'),
    ({'reference.type': 'ramp'}, 'reference.type'),
], ids=lambda v: str(v) if not isinstance(v, dict) else '-'.join(f'{k}={x}' for k, x in v.items()))
def test_make_controller_refuses_bad_values_naming_them(values, name):
    with pytest.raises(FlmParameterError, match=rf"'{name}'"):
        make_controller('ismc', values)


def test_smc_gains_refuse_bad_exponent_directly():
    with pytest.raises(ValueError, match=r"'exponent' = 1.5 is outside the allowed range \(0, 1\)"):
        SmcGains(exponent=1.5)


def test_unknown_controller_is_refused():
    with pytest.raises(FlmParameterError, match="controller 'pid' is not one of csmc, ismc"):
        make_controller('pid')


@pytest.mark.parametrize('values,name', [
    ({'bogus': 1.0}, 'bogus'),
    ({'initial_state': [0.1, 0.0]}, 'initial_state'),
    ({'disturbance.amplitude': [0.02] * 3}, 'disturbance.amplitude'),
    ({'duration': math.inf}, 'duration'),
    ({'rate': 0.5}, 'rate'),
], ids=['unknown', 'x0-length', 'dist-length', 'inf', 'range'])
def test_simulate_refuses_bad_settings_naming_them(values, name):
    with pytest.raises(FlmParameterError, match=rf"'{name}'"):
        simulate('csmc', values)
