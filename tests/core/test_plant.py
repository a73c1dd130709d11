"""The simulated rig: presets, encoder quantization, amplifier clamp, gauge noise, interlock, uncertainty,
and the plant-model seam (make_plant, LINK_MODELS, a plant of more than four states)."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from modal_models import GAUGE_WEIGHT, oscillator_builder, oscillator_link_model
from numpy.testing import assert_allclose

from flm_core.errors import FlmParameterError
from flm_core.link_model import lumped_link_model
from flm_core.plant import LINK_MODELS, FlexibleLinkPlant, PlantSettings, make_plant, plant_specs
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


def test_the_plant_own_disturbance_increments_are_the_whole_run_ones():
    # The plant computes them a block of samples at a time; stepped across block boundaries and
    # a reset, it must be the run driven by the increments of the whole run's times at once.
    settings = PlantSettings.from_mapping({'disturbance.enabled': True})
    own, given = FlexibleLinkPlant(settings, 1e-3), FlexibleLinkPlant(settings, 1e-3)
    samples = 2600
    times = (np.arange(samples, dtype=np.int64) * 1_000_000) * 1e-9
    increments = given.stepper.disturbance_increment(times)
    commands = np.sin(np.arange(samples) * 0.01)
    for _ in range(2):
        states = []
        for k in range(samples):
            own.step(float(commands[k]))
            given.step(float(commands[k]), increments[k])
            states.append((own.values, given.values))
        assert all(a == b for a, b in states)
        assert np.ptp([a[0] for a, _ in states]) > 0.0
        own.reset()
        given.reset()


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


# ------------------------------------------------------------------------------ the plant-model seam
def test_make_plant_builds_the_lumped_rig_from_settings_or_names():
    settings_ = PlantSettings.from_mapping({'preset': 'bench', 'disturbance.enabled': True})
    by_settings = make_plant(settings_, DT)
    by_names = make_plant({'preset': 'bench', 'disturbance.enabled': True}, DT)
    assert settings_.link_model is lumped_link_model and LINK_MODELS['lumped']({}) is lumped_link_model
    assert by_settings.model.name == 'lumped' and by_settings.model.n_states == 4
    for k in range(300):
        assert by_settings.step(3.0 * math.sin(0.02 * k)) == by_names.step(3.0 * math.sin(0.02 * k))
    assert by_settings.values == by_names.values
    assert by_settings.joints is by_settings.values     # the lumped state is the joint coordinates
    assert by_settings.measure() == by_names.measure()


def test_make_plant_refuses_bad_settings_by_name():
    with pytest.raises(FlmParameterError, match="'deflection_limit'"):
        make_plant({'deflection_limit': -1.0}, DT)


def modal(extra=1, **overrides):
    """A plant on the synthetic model of 4 + 2 extra states, built through the seam's field."""
    settings_ = PlantSettings.from_mapping(overrides)
    return FlexibleLinkPlant(replace(settings_, link_model=oscillator_builder(extra)({})), DT)


@pytest.mark.parametrize('extra', [1, 2], ids=['6-state', '8-state'])
def test_an_n_state_plant_reports_joint_coordinates(extra):
    plant = modal(extra, initial_state=[0.1, 0.02, -0.3, 0.5], **{'disturbance.enabled': True})
    n = 4 + 2 * extra
    model = plant.model
    assert model.n_states == n and len(plant.values) == n and plant.state.shape == (n,)
    assert plant.joints == (0.1, 0.02, -0.3, 0.5)       # reset lifts initial_state exactly
    for k in range(500):
        plant.step(2.0 * math.sin(0.01 * k))
    assert len(plant.joints) == 4
    assert_allclose(plant.joints, model.joint_map @ plant.state, rtol=1e-14, atol=1e-16)
    # the oscillators are moving, so alpha is more than the first mode's coordinate
    assert abs(plant.joints[1] - plant.values[1]) > 1e-6
    assert plant.k == 500 and plant.t == 500 * DT


def test_an_n_state_gauge_reads_its_gauge_row_and_the_encoder_the_hub():
    plant = modal(2, **{'strain_gauge.gain': 1.5, 'encoder.counts_per_rev': 4096})
    plant.state = [0.3, 0.01, 0.0, 0.0, 0.002, 0.0, -0.001, 0.0]
    assert plant.joints[1] == pytest.approx(0.011, rel=1e-15)
    reading = plant.measure()
    raw = 0.01 + GAUGE_WEIGHT * (0.002 - 0.001)
    assert plant.gauge_raw() == pytest.approx(raw, rel=1e-15)
    assert reading.gauge_deflection == pytest.approx(1.5 * raw, rel=1e-15)
    quantum = 2 * math.pi / 4096
    assert reading.encoder_angle == round(0.3 / quantum) * quantum


def test_the_interlock_watches_alpha_of_the_joint_map():
    """The first mode's coordinate alone stays inside the limit; alpha (with the oscillator) does not."""
    plant = modal(1, preset='bench', initial_state=[0.0, 0.45, 0.0, 0.0])
    plant.state = [0.0, 0.45, 0.0, 0.0, 0.2, 0.0]
    plant.step(0.0)
    assert abs(plant.values[1]) < 0.5 < abs(plant.joints[1])
    assert plant.interlock_latched and plant.interlock_trips == 1
    assert plant.step(5.0) == 0.0
    plant.reset()
    assert not plant.interlock_latched and plant.joints == (0.0, 0.45, 0.0, 0.0)


def test_the_settings_table_chooses_the_link_model(monkeypatch):
    """PlantSettings.from_mapping builds the plant of the LINK_MODELS entry (the lumped one here,
    replaced by the synthetic model): what a second model will be, one entry of the table."""
    monkeypatch.setitem(LINK_MODELS, 'lumped', oscillator_builder(1))
    plant = make_plant({'uncertainty.k_stiff': 1.5}, DT)
    assert plant.model.name == 'oscillators1'
    expected = oscillator_link_model(plant.settings.simulated, 1)
    np.testing.assert_array_equal(plant.model.amat, expected.amat)
    np.testing.assert_array_equal(plant.stepper.phi, ZeroOrderHoldStepper(expected, DT).phi)
