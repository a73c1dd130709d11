"""The vectorized batch simulation of ``flm sweep``: every run is the single-run simulation, exactly.

The closed loop amplifies a one-ulp difference to ~1e-5 rad in the sliding regime (|s|^p is not
Lipschitz at 0), so "equal to 1e-9" can only hold if the batch does the same arithmetic. The law and
the plant are written once (flm_core.laws, flm_core.plant) and run on floats or arrays; these tests
check that the array run is the float run, for every controller kind, switching term and per-run
gain, and that simulate's loop (law.step) is the node path's (law.update + plant.step); and the same
for plant models of more than four states (tests/core/modal_models.py).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from modal_models import oscillator_builder, oscillator_link_model

from flm_core import sweep as sweep_module
from flm_core.backend import libm_power
from flm_core.errors import FlmParameterError
from flm_core.laws import make_controller
from flm_core.metrics import compute_metrics
from flm_core.model import PHYSICAL_SPECS, FlexibleLinkParameters
from flm_core.plant import LINK_MODELS, BatchPlant, FlexibleLinkPlant, PlantSettings
from flm_core.simulation import all_specs, simulate, split_settings
from flm_core.stepper import (
    PAPER_DISTURBANCE,
    SinusoidalDisturbance,
    ZeroOrderHoldStepper,
    disturbance_increments,
    zoh_map,
)
from flm_core.sweep import (
    MODEL_PARAMETERS,
    distribution,
    draw_factors,
    factor_bounds,
    simulate_batch,
    sweep,
)

CASES = {
    'ismc': ('ismc', {}),
    'csmc-disturbance': ('csmc', {'disturbance.enabled': True}),
    'ismc-disturbance-paper-law': ('ismc', {'disturbance.enabled': True, 'law': 'paper'}),
    'ismc-antiwindup': ('ismc', {'voltage_limit': 0.15, 'disturbance.enabled': True}),
    'ismc-bench-amplifier': ('ismc', {'preset': 'bench', 'amplifier.voltage_limit': 0.15}),
    'csmc-interlock': ('csmc', {'deflection_limit': 0.03, 'initial_state': [0.6, 0.0, 0.0, 0.0]}),
    'ismc-super-twisting': ('ismc', {'switching': 'super_twisting'}),
    'csmc-boundary-layer': ('csmc', {'switching': 'boundary_layer'}),
    'ismc-exponent-0.3': ('ismc', {'exponent': 0.3, 'reference.type': 'square'}),
    'dcsmc': ('dcsmc', {'disturbance.enabled': True}),
    'dismc-boundary-layer': ('dismc', {'lambda': 10.0, 'switching': 'boundary_layer',
                                       'boundary_layer': 1.0, 'disturbance.enabled': True}),
    'dismc-super-twisting-clamped': ('dismc', {'switching': 'super_twisting', 'voltage_limit': 0.3}),
    'dcsmc-interlock': ('dcsmc', {'deflection_limit': 0.03, 'initial_state': [0.6, 0.0, 0.0, 0.0]}),
    'dismc-kalman-bench': ('dismc', {'preset': 'bench', 'feedback': 'observer', 'lambda': 10.0,
                                     'switching': 'boundary_layer', 'boundary_layer': 1.0,
                                     'disturbance.enabled': True}),
    'dcsmc-super-twisting-observer': ('dcsmc', {'preset': 'bench', 'feedback': 'observer',
                                                'observer.type': 'super_twisting'}),
    'ismc-kalman-no-disturbance-state': ('ismc', {'preset': 'bench', 'feedback': 'observer',
                                                  'observer.disturbance_state': False}),
    'csmc-differentiator': ('csmc', {'preset': 'bench', 'feedback': 'observer', 'noise_seed': 5,
                                     'observer.type': 'super_twisting', 'observer.st_model': False}),
}

SIGNALS = ('states', 'voltage', 'command', 'sliding', 'error')


def _single(controller, settings, factors):
    overrides = {f'uncertainty.{name}': float(f) for name, f in zip(MODEL_PARAMETERS, factors)}
    return simulate(controller, {**settings, **overrides})


@pytest.fixture(scope='module')
def factors():
    return draw_factors(4, 0.4, seed=7)


@pytest.mark.parametrize('case', CASES.values(), ids=CASES.keys())
def test_batch_run_equals_single_run(case, factors):
    controller, settings = case
    settings = {'duration': 2.5, **settings}
    batch = simulate_batch(controller, factors, settings, record=True)
    assert batch.matvec == 'pairs'     # the order of flm_core.stepper.zoh_map
    for i, row in enumerate(factors):
        single = _single(controller, settings, row)
        for name in SIGNALS:
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(single, name),
                                          err_msg=f'run {i}, {name}')
        np.testing.assert_array_equal(batch.final_state[i], single.final_state)
        for name, value in single.metrics.items():
            np.testing.assert_allclose(batch.metrics[name][i], value, rtol=1e-12, err_msg=name)


def test_cases_reach_what_they_test(factors):
    """The saturation, anti-windup and interlock cases above really saturate and latch."""
    aw = simulate_batch('ismc', factors, {'duration': 2.5, **CASES['ismc-antiwindup'][1]}, record=True)
    assert np.all(np.abs(aw.command).max(axis=1) == 0.15)
    amp = simulate_batch('ismc', factors, {'duration': 2.5, **CASES['ismc-bench-amplifier'][1]},
                         record=True)
    assert np.all(np.abs(amp.voltage).max(axis=1) == 0.15)
    assert np.all(np.abs(amp.command).max(axis=1) > 0.15)
    latch = simulate_batch('csmc', factors, {'duration': 2.5, **CASES['csmc-interlock'][1]},
                           record=True)
    tripped = np.abs(latch.states[:, :, 1]).max(axis=1) > 0.03
    assert tripped.any()
    for i in np.flatnonzero(tripped):
        first = np.argmax(np.abs(latch.states[i, :, 1]) > 0.03)
        assert np.all(latch.voltage[i, first:] == 0.0)


def test_zoh_map_is_numpys_phi_times_x_on_this_machine():
    """The written-out order of zoh_map is numpy's own ``phi @ x`` here (the numbers before the
    redesign came from ``phi @ x``), and the batch's (4, R) form is the per-row float form."""
    rng = np.random.default_rng(12345)
    stepper = ZeroOrderHoldStepper(FlexibleLinkParameters(), 1e-3)
    plant = BatchPlant(PlantSettings.from_mapping({}), [FlexibleLinkParameters()] * 3, 1e-3)
    for v in rng.standard_normal((50, 4)) * 10.0 ** rng.uniform(-4, 1, (50, 4)):
        floats = stepper.step_values(v.tolist(), 0.0)
        assert list(floats) == (stepper.phi @ v).tolist()
        batch = zoh_map(plant._coefficients, plant._gamma, np.repeat(v[:, None], 3, axis=1), 0.0, 0.0)
        assert batch[:, 1].tolist() == list(floats)


