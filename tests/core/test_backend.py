"""One definition, two arithmetics: every part of the laws and the rig on arrays is, element by element,
the same part on floats, bit for bit (flm_core.backend)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from flm_core.backend import ARRAY, SCALAR, libm_power
from flm_core.laws import SWITCHING_TERMS, SmcGains, clamp_output, integrate_error
from flm_core.model import FlexibleLinkParameters
from flm_core.observers import make_observer
from flm_core.plant import amplifier_output, interlock

RNG = np.random.default_rng(3)
S = np.concatenate([[0.0, -0.0, 1e-300, -1e-300, 0.05, -0.05, 1.0], RNG.normal(scale=0.1, size=500),
                    RNG.normal(scale=1e-6, size=500)])
GAINS = SmcGains(switching_gain=5.0, exponent=0.37, boundary_layer=0.05, super_twisting_gain=10.0)


def _same(array_values, scalar_values) -> None:
    array_values = np.asarray(array_values, dtype=float)
    scalar_values = np.asarray(scalar_values, dtype=float)
    np.testing.assert_array_equal(array_values, scalar_values)


@pytest.mark.parametrize('name', SWITCHING_TERMS)
@pytest.mark.parametrize('dt', [0.0, 1e-3], ids=['first-sample', 'later'])
def test_each_switching_term_on_arrays_is_the_float_term(name, dt):
    term = SWITCHING_TERMS[name]
    twist = RNG.normal(scale=0.01, size=S.shape)
    got, got_twist = term(ARRAY, GAINS, S, dt, twist)
    expected = [term(SCALAR, GAINS, s, dt, v) for s, v in zip(S.tolist(), twist.tolist())]
    _same(got, [e[0] for e in expected])
    _same(got_twist, [e[1] for e in expected])


def test_per_run_gains_broadcast_elementwise():
    gains = SimpleNamespace(switching_gain=RNG.uniform(0, 10, S.shape),
                            exponent=RNG.uniform(0.1, 0.9, S.shape))
    power = SWITCHING_TERMS['power']
    got, _ = power(ARRAY, gains, S, 1e-3, 0.0)
    expected = [power(SCALAR, SimpleNamespace(switching_gain=k, exponent=p), s, 1e-3, 0.0)[0]
                for k, p, s in zip(gains.switching_gain.tolist(), gains.exponent.tolist(), S.tolist())]
    _same(got, expected)


@pytest.mark.parametrize('anti_windup', [True, False])
def test_integral_step_on_arrays_is_the_float_step(anti_windup):
    n = S.size
    integral, last = RNG.normal(size=n), RNG.normal(size=n)
    high, low = RNG.random(n) < 0.3, np.zeros(n, dtype=bool)
    low[~high] = RNG.random(int((~high).sum())) < 0.3
    got = integrate_error(ARRAY, integral, 0.002, 0.001, S, last, anti_windup, high, low)
    expected = [integrate_error(SCALAR, i, 0.002, 0.001, e, le, anti_windup, h, lo)
                for i, e, le, h, lo in zip(integral.tolist(), S.tolist(), last.tolist(), high.tolist(),
                                           low.tolist())]
    _same(got, expected)
    # clamped high with e < 0 (or low with e >= 0): nothing integrated
    skipped = np.where(S < 0, high, low)
    assert anti_windup == bool(np.all(got[skipped] == integral[skipped]))
    assert integrate_error(SCALAR, 1.5, 0.001, 0.001, 0.2, 0.1, True, False, False) == 1.5   # same stamp


def test_clamp_and_amplifier_on_arrays_are_the_float_rules():
    raw = np.concatenate([S * 40.0, [math.inf, -math.inf, math.nan, 12.0, -12.0, 10.0]])
    latched = RNG.random(raw.size) < 0.2
    voltage, high, low = clamp_output(ARRAY, raw, 10.0)
    expected = [clamp_output(SCALAR, r, 10.0) for r in raw.tolist()]
    finite = np.isfinite(raw)
    _same(voltage[finite], [e[0] for e, f in zip(expected, finite) if f])
    np.testing.assert_array_equal(high, [e[1] for e in expected])
    np.testing.assert_array_equal(low, [e[2] for e in expected])
    applied, rejected, saturated = amplifier_output(ARRAY, raw, 10.0, latched)
    expected = [amplifier_output(SCALAR, r, 10.0, bool(h)) for r, h in zip(raw.tolist(), latched.tolist())]
    for column, values in enumerate((applied, rejected, saturated)):
        np.testing.assert_array_equal(values, [e[column] for e in expected])
    assert amplifier_output(SCALAR, math.nan, 10.0, False) == (0.0, True, False)
    assert amplifier_output(SCALAR, 25.0, 10.0, False) == (10.0, False, True)
    assert amplifier_output(SCALAR, 25.0, 10.0, True) == (0.0, False, False)
    np.testing.assert_array_equal(interlock(ARRAY, raw[:6] / 100.0, 0.05, latched[:6]),
                                  [interlock(SCALAR, a, 0.05, bool(h))
                                   for a, h in zip((raw[:6] / 100.0).tolist(), latched[:6].tolist())])


def test_scalar_clip_is_min_max():
    for x in [-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0, math.nan, math.inf, -math.inf]:
        expected = min(1.0, max(-1.0, x))
        assert SCALAR.clip(x, -1.0, 1.0) == expected


def test_libm_power_takes_an_exponent_per_element():
    base = RNG.random(2000) * 10.0 ** RNG.uniform(-300, 5, 2000)
    exponent = np.where(RNG.random(2000) < 0.5, 0.5, RNG.uniform(0.05, 0.95, 2000))
    _same(libm_power(base, exponent), [b ** p for b, p in zip(base.tolist(), exponent.tolist())])


@pytest.mark.parametrize('settings', [{}, {'observer.disturbance_state': False},
                                      {'observer.type': 'super_twisting'},
                                      {'observer.type': 'super_twisting', 'observer.st_model': False}],
                         ids=['kalman-5', 'kalman-4', 'st-model', 'st-differentiator'])
def test_array_matvec_is_numpys_product_per_run(settings):
    """The observers' matrix-vector products on a batch are, per run, numpy's ``matrix @ v``."""
    observer = make_observer(settings, FlexibleLinkParameters(), 1e-3)
    matrices = [observer.phi] + ([observer.gain, observer.h] if hasattr(observer, 'gain') else [])
    for runs in (1, 3, 64, 1000):
        rng = np.random.default_rng(runs)
        for matrix in matrices:
            n = matrix.shape[1]
            vectors = rng.standard_normal((runs, n)) * 10.0 ** rng.uniform(-4, 1, (runs, n))
            np.testing.assert_array_equal(ARRAY.matvec(matrix, vectors),
                                          np.array([SCALAR.matvec(matrix, v) for v in vectors]))
