"""Observers of issue 8: Kalman design numbers, convergence from a wrong estimate, bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import quad_vec
from scipy.linalg import expm

from flm_core.errors import FlmParameterError
from flm_core.model import FlexibleLinkParameters, state_space
from flm_core.observers import (
    ENCODER_QUANTIZATION_STD,
    OBSERVER_SPECS,
    KalmanObserver,
    ObserverSettings,
    SuperTwistingObserver,
    make_observer,
)
from flm_core.plant import FlexibleLinkPlant, PlantSettings
from flm_core.stepper import ZeroOrderHoldStepper

DT = 1e-3
NOMINAL = FlexibleLinkParameters()
WRONG_START = [0.05, -0.02, 0.8, -1.5]


def voltage(k: int) -> float:
    """A persistently exciting open-loop voltage that keeps the link well inside its limits."""
    t = k * DT
    return 0.3 * math.sin(1.3 * t) + 0.2 * math.sin(7.0 * t)


def open_loop(observer, steps: int, plant_settings=None, d0: float = 0.0):
    """Drive a plant open loop, feed the observer each sample; return (true states, estimates)."""
    settings = plant_settings or PlantSettings.from_mapping({'initial_state': [0.0, 0.0, 0.0, 0.0]})
    plant = FlexibleLinkPlant(settings, DT)
    states, estimates, disturbances = [], [], []
    for k in range(steps):
        reading = plant.measure()
        est = observer.update((reading.encoder_angle, reading.gauge_deflection), plant.applied_voltage)
        states.append(plant.state.copy())
        estimates.append(est.state)
        disturbances.append(est.disturbance)
        u = voltage(k)
        # A constant input disturbance d0 enters the plant like the voltage; the observer is told
        # only the applied voltage u.
        plant.state = plant.stepper.phi @ plant.state + plant.stepper.gamma * (u + d0)
        plant.k += 1
        plant.applied_voltage = u
    return np.array(states), np.array(estimates), np.array(disturbances)


@pytest.mark.parametrize('disturbance_state', [True, False], ids=['augmented', 'plain'])
def test_kalman_error_dynamics_are_stable_and_gain_is_the_dare_limit(disturbance_state):
    settings = ObserverSettings(disturbance_state=disturbance_state)
    observer = KalmanObserver(NOMINAL, DT, settings=settings)
    n = 5 if disturbance_state else 4
    assert observer.phi.shape == (n, n)
    assert np.max(np.abs(np.linalg.eigvals(observer.error_dynamics()))) < 1.0
    # The time-varying Riccati recursion converges to the steady-state covariance and gain.
    r = np.diag([settings.encoder_noise_std ** 2, settings.gauge_noise_std ** 2])
    p = np.eye(n) * 1e-2
    h, phi, q = observer.h, observer.phi, observer.process_covariance
    for _ in range(8000):
        gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)
        p = phi @ (p - gain @ h @ p) @ phi.T + q
    assert_allclose(p, observer.covariance, rtol=1e-6, atol=1e-14)
    assert_allclose(observer.gain, p @ h.T @ np.linalg.inv(h @ p @ h.T + r), rtol=1e-6, atol=1e-12)


def test_kalman_process_covariance_is_the_van_loan_integral():
    settings = ObserverSettings(process_noise=(0.3, 0.7), disturbance_noise=0.2)
    observer = KalmanObserver(NOMINAL, DT, settings=settings)
    amat, bvec = state_space(NOMINAL)
    a_aug = np.zeros((5, 5))
    a_aug[:4, :4] = amat
    a_aug[:4, 4] = bvec
    noise = np.diag([0.0, 0.0, 0.3 ** 2, 0.7 ** 2, 0.2 ** 2])
    expected, _ = quad_vec(lambda tau: expm(a_aug * tau) @ noise @ expm(a_aug * tau).T, 0.0, DT,
                           epsabs=1e-18, epsrel=1e-10)
    assert_allclose(observer.process_covariance, expected, rtol=1e-8, atol=1e-20)
    # The augmented transition is the ZOH model with the disturbance entering like the voltage.
    stepper = ZeroOrderHoldStepper(NOMINAL, DT)
    assert_allclose(observer.phi[:4, :4], stepper.phi, rtol=1e-10, atol=1e-14)
    assert_allclose(observer.phi[:4, 4], stepper.gamma, rtol=1e-10, atol=1e-14)
    assert_allclose(observer.gamma[:4], stepper.gamma)


@pytest.mark.parametrize('observer_type', ['kalman', 'super_twisting'])
def test_error_converges_from_a_wrong_initial_estimate(observer_type):
    observer = make_observer({'observer.type': observer_type}, NOMINAL, DT,
                             initial_estimate=WRONG_START)
    states, estimates, _ = open_loop(observer, 4000)
    error = estimates - states
    assert_allclose(error[0], np.array(WRONG_START) - states[0], atol=0.1)
    start = np.abs(error[0])
    end = np.abs(error[-500:]).max(axis=0)
    # Ideal sensors (paper preset defaults): positions to 1e-5 rad, rates to 1e-3 rad/s within 3.5 s.
    assert np.all(end[:2] < 1e-5), end
    assert np.all(end[2:] < 1e-3), end
    assert np.all(end < 1e-2 * start)


def test_kalman_on_the_bench_sensors_estimates_within_the_noise():
    bench = PlantSettings.from_mapping({'preset': 'bench', 'initial_state': [0.0, 0.0, 0.0, 0.0]})
    observer = KalmanObserver(NOMINAL, DT, initial_estimate=WRONG_START)
    states, estimates, _ = open_loop(observer, 6000, bench)
    rms = np.sqrt(np.mean((estimates - states)[2000:] ** 2, axis=0))
    # Better than the raw sensors (quantization q/sqrt(12) = 4.4e-4, gauge 5e-4 rad).
    assert rms[0] < 0.5 * ENCODER_QUANTIZATION_STD
    assert rms[1] < 0.5 * 5e-4
    assert np.all(rms[2:] < 0.02), rms


def test_kalman_disturbance_state_converges_to_a_constant_input_disturbance():
    observer = KalmanObserver(NOMINAL, DT)
    _, estimates, disturbance = open_loop(observer, 8000, d0=0.05)
    assert_allclose(disturbance[-1000:], 0.05, atol=2e-3)
    plain = KalmanObserver(NOMINAL, DT, settings=ObserverSettings(disturbance_state=False))
    _, _, none = open_loop(plain, 10, d0=0.05)
    assert np.all(np.isnan(none))


def test_model_free_super_twisting_differentiates_the_hub_angle():
    settings = ObserverSettings(type='super_twisting', st_model=False, st_lipschitz=(2.0, 2.0))
    observer = SuperTwistingObserver(NOMINAL, DT, settings=settings)
    t = np.arange(6000) * DT
    rates = []
    for tk in t:
        rates.append(observer.update((math.sin(tk), 0.5 * math.cos(2 * tk)), 0.0).state[2:])
    rates = np.array(rates)
    late = t > 2.0
    # Levant's differentiator: |x_dot - z1| of order L * dt for exact samples.
    assert_allclose(rates[late, 0], np.cos(t[late]), atol=1e-2)
    assert_allclose(rates[late, 1], -np.sin(2 * t[late]), atol=1e-2)


def test_first_update_starts_from_the_measurement_without_prediction():
    for observer in (KalmanObserver(NOMINAL, DT), SuperTwistingObserver(NOMINAL, DT)):
        est = observer.update((0.3, -0.01), 123.0)
        assert_allclose(est.state, [0.3, -0.01, 0.0, 0.0], atol=1e-12)
        assert_allclose(est.innovation, [0.0, 0.0], atol=1e-12)
        assert observer.samples == 1
        observer.reset([0.1, 0.0, 0.0, 0.0])
        assert observer.samples == 0
        assert_allclose(observer.update((0.1, 0.0), 0.0).state[0], 0.1, atol=1e-12)


@pytest.mark.parametrize('measurement', [(math.nan, 0.0), (0.0, math.inf), (0.0,), (0.0, 0.0, 0.0)],
                         ids=['nan', 'inf', 'short', 'long'])
def test_bad_measurement_is_refused_with_a_clear_error(measurement):
    observer = KalmanObserver(NOMINAL, DT)
    with pytest.raises(ValueError, match='must be two finite numbers'):
        observer.update(measurement, 0.0)


def test_non_finite_voltage_after_the_first_sample_is_refused():
    observer = SuperTwistingObserver(NOMINAL, DT)
    observer.update((0.0, 0.0), math.nan)  # ignored on the first sample
    with pytest.raises(ValueError, match="applied voltage nan must be finite"):
        observer.update((0.0, 0.0), math.nan)


@pytest.mark.parametrize('values, message', [
    ({'observer.type': 'luenberger'}, "'observer.type' = 'luenberger' must be one of kalman"),
    ({'observer.gauge_noise_std': 0.0}, "'observer.gauge_noise_std' = 0.0 is outside"),
    ({'observer.process_noise': [1.0]}, 'must have exactly 2 elements'),
    ({'observer.bogus': 1.0}, "unknown parameter 'observer.bogus'"),
], ids=['type', 'noise', 'length', 'unknown'])
def test_bad_settings_are_refused(values, message):
    with pytest.raises(FlmParameterError, match=message):
        make_observer(values, NOMINAL, DT)


def test_bad_initial_estimate_and_sample_time_are_refused():
    with pytest.raises(FlmParameterError, match='initial estimate'):
        KalmanObserver(NOMINAL, DT, initial_estimate=[0.0, 0.0])
    with pytest.raises(ValueError, match="sample time 'dt'"):
        KalmanObserver(NOMINAL, 0.0)


def test_settings_round_trip_through_the_spec_names():
    values = OBSERVER_SPECS.defaults()
    settings = ObserverSettings.from_mapping(values)
    assert settings == ObserverSettings()
    assert make_observer({}, NOMINAL, DT).name == 'kalman'
    assert make_observer({'observer.type': 'super_twisting'}, NOMINAL, DT).name == 'super_twisting'