def test_block_accumulated_metrics_match_compute_metrics(monkeypatch):
    """Metrics summed block by block (chattering across block edges too) equal compute_metrics."""
    monkeypatch.setattr(sweep_module, '_BLOCK_ELEMENTS', 7)   # 3 runs -> blocks of 2 samples
    f = draw_factors(3, 0.2, seed=1)
    batch = simulate_batch('csmc', f, {'duration': 0.5, 'disturbance.enabled': True}, record=True)
    for i in range(3):
        expected = compute_metrics(batch.time, batch.error[i], batch.voltage[i], batch.states[i, :, 1])
        for name, value in expected.items():
            np.testing.assert_allclose(batch.metrics[name][i], value, rtol=1e-12, err_msg=name)


# ----------------------------------------------------------------------------- fast single loop
def _plain_loop(controller, settings):
    """simulate()'s loop written the obvious way: law.update and plant.step each sample."""
    values = all_specs(settings.get('preset', 'paper')).resolve(settings)
    plant_values, controller_values, sim_values = split_settings(values)
    period_ns = round(1e9 / sim_values['rate'])
    steps = int(round(sim_values['duration'] * sim_values['rate']))
    plant = FlexibleLinkPlant(PlantSettings.from_mapping(plant_values), period_ns * 1e-9)
    law = make_controller(controller, controller_values)
    time = (np.arange(steps, dtype=np.int64) * period_ns) * 1e-9
    disturbance = plant.settings.disturbance
    increments = (np.zeros((steps, 4)) if disturbance is None
                  else disturbance_increments(plant.stepper.psi, disturbance.exogenous(time)))
    states, voltage, command = [], [], []
    for k in range(steps):
        states.append(plant.state)
        out = law.update(time[k], plant.state)
        command.append(out.voltage)
        voltage.append(plant.step(out.voltage, increments[k]))
    return np.array(states), np.array(voltage), np.array(command), plant


