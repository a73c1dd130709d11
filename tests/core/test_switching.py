"""The switching terms of laws.py (power, boundary_layer, super_twisting): values and closed-loop use."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from flm_core.extended import EXTENDED_CONDITIONS
from flm_core.laws import ConventionalSmc, SmcGains
from flm_core.model import FlexibleLinkParameters, coefficients
from flm_core.simulation import simulate

NOMINAL = FlexibleLinkParameters()
C = coefficients(NOMINAL).c


def zero_reference(t):
    return 0.0, 0.0, 0.0


def switching_part(gains: SmcGains, s: float, times=(0.0,)) -> list[float]:
    """u_sw of C-SMC (lambda = 2) for a state with sliding variable s (theta_dot = s, theta = 0)."""
    law = ConventionalSmc(gains, NOMINAL, zero_reference)
    out = []
    for t in times:
        result = law.update(t, [0.0, 0.0, s, 0.0])
        assert_allclose(result.sliding, s)
        out.append(result.switching)
    return out


@pytest.mark.parametrize('s', [0.3, -0.02, 0.0])
def test_power_term_is_the_papers(s):
    (u_sw,) = switching_part(SmcGains(switching_gain=5.0, exponent=0.5), s)
    expected = -5.0 * abs(s) ** 0.5 * math.copysign(1.0, s) / C if s else 0.0
    assert_allclose(u_sw, expected, rtol=1e-12)


@pytest.mark.parametrize('s, expected', [(0.01, -5.0 * 0.2), (-0.02, 5.0 * 0.4), (0.3, -5.0),
                                         (-7.0, 5.0)], ids=['inside', 'inside-neg', 'out', 'out-neg'])
def test_boundary_layer_is_a_saturated_linear_term(s, expected):
    (u_sw,) = switching_part(SmcGains(switching='boundary_layer', boundary_layer=0.05), s)
    assert_allclose(u_sw * C, expected, rtol=1e-12)


def test_super_twisting_integrates_the_sign_of_s():
    gains = SmcGains(switching='super_twisting', switching_gain=4.0, super_twisting_gain=10.0)
    u = switching_part(gains, 0.04, times=(0.0, 0.001, 0.003))
    root = -4.0 * math.sqrt(0.04)
    # v starts at 0; after each sample it has integrated -K2 sgn(s) over the elapsed time.
    assert_allclose(np.array(u) * C, [root, root - 0.01, root - 0.03], rtol=1e-12)


def bench_run(switching: str, feedback: str) -> dict:
    settings = dict(EXTENDED_CONDITIONS, duration=10.0, feedback=feedback, switching=switching,
                    boundary_layer=1.0)
    settings['lambda'] = 10.0
    result = simulate('dismc', settings)
    late = result.time >= 5.0
    return {'chattering': result.metrics['chattering'], 'rms_error': result.metrics['rms_error'],
            'max_sliding': float(np.max(np.abs(result.sliding[late])))}


def test_boundary_layer_removes_the_chattering_observer_noise_causes():
    power = bench_run('power', 'observer')
    layer = bench_run('boundary_layer', 'observer')
    assert_allclose([power['chattering'], layer['chattering']], [0.6135, 0.08791], rtol=0.02)
    assert layer['chattering'] < 0.2 * power['chattering']
    # Same tracking: the layer trades |s| (inside the layer) for a smooth voltage, not accuracy.
    assert_allclose(layer['rms_error'], power['rms_error'], rtol=0.01)
    assert layer['max_sliding'] < 1.0


def test_super_twisting_holds_the_sliding_variable_tighter_with_the_true_state():
    power = bench_run('power', 'true_state')
    twisting = bench_run('super_twisting', 'true_state')
    assert twisting['max_sliding'] < 0.1 * power['max_sliding']
    assert_allclose(twisting['max_sliding'], 2.455e-05, rtol=0.05)
    # At 1 kHz its explicit sgn integrator toggles every sample: the voltage increments do not
    # shrink with s, so this metric is not where super-twisting helps (docs/damping.md).
    assert twisting['chattering'] > power['chattering']
