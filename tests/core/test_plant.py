"""The simulated rig: presets, encoder quantization, amplifier clamp, gauge noise, interlock, uncertainty."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from flm_core.errors import FlmParameterError
from flm_core.plant import FlexibleLinkPlant, PlantSettings, plant_specs
from flm_core.stepper import ZeroOrderHoldStepper

SETTINGS = settings(deadline=None, database=None, max_examples=100)
DT = 1e-3


def make(preset='paper', **overrides):
    return FlexibleLinkPlant(PlantSettings.from_mapping({'preset': preset, **overrides}), DT)


def test_paper_preset_is_ideal():
    values = plant_specs('paper').defaults()
    assert values['encoder.counts_per_rev'] == 0
    assert values['strain_gauge.noise_std'] == 0.0
    assert values['amplifier.voltage_limit'] == 1000.0
    assert values['initial_state'] == [0.1, 0.0, 0.0, 0.0]
    assert values['disturbance.enabled'] is False


def test_bench_preset_values():
    values = plant_specs('bench').defaults()
    assert values['encoder.counts_per_rev'] == 4096
    assert values['amplifier.voltage_limit'] == 10.0
    assert values['strain_gauge.noise_std'] == 5e-4


def test_unknown_preset_is_refused():
    with pytest.raises(FlmParameterError, match="'preset' = 'lab' must be one of paper, bench"):
        plant_specs('lab')


BENCH = make('bench')


@SETTINGS
@given(theta=st.floats(-20.0, 20.0, allow_nan=False))
def test_bench_encoder_quantizes_to_4096_counts_per_rev(theta):
    plant = BENCH
    plant.state = np.array([theta, 0.0, 0.0, 0.0])
    quantum = 2 * math.pi / 4096
    reading = plant.measure().encoder_angle
    counts = reading / quantum
    assert abs(counts - round(counts)) < 1e-6
    assert abs(reading - theta) <= quantum / 2 + 1e-12


def test_paper_encoder_is_exact():
    assert make(initial_state=[0.123456789, 0.0, 0.0, 0.0]).measure().encoder_angle == 0.123456789


@pytest.mark.parametrize('command,applied', [(25.0, 10.0), (-25.0, -10.0), (3.0, 3.0), (10.0, 10.0)])
def test_bench_amplifier_clamps_to_ten_volts(command, applied):
    plant = make('bench')
    assert plant.step(command) == applied
    assert plant.saturated_samples == (1 if abs(command) > 10.0 else 0)


def test_clamped_voltage_is_what_moves_the_plant():
    plant, reference = make('bench'), make('bench')
    plant.step(25.0)
    reference.step(10.0)
    assert_allclose(plant.state, reference.state, rtol=0, atol=0)


@pytest.mark.parametrize('command', [math.nan, math.inf, -math.inf, 'abc', None])
def test_non_finite_command_applies_zero_volts_and_is_counted(command):
    plant, reference = make(), make()
    assert plant.step(command) == 0.0
    reference.step(0.0)
    assert plant.rejected_commands == 1
    assert_allclose(plant.state, reference.state, rtol=0, atol=0)


def test_gauge_noise_is_seeded_and_reproducible():
    a, b, c = make('bench', noise_seed=7), make('bench', noise_seed=7), make('bench', noise_seed=8)
    first = [a.measure().gauge_deflection for _ in range(100)]
    assert first == [b.measure().gauge_deflection for _ in range(100)]
    assert first != [c.measure().gauge_deflection for _ in range(100)]
    a.reset()
    assert first == [a.measure().gauge_deflection for _ in range(100)]


def test_gauge_noise_has_the_set_standard_deviation():
    plant = make('bench', noise_seed=3)
    readings = np.array([plant.measure().gauge_deflection for _ in range(20_000)])
    # alpha = 0, so the readings are the noise; 20000 samples give std to about 0.5 %.
    assert abs(readings.mean()) < 4 * 5e-4 / math.sqrt(20_000)
    assert_allclose(readings.std(), 5e-4, rtol=0.03)


def test_gauge_gain_scales_the_reading():
    plant = make(initial_state=[0.0, 0.02, 0.0, 0.0], **{'strain_gauge.gain': 1.5})
    assert_allclose(plant.measure().gauge_deflection, 0.03, rtol=1e-15)


def test_interlock_latches_zero_volts_until_reset():
    plant = make('bench', initial_state=[0.0, 0.49, 0.0, 20.0])
    plant.step(0.0)
    assert plant.interlock_latched and plant.interlock_trips == 1
    assert plant.step(5.0) == 0.0
    plant.reset()
    assert not plant.interlock_latched
    assert plant.step(5.0) == 5.0


def test_time_is_sample_count_times_dt():
    plant = make()
    for _ in range(1234):
        plant.step(0.0)
    assert plant.k == 1234
    assert plant.t == 1234 * DT


def test_uncertainty_changes_the_simulated_plant_only():
    settings_ = PlantSettings.from_mapping({'uncertainty.k_stiff': 1.5, 'uncertainty.j_eq': 0.8})
    assert settings_.nominal.k_stiff == 1.3522
    assert_allclose([settings_.simulated.k_stiff, settings_.simulated.j_eq], [1.3522 * 1.5, 0.0026 * 0.8],
                    rtol=1e-15)
    plant = FlexibleLinkPlant(settings_, DT)
    expected = ZeroOrderHoldStepper(settings_.simulated, DT)
    assert_allclose(plant.stepper.phi, expected.phi, rtol=0, atol=0)


def test_disturbance_settings_build_the_disturbance():
    values = PlantSettings.from_mapping({'disturbance.enabled': True, 'disturbance.bias': [0, 0, 0.5, 0]})
    assert values.disturbance.bias == (0.0, 0.0, 0.5, 0.0)
    assert values.disturbance.amplitude == (0.02,) * 4
    assert PlantSettings.from_mapping({'disturbance.bias': [0, 0, 0.5, 0]}).disturbance is None


@pytest.mark.parametrize('overrides,name', [
    ({'encoder.counts_per_rev': -1}, 'encoder.counts_per_rev'),
    ({'encoder.counts_per_rev': 4096.0}, 'encoder.counts_per_rev'),
    ({'amplifier.voltage_limit': 0.0}, 'amplifier.voltage_limit'),
    ({'strain_gauge.noise_std': math.nan}, 'strain_gauge.noise_std'),
    ({'initial_state': [0.0, 0.0, 0.0]}, 'initial_state'),
    ({'uncertainty.k_stiff': 0.0}, 'uncertainty.k_stiff'),
    ({'gauge': 1.0}, 'gauge'),
])
def test_plant_settings_refuse_bad_values_naming_them(overrides, name):
    with pytest.raises(FlmParameterError, match=rf"'{name}'"):
        PlantSettings.from_mapping(overrides)