@pytest.mark.parametrize('case', [CASES[k] for k in ('ismc', 'csmc-disturbance', 'ismc-antiwindup',
                                                      'ismc-bench-amplifier', 'csmc-interlock',
                                                      'ismc-super-twisting', 'ismc-exponent-0.3',
                                                      'dismc-boundary-layer')],
                         ids=['ismc', 'csmc-disturbance', 'ismc-antiwindup', 'ismc-bench-amplifier',
                              'csmc-interlock', 'ismc-super-twisting', 'ismc-exponent-0.3',
                              'dismc-boundary-layer'])
def test_simulate_loop_equals_the_node_path(case):
    controller, settings = case
    settings = {'duration': 2.5, **settings}
    states, voltage, command, plant = _plain_loop(controller, settings)
    result = simulate(controller, settings)
    np.testing.assert_array_equal(result.states, states)
    np.testing.assert_array_equal(result.voltage, voltage)
    np.testing.assert_array_equal(result.command, command)
    np.testing.assert_array_equal(result.final_state, plant.state)


# ------------------------------------------------------------------------------------ pieces
def test_batched_expm_equals_single_stepper():
    nominal = FlexibleLinkParameters()
    f = draw_factors(5, 0.5, seed=3)
    params = [nominal.scaled(dict(zip(MODEL_PARAMETERS, row))) for row in f]
    settings = PlantSettings.from_mapping({'disturbance.enabled': True})
    plant = BatchPlant(settings, params, 1e-3)
    for i, p in enumerate(params):
        stepper = ZeroOrderHoldStepper(p, 1e-3, settings.disturbance)
        np.testing.assert_array_equal(plant.phi[i], stepper.phi)
        np.testing.assert_array_equal(plant.gamma[i], stepper.gamma)
        np.testing.assert_array_equal(plant.psi[i], stepper.psi)


def test_disturbance_increments_do_not_depend_on_the_block():
    disturbance = SinusoidalDisturbance(amplitude=(0.02, 0.01, 0.03, 0.02), frequency=(1.0, 2.0, 0.5, 3.0),
                                        phase=(0.0, 0.1, 0.2, 0.3), bias=(0.001, 0.0, 0.0, 0.002))
    stepper = ZeroOrderHoldStepper(FlexibleLinkParameters(), 1e-3, disturbance)
    w = disturbance.exogenous(np.arange(3000) * 1e-3)
    whole = disturbance_increments(stepper.psi, w)
    pieces = np.concatenate([disturbance_increments(stepper.psi, w[k:k + 7]) for k in range(0, 3000, 7)])
    np.testing.assert_array_equal(whole, pieces)
    batch = disturbance_increments(np.stack([stepper.psi, stepper.psi]), w[:50])
    np.testing.assert_array_equal(batch[:, :, 1], whole[:50])
    np.testing.assert_allclose(whole, w @ stepper.psi.T, rtol=1e-13, atol=1e-22)


