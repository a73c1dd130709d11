"""Reference trajectories: the printed eqs 28-29, and analytic derivatives against finite differences."""
from __future__ import annotations

import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from flm_core.errors import FlmParameterError
from flm_core.references import Chirp, PaperReference, SmoothStep, SquareWave, make_reference

SETTINGS = settings(deadline=None, database=None, max_examples=100)
H = 1e-6
EPS = 2.0 ** -52
amplitudes = st.floats(-2.0, 2.0, allow_nan=False)

papers = st.builds(PaperReference, amplitudes, amplitudes, st.floats(0.0, 5.0))
steps = st.builds(SmoothStep, amplitudes, amplitudes, st.floats(0.0, 10.0), st.floats(0.05, 5.0))
squares = st.builds(SquareWave, amplitudes, st.floats(0.5, 20.0), amplitudes, st.floats(0.05, 5.0))
chirps = st.builds(Chirp, amplitudes, st.floats(0.0, 1.0), st.floats(0.0, 2.0), st.floats(1.0, 30.0),
                   amplitudes)


def third_derivative_bound(reference) -> float:
    """An upper bound on the third derivative of each generator (a quintic's peaks at 60 span/T^3)."""
    if isinstance(reference, PaperReference):
        return math.hypot(reference.sin_amplitude, reference.cos_amplitude) * reference.frequency ** 3
    if isinstance(reference, SmoothStep):
        span = abs(reference.final - reference.initial)
        return 60.0 * span / reference.transition_time ** 3
    if isinstance(reference, SquareWave):
        duration = min(reference.transition_time, 0.5 * reference.period)
        return 60.0 * 2.0 * abs(reference.amplitude) / duration ** 3
    omega = 2 * math.pi * max(reference.f0, reference.f1)
    omega_dot = 2 * math.pi * abs(reference.f1 - reference.f0) / reference.sweep_time
    return abs(reference.amplitude) * (omega ** 3 + 3.0 * omega * omega_dot)


def check_derivatives(reference, t):
    """Central differences of y_d and its first derivative against the analytic derivatives.

    For a smooth function the truncation error of a central difference is h^2/6 times the third
    derivative M3; where the third derivative jumps (the ends of a quintic move) the difference of the
    first derivative is off by up to h/4 times the jump, so the bound on the second derivative is
    h M3. Rounding of t (and of the phase, about t times the rate) adds about eps (1 + |t|) / h times
    the values.
    """
    bound3 = third_derivative_bound(reference)
    y_m, dy_m, _ = reference(t - H)
    y_p, dy_p, _ = reference(t + H)
    y, dy, ddy = reference(t)
    rounding = 4.0 * EPS * (1.0 + abs(t)) / H
    assert abs((y_p - y_m) / (2 * H) - dy) <= H * H * bound3 + rounding * (1.0 + abs(y) + abs(dy))
    assert abs((dy_p - dy_m) / (2 * H) - ddy) <= H * bound3 + rounding * (1.0 + abs(dy) + abs(ddy))


@SETTINGS
@given(reference=papers, t=st.floats(0.0, 100.0))
def test_paper_reference_derivatives(reference, t):
    check_derivatives(reference, t)


@SETTINGS
@given(reference=steps, t=st.floats(0.0, 20.0))
def test_smooth_step_derivatives(reference, t):
    check_derivatives(reference, t)


@SETTINGS
@given(reference=squares, t=st.floats(0.0, 60.0))
def test_square_wave_derivatives(reference, t):
    check_derivatives(reference, t)


@SETTINGS
@given(reference=chirps, t=st.floats(0.0, 60.0))
def test_chirp_derivatives(reference, t):
    # y_d'' jumps at the end of the sweep (the frequency stops rising): not differentiable there.
    assume(abs(t - reference.sweep_time) > 10 * H)
    check_derivatives(reference, t)


def test_paper_reference_is_eqs_28_and_29():
    reference = PaperReference()
    for t in (0.0, 0.7, 3.0, 25.0):
        y, dy, ddy = reference(t)
        assert_allclose(y, 0.3 * math.sin(0.5 * t) + 0.2 * math.cos(0.5 * t), rtol=1e-15)
        assert_allclose(dy, 0.15 * math.cos(0.5 * t) - 0.1 * math.sin(0.5 * t), rtol=1e-14, atol=1e-16)
        # y_d'' is not printed: differentiating eq 29 gives -0.075 sin(0.5 t) - 0.05 cos(0.5 t).
        assert_allclose(ddy, -0.075 * math.sin(0.5 * t) - 0.05 * math.cos(0.5 * t), rtol=1e-14,
                        atol=1e-16)


def test_smooth_step_holds_its_end_values():
    step = SmoothStep(initial=0.1, final=-0.4, start_time=1.0, transition_time=0.5)
    assert step(0.5) == (0.1, 0.0, 0.0)
    assert step(1.5) == (-0.4, 0.0, 0.0)
    assert step(9.0) == (-0.4, 0.0, 0.0)
    y, dy, _ = step(1.25)
    assert_allclose([y, dy], [-0.15, -0.5 * 1.875 / 0.5], rtol=1e-14)


def test_square_wave_levels():
    wave = SquareWave(amplitude=0.3, period=8.0, offset=0.1, transition_time=0.5)
    assert_allclose(wave(0.0), (-0.2, 0.0, 0.0), atol=1e-15)
    assert_allclose(wave(3.0), (0.4, 0.0, 0.0), atol=1e-15)
    assert_allclose(wave(7.0), (-0.2, 0.0, 0.0), atol=1e-15)
    assert_allclose(wave(11.0), (0.4, 0.0, 0.0), atol=1e-15)


def test_chirp_frequency_sweeps_linearly():
    chirp = Chirp(amplitude=1.0, f0=0.1, f1=1.1, sweep_time=10.0)
    # Instantaneous frequency at t is f0 + (f1 - f0) t / T: check it through y_d' = a w cos(phase).
    phase = 2 * math.pi * (0.1 * 5.0 + 0.5 * 0.1 * 25.0)
    assert_allclose(chirp(5.0)[1], 2 * math.pi * 0.6 * math.cos(phase), rtol=1e-12)
    assert_allclose(chirp(20.0)[1], 2 * math.pi * 1.1 * math.cos(
        2 * math.pi * (0.1 * 10 + 0.05 * 100) + 2 * math.pi * 1.1 * 10.0), rtol=1e-9)


@pytest.mark.parametrize('kind,cls', [('paper', PaperReference), ('step', SmoothStep),
                                      ('square', SquareWave), ('chirp', Chirp)])
def test_make_reference_builds_each_kind(kind, cls):
    reference = make_reference({'reference.type': kind, 'reference.amplitude': 0.25,
                                'switching_gain': 3.0})
    assert isinstance(reference, cls)


def test_make_reference_passes_the_values():
    step = make_reference({'reference.type': 'step', 'reference.offset': 0.05,
                           'reference.amplitude': 0.4, 'reference.start_time': 2.0,
                           'reference.transition_time': 0.25})
    assert step == SmoothStep(0.05, 0.4, 2.0, 0.25)


@pytest.mark.parametrize('values,name', [
    ({'reference.type': 'ramp'}, 'reference.type'),
    ({'reference.amplitude': float('nan')}, 'reference.amplitude'),
    ({'reference.period': 0.0}, 'reference.period'),
    ({'reference.bogus': 1.0}, 'reference.bogus'),
], ids=['type', 'nan', 'range', 'unknown'])
def test_make_reference_rejects_bad_values(values, name):
    with pytest.raises(FlmParameterError, match=name.replace('.', r'\.')):
        make_reference(values)
