"""The beam as the simulated plant: settings, the seam's factory, batch == single, refusals."""
from __future__ import annotations

import numpy as np
import pytest

from flm_core.errors import FlmParameterError
from flm_core.plant import PlantSettings, make_plant
from flm_core.simulation import simulate
from flm_core.sweep import MODEL_PARAMETERS, draw_factors, simulate_batch

BEAM = {'link_model': 'beam', 'link_modes': 3, 'modal_damping': 0.02}


def test_the_default_plant_is_the_lumped_model():
    plant = make_plant(PlantSettings.from_mapping({}), 1e-3)
    assert plant.model.name == 'lumped' and plant.model.n_states == 4


def test_a_beam_plant_has_2n_plus_2_states_and_reports_the_tip_angle():
    plant = make_plant(PlantSettings.from_mapping({**BEAM, 'initial_state': [0.1, 0.02, 0.0, 0.0]}), 1e-3)
    assert plant.model.name == 'beam' and plant.model.n_states == 8
    assert plant.joints == pytest.approx((0.1, 0.02, 0.0, 0.0), abs=0.0)
    q = plant.values[1:4]
    assert sum(q) == 0.02 and len(set(q)) == 3  # the static tip-load shape over three modes


@pytest.mark.parametrize('settings, message', [
    ({'link_model': 'rigid'}, "parameter 'link_model' = 'rigid' must be one of lumped, beam"),
    ({**BEAM, 'link_modes': 9}, "parameter 'link_modes' = 9 is outside the allowed range"),
    ({**BEAM, 'gauge_position': 0.42}, 'gauge_position'),
], ids=['model', 'modes', 'gauge-at-the-tip'])
def test_a_bad_link_setting_is_refused_when_the_settings_are_made(settings, message):
    with pytest.raises(FlmParameterError, match=message):
        PlantSettings.from_mapping(settings)


@pytest.mark.parametrize('controller, settings', [
    ('ismc', {'disturbance.enabled': True}),
    ('dismc', {'preset': 'bench', 'feedback': 'observer', 'disturbance.enabled': True}),
], ids=['ismc-disturbance', 'dismc-kalman-bench'])
def test_a_beam_sweep_run_equals_the_single_run(controller, settings):
    settings = {'duration': 1.0, **BEAM, **settings}
    factors = draw_factors(3, 0.2, seed=3)
    batch = simulate_batch(controller, factors, settings, record=True)
    for i, row in enumerate(factors):
        single = simulate(controller, {**settings, **{f'uncertainty.{name}': float(f)
                                                      for name, f in zip(MODEL_PARAMETERS, row)}})
        np.testing.assert_array_equal(batch.states[i], single.states, err_msg=f'run {i}')
        np.testing.assert_array_equal(batch.voltage[i], single.voltage, err_msg=f'run {i}')


def test_the_beam_is_not_the_lumped_model_in_closed_loop():
    lumped = simulate('ismc', {'duration': 2.0})
    beam = simulate('ismc', {'duration': 2.0, **BEAM})
    assert not np.array_equal(lumped.states, beam.states)
    # same controller, same start: the first sample is the same state
    np.testing.assert_array_equal(lumped.states[0], beam.states[0])