def test_libm_power_is_python_pow():
    rng = np.random.default_rng(5)
    base = rng.random(200_000) * 10.0 ** rng.uniform(-300, 10, 200_000)
    base[:6] = [0.0, 5e-324, 1e-310, 1.0, 4.0, 2.0]
    for exponent in (0.5, 0.37):
        values = base if exponent == 0.5 else base[:2000]
        expected = np.array([v ** exponent for v in values.tolist()])
        np.testing.assert_array_equal(libm_power(values, exponent), expected)


# ------------------------------------------------------------------------------------ draws
def test_draws_are_reproducible_and_prefix_stable():
    a = draw_factors(50, 0.2, seed=11)
    np.testing.assert_array_equal(a, draw_factors(50, 0.2, seed=11))
    np.testing.assert_array_equal(a[:5], draw_factors(5, 0.2, seed=11))
    assert not np.array_equal(a, draw_factors(50, 0.2, seed=12))
    assert a.shape == (50, len(MODEL_PARAMETERS))


@pytest.mark.parametrize('uncertainty', [0.0, 0.2, 0.9])
def test_drawn_parameters_stay_within_the_band_and_their_ranges(uncertainty):
    f = draw_factors(2000, uncertainty, seed=2)
    assert np.all(f >= 1.0 - uncertainty) and np.all(f <= 1.0 + uncertainty)
    nominal = FlexibleLinkParameters()
    for row in f[:200]:
        params = nominal.scaled(dict(zip(MODEL_PARAMETERS, row)))   # validates every value
        for name in MODEL_PARAMETERS:
            ratio = getattr(params, name) / getattr(nominal, name)
            assert 1.0 - uncertainty - 1e-12 <= ratio <= 1.0 + uncertainty + 1e-12
            assert getattr(params, name) <= PHYSICAL_SPECS[name].high
    if uncertainty == 0.0:
        np.testing.assert_array_equal(f, 1.0)


def test_efficiency_band_is_cut_at_one():
    low, high = factor_bounds(0.2)
    j = MODEL_PARAMETERS.index('eta_g')
    np.testing.assert_allclose(high[j], 1.0 / 0.9, rtol=1e-11)
    np.testing.assert_allclose(low[j], 0.8)
    draws = draw_factors(5000, 0.2, seed=0)[:, j] * 0.9
    assert draws.max() <= 1.0 and draws.max() > 0.99


@pytest.mark.parametrize(('runs', 'uncertainty', 'seed', 'message'), [
    (0, 0.2, 0, 'runs = 0 must be an integer >= 1'),
    (5, -0.1, 0, 'uncertainty = -0.1 must be a number in [0, 0.9]'),
    (5, 0.95, 0, 'uncertainty = 0.95 must be a number in [0, 0.9]'),
    (5, float('nan'), 0, 'uncertainty = nan must be a number in [0, 0.9]'),
    (5, 0.2, -3, 'seed = -3 must be an integer >= 0'),
], ids=['runs', 'negative', 'too-large', 'nan', 'seed'])
def test_bad_draw_arguments_raise(runs, uncertainty, seed, message):
    with pytest.raises(FlmParameterError, match=message.replace('[', r'\[').replace(']', r'\]')):
        draw_factors(runs, uncertainty, seed)


def test_simulate_batch_rejects_what_it_cannot_simulate():
    f = draw_factors(2, 0.1)
    with pytest.raises(FlmParameterError, match="controller 'pid' cannot be swept"):
        simulate_batch('pid', f, {'duration': 0.1})
    with pytest.raises(FlmParameterError, match=r'factors have shape \(2, 3\)'):
        simulate_batch('ismc', f[:, :3], {'duration': 0.1})
    with pytest.raises(FlmParameterError, match='uncertainty.k_g is drawn by the sweep'):
        sweep('ismc', 2, 0.1, settings={'uncertainty.k_g': 1.1})


