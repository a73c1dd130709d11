"""The spillover study's cases, verdicts and goals (flm_core.spillover)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from flm_core.errors import FlmParameterError
from flm_core.simulation import SimulationResult
from flm_core.spillover import (
    DIVERGED_ERROR,
    LIMIT_CYCLE_FLOOR,
    PLANTS,
    SPILLOVER_CONDITIONS,
    SpilloverRow,
    classify,
    spillover_cases,
    spillover_metrics,
    study_from_rows,
)

RATE = 1000.0


def _result(alpha, error=None, voltage=None) -> SimulationResult:
    """A run of 20 s at 1 kHz with the given deflection, error and voltage signals."""
    time = np.arange(20_000) / RATE
    alpha = np.broadcast_to(alpha(time) if callable(alpha) else alpha, time.shape).astype(float)
    error = np.zeros_like(time) if error is None else np.broadcast_to(error, time.shape).astype(float)
    voltage = np.zeros_like(time) if voltage is None else voltage
    states = np.zeros((time.size, 4))
    states[:, 1] = alpha
    states[:, 0] = error
    reference = np.zeros((time.size, 3))
    metrics = {'rms_error': float(np.sqrt(np.mean(error ** 2))),
               'peak_deflection': float(np.abs(alpha).max()),
               'chattering': 0.0, 'peak_voltage': 0.0, 'max_abs_error': 0.0, 'rms_voltage': 0.0}
    return SimulationResult('ismc', time, states, voltage, voltage, reference, error, np.zeros_like(time),
                            states[-1], metrics=metrics)


def test_a_decaying_ringing_tracks():
    result = _result(lambda t: 0.01 * np.exp(-t) * np.sin(120.0 * t))
    assert classify(result, 0.5) == 'tracks'


def test_a_sustained_ringing_above_the_floor_is_a_limit_cycle():
    result = _result(lambda t: 10 * LIMIT_CYCLE_FLOOR * np.sin(120.0 * t))
    assert classify(result, 0.5) == 'limit cycle'


def test_a_sustained_ringing_below_the_floor_tracks():
    result = _result(lambda t: 0.2 * LIMIT_CYCLE_FLOOR * np.sin(120.0 * t))
    assert classify(result, 0.5) == 'tracks'


def test_a_slow_forced_deflection_is_no_limit_cycle():
    # the 1 rad/s disturbance's forced response is below the 5 rad/s ringing cut-off
    result = _result(lambda t: 0.01 * np.sin(1.0 * t))
    assert classify(result, 0.5) == 'tracks'


def test_a_deflection_past_the_interlock_limit_is_an_interlock():
    result = _result(lambda t: np.where(t > 3.0, 0.6, 0.0))
    assert classify(result, 0.5) == 'interlock'
    assert classify(result, 1.5) == 'tracks'


def test_an_error_that_never_settles_is_diverged():
    assert classify(_result(0.0, error=2 * DIVERGED_ERROR), 0.5) == 'diverged'
    assert classify(_result(0.0, error=0.5 * DIVERGED_ERROR), 0.5) == 'tracks'


def test_tail_metric_is_the_last_ten_seconds():
    result = _result(lambda t: np.where(t >= 10.0, 0.002, 1.0))
    metrics = spillover_metrics(result)
    assert metrics['rms_deflection_tail'] == pytest.approx(0.002)
    assert metrics['peak_deflection'] == 1.0


def test_the_study_covers_every_law_feedback_plant_and_disturbance():
    cases = spillover_cases()
    assert len(cases) == 4 * 2 * len(PLANTS) * 2
    assert len({case.key for case in cases}) == len(cases)
    assert [p.label for p in PLANTS][:2] == ['lumped', 'beam N=1 z=0']
    assert {p.settings.get('link_modes') for p in PLANTS} == {None, 1, 3, 5}
    case = spillover_cases(['dismc'], ['kalman'], ['beam N=5 z=0.02'], [True])[0]
    settings = case.settings(35.0)
    assert case.key == 'dismc_kalman_beam5_z0.02_dist'
    assert settings['link_model'] == 'beam' and settings['link_modes'] == 5
    assert settings['modal_damping'] == 0.02 and settings['disturbance.enabled'] is True
    assert settings['observer.type'] == 'kalman' and settings['preset'] == SPILLOVER_CONDITIONS['preset']
    assert settings['lambda'] == 10.0 and settings['duration'] == 35.0


@pytest.mark.parametrize('kwargs, message', [
    ({'controllers': ['pid']}, "controller 'pid' is not one of csmc, ismc, dcsmc, dismc"),
    ({'feedbacks': ['super_twisting']}, "feedback 'super_twisting' is not one of true_state, kalman"),
    ({'plants': ['beam N=2 z=0']}, "plant 'beam N=2 z=0' is not one of lumped, beam N=1 z=0"),
    ({'controllers': []}, 'needs at least one controller'),
    ({'disturbances': []}, 'needs at least one disturbance'),
], ids=['law', 'feedback', 'plant', 'no-law', 'no-disturbance'])
def test_a_name_outside_the_study_is_refused(kwargs, message):
    with pytest.raises(FlmParameterError, match=message):
        spillover_cases(**kwargs)


def test_nan_metrics_are_json_null():
    case = spillover_cases(['ismc'], ['true_state'], ['lumped'], [True])[0]
    study = study_from_rows([SpilloverRow(case, {k: math.nan for k in
                                                 ('rms_error', 'rms_deflection_tail', 'peak_deflection',
                                                  'chattering', 'peak_voltage')}, 'diverged')], 35.0)
    assert study.as_dict()['rows'][0]['metrics']['rms_error'] is None
    assert study.as_dict()['rows'][0]['verdict'] == 'diverged'