def test_sweep_summary_and_worst_run():
    result = sweep('csmc', 12, 0.3, seed=4, settings={'duration': 1.0, 'disturbance.enabled': True})
    rms = result.batch.metrics['rms_error']
    assert result.worst == int(np.argmax(rms))
    assert result.summary['rms_error'] == distribution(rms)
    np.testing.assert_allclose(result.summary['rms_error']['p95'], np.percentile(rms, 95))
    worst = result.worst_parameters()
    np.testing.assert_allclose([worst[n]['factor'] for n in MODEL_PARAMETERS],
                               draw_factors(12, 0.3, seed=4)[result.worst])
    nominal = FlexibleLinkParameters()
    for name in MODEL_PARAMETERS:
        np.testing.assert_allclose(worst[name]['value'], getattr(nominal, name) * worst[name]['factor'])


def test_nominal_batch_equals_nominal_simulation():
    """Zero uncertainty: every run is the nominal plant, i.e. flm sim's numbers."""
    result = sweep('ismc', 3, 0.0, settings={'duration': 2.0, 'disturbance.enabled': True})
    single = simulate('ismc', {'duration': 2.0, 'disturbance.enabled': True})
    np.testing.assert_allclose(result.batch.metrics['rms_error'], single.metrics['rms_error'], rtol=1e-12)
    np.testing.assert_allclose(result.batch.final_state, np.tile(single.final_state, (3, 1)), rtol=0,
                               atol=1e-12)


def test_paper_disturbance_is_the_default_one():
    assert PlantSettings.from_mapping({'disturbance.enabled': True}).disturbance == PAPER_DISTURBANCE


def test_non_finite_state_stops_simulate_like_the_law(monkeypatch):
    original = FlexibleLinkPlant.reset

    def broken_reset(self):
        original(self)
        self.state = [0.1, 0.0, np.inf, 0.0]     # an infinite hub rate from the start
    monkeypatch.setattr(FlexibleLinkPlant, 'reset', broken_reset)
    with pytest.raises(ValueError, match='non-finite entry'):
        simulate('ismc', {'duration': 0.01})


def test_non_finite_state_stops_the_batch_and_names_the_run(monkeypatch):
    original = BatchPlant.reset

    def broken_reset(self):
        original(self)
        self.state[2, 1] = np.inf               # run 1 starts with an infinite hub rate
    monkeypatch.setattr(BatchPlant, 'reset', broken_reset)
    with pytest.raises(ValueError, match=r'the state of run\(s\) \[1\] became non-finite'):
        simulate_batch('csmc', draw_factors(3, 0.1), {'duration': 0.05})


# ------------------------------------------------------------------------------ per-run gains
PER_RUN = {
    'ismc-power': ('ismc', {}, {'switching_gain': [3.0, 5.0, 8.0, 5.0], 'lambda': [1.5, 2.0, 3.0, 2.5],
                                'exponent': [0.5, 0.3, 0.5, 0.7]}),
    'csmc-boundary-layer': ('csmc', {'switching': 'boundary_layer', 'disturbance.enabled': True},
                            {'boundary_layer': [0.01, 0.05, 0.2, 1.0],
                             'switching_gain': [2.0, 5.0, 9.0, 5.0]}),
    'ismc-super-twisting-clamped': ('ismc', {'switching': 'super_twisting'},
                                    {'super_twisting_gain': [1.0, 10.0, 30.0, 0.0],
                                     'voltage_limit': [0.15, 1000.0, 0.3, 0.2]}),
    'dismc-design-per-run': ('dismc', {'switching': 'boundary_layer', 'boundary_layer': 1.0},
                             {'lambda': [5.0, 10.0, 10.0, 8.0],
                              'damping.link_frequency': [0.0, 15.0, 25.0, 0.0],
                              'damping.link_damping': [0.7, 0.5, 1.2, 2.0]}),
    'dcsmc-design-per-run': ('dcsmc', {'disturbance.enabled': True},
                             {'damping.link_damping': [0.3, 0.7, 1.0, 1.5]}),
}


@pytest.mark.parametrize('case', PER_RUN.values(), ids=PER_RUN.keys())
def test_per_run_gains_equal_single_runs_with_those_gains(case, factors):
    controller, settings, gains = case
    settings = {'duration': 2.0, **settings}
    batch = simulate_batch(controller, factors, settings, record=True, gains=gains)
    for i, row in enumerate(factors):
        single = _single(controller, {**settings, **{k: v[i] for k, v in gains.items()}}, row)
        for name in SIGNALS:
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(single, name),
                                          err_msg=f'run {i}, {name}')
    np.testing.assert_array_equal(batch.gains['lambda' if 'lambda' in gains else next(iter(gains))],
                                  np.asarray(gains['lambda' if 'lambda' in gains else next(iter(gains))]))


@pytest.mark.parametrize(('gains', 'message'), [
    ({'switching_gain': [5.0, -1.0]},
     r"run 1: parameter 'switching_gain' = -1.0 is outside the allowed range \[0, 10000\]"),
    ({'exponent': [0.5, 1.0]}, r"run 1: parameter 'exponent' = 1.0 is outside the allowed range \(0, 1\)"),
    ({'lambda': [float('nan'), 2.0]}, r"run 0: parameter 'lambda' = nan must be finite"),
    ({'lambda': [1.0, 2.0, 3.0]}, r"per-run parameter 'lambda' has shape \(3,\), expected \(2,\)"),
    ({'law': ['model', 'paper']}, r"parameter 'law' cannot be set per run"),
    ({'j_eq': [0.002, 0.003]}, r"parameter 'j_eq' cannot be set per run"),
    ({'damping.link_damping': [0.7, 0.9]}, r"'damping.link_damping' applies to dcsmc, dismc only"),
], ids=['range', 'open-range', 'nan', 'shape', 'string', 'physical', 'damping-on-ismc'])
def test_bad_per_run_gains_name_the_parameter_and_the_run(gains, message):
    with pytest.raises(FlmParameterError, match=message):
        simulate_batch('ismc', draw_factors(2, 0.1), {'duration': 0.01}, gains=gains)


def test_per_run_damping_designs_are_checked_per_run():
    with pytest.raises(FlmParameterError, match=r"run 1: parameter 'damping.link_frequency' = 56.6 "
                                                r"cannot be placed"):
        simulate_batch('dismc', draw_factors(2, 0.1), {'duration': 0.01, 'lambda': 100.0},
                       gains={'damping.link_frequency': [0.0, 56.6]})
    with pytest.raises(FlmParameterError, match=r"run 0: parameter 'damping.link_damping' = 0.0 is "
                                                r"outside the allowed range \(0, 10\]"):
        simulate_batch('dcsmc', draw_factors(2, 0.1), {'duration': 0.01},
                       gains={'damping.link_damping': [0.0, 0.7]})


# ------------------------------------------------------------------------------ models of any size
N_STATE_CASES = {
    'ismc-disturbance': ('ismc', {'disturbance.enabled': True}),
    'csmc-interlock': ('csmc', {'deflection_limit': 0.03, 'initial_state': [0.6, 0.0, 0.0, 0.0]}),
    'dismc-super-twisting-clamped': ('dismc', {'switching': 'super_twisting', 'voltage_limit': 0.3}),
    'ismc-kalman-bench': ('ismc', {'preset': 'bench', 'feedback': 'observer',
                                   'disturbance.enabled': True}),
}


@pytest.mark.parametrize('extra', [1, 2], ids=['6-state', '8-state'])
@pytest.mark.parametrize('case', N_STATE_CASES.values(), ids=N_STATE_CASES.keys())
def test_n_state_batch_run_equals_single_run(case, extra, factors, monkeypatch):
    """Run i of a batch of n-state plants is simulate() on run i's plant, bit for bit: the
    halving order of zoh_map_n and the joint and gauge maps are the same on (n,) and (n, R)."""
    monkeypatch.setitem(LINK_MODELS, 'lumped', oscillator_builder(extra))
    controller, settings = case
    settings = {'duration': 1.5, **settings}
    batch = simulate_batch(controller, factors, settings, record=True)
    assert batch.matvec == 'halving'
    for i, row in enumerate(factors):
        single = _single(controller, settings, row)
        assert single.model_states.shape == (single.time.size, 4 + 2 * extra)
        for name in SIGNALS:
            np.testing.assert_array_equal(getattr(batch, name)[i], getattr(single, name),
                                          err_msg=f'run {i}, {name}')
        np.testing.assert_array_equal(batch.final_state[i], single.final_state)
        for name, value in single.metrics.items():
            np.testing.assert_allclose(batch.metrics[name][i], value, rtol=1e-12, err_msg=name)


def test_n_state_simulation_records_joints_and_model_states(monkeypatch):
    """states are the joint coordinates of the model's states, sample by sample; the extra
    oscillators move (alpha is not the first mode's coordinate); the lumped run's model states
    are its states."""
    lumped = simulate('ismc', {'duration': 0.5})
    assert lumped.model_states is lumped.states
    monkeypatch.setitem(LINK_MODELS, 'lumped', oscillator_builder(2))
    run = simulate('ismc', {'duration': 2.0, 'disturbance.enabled': True})
    model = oscillator_link_model(FlexibleLinkParameters(), 2)
    np.testing.assert_allclose(run.states, run.model_states @ model.joint_map.T, rtol=0, atol=1e-15)
    assert np.abs(run.states[:, 1] - run.model_states[:, 1]).max() > 1e-5
    assert run.metrics['rms_error'] < 0.05         # the law on the joints still tracks


def test_n_state_batch_plant_is_the_single_plant_step_by_step():
    """BatchPlant of models (R different ones) against FlexibleLinkPlant per run: state, joints,
    interlock and the gauge reading, bit for bit over 600 samples of a hostile command."""
    nominal = FlexibleLinkParameters()
    f = draw_factors(3, 0.3, seed=2)
    models = [oscillator_link_model(nominal.scaled(dict(zip(
        [f'uncertainty.{n}' for n in MODEL_PARAMETERS], row))), 2) for row in f]
    settings = PlantSettings.from_mapping({'preset': 'bench', 'disturbance.enabled': True,
                                           'deflection_limit': 0.2, 'noise_seed': 4})
    batch = BatchPlant(settings, models, 1e-3)
    singles = [FlexibleLinkPlant(replace(settings, link_model=lambda p, m=m: m), 1e-3) for m in models]
    times = np.arange(600) * 1e-3
    increments = disturbance_increments(batch.psi, settings.disturbance.exogenous(times))
    for k in range(600):
        command = np.array([8.0 * np.sin(0.05 * k + r) for r in range(3)])
        encoder, gauge = batch.measure()
        batch.step(command, increments[k])
        for r, plant in enumerate(singles):
            reading = plant.measure()
            assert (reading.encoder_angle, reading.gauge_deflection) == (encoder[r], gauge[r])
            plant.step(float(command[r]), increments[k][:, r])
            assert plant.values == tuple(batch.state[:, r].tolist())
            assert plant.joints == tuple(batch.joints[:, r].tolist())
            assert plant.interlock_latched == batch.latched[r]
    assert batch.latched.any()


def test_non_finite_model_state_stops_simulate(monkeypatch):
    """An n-state plant whose own state (an oscillator's rate, outside theta, alpha, theta_dot)
    is infinite from the start is refused, as the lumped one is (one step spreads it to every
    joint; the single plant's joint map leaves its zero coefficients out, so they read inf, not
    the NaN of 0 * inf)."""
    monkeypatch.setitem(LINK_MODELS, 'lumped', oscillator_builder(1))
    original = FlexibleLinkPlant.reset

    def broken_reset(self):
        original(self)
        self.state = [0.1, 0.0, 0.0, 0.0, 0.0, np.inf]
    monkeypatch.setattr(FlexibleLinkPlant, 'reset', broken_reset)
    with pytest.raises(ValueError, match=r"state \[inf, inf, inf, inf\] has a non-finite entry"):
        simulate('ismc', {'duration': 0.01})
