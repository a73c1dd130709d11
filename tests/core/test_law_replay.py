"""The law replay: a run's reference and internals recomputed from its states and commands."""
from __future__ import annotations

import math

import numpy as np
import pytest

from flm_core.law_replay import INTERNAL_NAMES, replay_law
from flm_core.laws import make_controller, retune_from_values
from flm_core.plant import make_plant
from flm_core.simulation import resolve_run, simulate

DURATION = 0.4
PERIOD_NS = 1_000_000


def _stamps(result) -> np.ndarray:
    return np.arange(len(result.time), dtype=np.int64) * PERIOD_NS


@pytest.mark.parametrize(('kind', 'settings'), [
    ('csmc', {}),
    ('ismc', {'disturbance.enabled': True}),
    ('ismc', {'switching': 'super_twisting', 'voltage_limit': 5.0}),
    ('csmc', {'switching': 'boundary_layer', 'law': 'paper'}),
    ('dcsmc', {'damping.link_frequency': 20.0}),
    ('dismc', {'disturbance.enabled': True, 'damping.link_frequency': 20.0}),
    ('ismc', {'feedback': 'observer'}),
], ids=['csmc', 'ismc-disturbed', 'ismc-twisting-clamped', 'csmc-layer-paper', 'dcsmc', 'dismc',
        'ismc-observer'])
def test_replay_reproduces_a_simulated_runs_internals_bit_for_bit(kind, settings):
    result = simulate(kind, {'duration': DURATION, **settings})
    fed_back = result.states if result.estimates is None else result.estimates
    # The node's snapshot holds every parameter of the node; the replay picks the law's.
    replay = replay_law(kind, _stamps(result), fed_back, result.command,
                        [(0, result.settings)])
    report = replay.report
    assert report.exact, report.describe()
    assert (report.samples, report.replayed, report.resets, report.retunes) == (
        len(result.time), len(result.time), 0, 0)
    internals = dict(zip(INTERNAL_NAMES, replay.internals.T))
    np.testing.assert_array_equal(replay.reference, result.reference)
    np.testing.assert_array_equal(internals['voltage'], result.command)
    np.testing.assert_array_equal(internals['sliding'], result.sliding)
    np.testing.assert_array_equal(internals['error'], fed_back[:, 0] - result.reference[:, 0])
    np.testing.assert_array_equal(internals['error_rate'], fed_back[:, 2] - result.reference[:, 1])
    limit = result.settings['voltage_limit']
    np.testing.assert_array_equal(
        np.clip(internals['u_equivalent'] + internals['u_switching'], -limit, limit),
        result.command)
    if kind == 'csmc' or kind == 'dcsmc':
        assert not internals['error_integral'].any()
    else:
        assert np.all(np.abs(internals['error_integral'][1:]) > 0)
    assert 'every voltage equal to the recorded command' in report.describe()


def _recorded_run(kind, settings, events):
    """A closed loop as the controller node runs it, with ``events`` between samples.

    ``events`` maps a sample index to what happened just before the node answered it:
    ``('retune', {name: value})`` (a ``ros2 param set``) or ``('reset', None)`` (``~/reset``).
    Returns the stamps, states, commands, the timeline as the node would stamp its snapshots
    (a change made after answering sample k-1 is stamped t_(k-1) + 1 ns) and the outputs.
    """
    values, plant_values, controller_values, sim_values, time = resolve_run(
        {'duration': DURATION, **settings})
    plant = make_plant(plant_values, PERIOD_NS * 1e-9)
    law = make_controller(kind, controller_values)
    current = dict(values)
    timeline = [(0, dict(current))]
    stamps, states, commands, outputs = [], [], [], []
    for k in range(len(time)):
        stamp = k * PERIOD_NS
        event = events.get(k)
        if event is not None and event[0] == 'retune':
            current.update(event[1])
            retune_from_values(law, kind, event[1], current)
            timeline.append(((k - 1) * PERIOD_NS + 1, dict(current)))
        elif event is not None:
            law.reset()
        state = list(plant.joints)
        output = law.update(stamp * 1e-9, state)
        plant.step(output.voltage)
        stamps.append(stamp)
        states.append(state)
        commands.append(output.voltage)
        outputs.append(output)
    return np.array(stamps), np.array(states), np.array(commands), timeline, outputs


def test_a_stamped_mid_run_retune_is_applied_at_its_sample():
    events = {150: ('retune', {'switching_gain': 9.0, 'lambda': 3.5,
                               'reference.frequency': 1.5})}
    stamps, states, commands, timeline, outputs = _recorded_run('ismc', {}, events)
    replay = replay_law('ismc', stamps, states, commands, timeline)
    assert replay.report.exact, replay.report.describe()
    assert replay.report.retunes == 1
    np.testing.assert_array_equal(replay.internals[:, 3], [o.sliding for o in outputs])
    np.testing.assert_array_equal(replay.reference, [o.reference for o in outputs])
    # The same change stamped one sample late is applied one sample late: refused, not matched.
    late = [timeline[0], (timeline[1][0] + PERIOD_NS, timeline[1][1])]
    refused = replay_law('ismc', stamps, states, commands, late).report
    assert refused.first_unmatched == 150 and refused.replayed == 150


def test_a_controller_reset_is_inferred_and_counted():
    stamps, states, commands, timeline, outputs = _recorded_run(
        'ismc', {'disturbance.enabled': True}, {200: ('reset', None)})
    replay = replay_law('ismc', stamps, states, commands, timeline)
    report = replay.report
    assert report.exact and report.resets == 1, report.describe()
    # The first sample after a reset integrates nothing: the integral restarts from 0.
    assert replay.internals[200, 2] == 0.0 and replay.internals[199, 2] != 0.0
    np.testing.assert_array_equal(replay.internals[:, 2], [o.error_integral for o in outputs])
    assert '1 reset' in report.describe()


def test_a_command_off_by_one_ulp_is_refused_from_that_sample_on():
    result = simulate('ismc', {'duration': DURATION})
    commands = result.command.copy()
    commands[123] = np.nextafter(commands[123], math.inf)
    replay = replay_law('ismc', _stamps(result), result.states, commands, [(0, result.settings)])
    report = replay.report
    assert not report.exact
    assert (report.first_unmatched, report.replayed, report.resets) == (123, 123, 0)
    assert report.first_unmatched_stamp == 123 * PERIOD_NS
    assert np.isnan(replay.internals[123:]).all() and not np.isnan(replay.internals[:123]).any()
    # The reference is the parameters' and the time's alone: still known after the mismatch.
    np.testing.assert_array_equal(replay.reference, result.reference)
    line = report.describe()
    assert 'from 0.123 s on (answered state 123)' in line and 'not the recorded command' in line
    assert '\n' not in line


def test_an_unknown_law_or_missing_parameters_give_nan_internals_and_say_why():
    result = simulate('csmc', {'duration': DURATION})
    stamps = _stamps(result)
    renamed = replay_law('my_controller', stamps, result.states, result.command,
                         [(0, result.settings)])
    assert renamed.report.first_unmatched == 0 and renamed.report.replayed == 0
    assert np.isnan(renamed.internals).all()
    np.testing.assert_array_equal(renamed.reference, result.reference)
    assert "'my_controller' is not one of csmc, ismc, dcsmc, dismc" in renamed.report.describe()
    lacking = {k: v for k, v in result.settings.items() if k not in ('lambda', 'reference.type')}
    missing = replay_law('csmc', stamps, result.states, result.command, [(0, lacking)])
    assert np.isnan(missing.internals).all() and np.isnan(missing.reference).all()
    assert missing.report.references == 0
    assert 'lack lambda, reference.type' in missing.report.describe()
    # Another law's replay does not match the recorded commands: refused at the first sample.
    other = replay_law('ismc', stamps, result.states, result.command, [(0, result.settings)])
    assert other.report.first_unmatched == 0 and other.report.replayed == 0


def test_a_state_missing_from_the_bag_stops_the_internals_there():
    result = simulate('ismc', {'duration': DURATION})
    states = result.states.copy()
    states[50] = math.nan
    report = replay_law('ismc', _stamps(result), states, result.command,
                        [(0, result.settings)]).report
    assert report.first_unmatched == 50 and 'answered there is not in the bag' in report.reason


def test_bad_input_is_refused():
    result = simulate('csmc', {'duration': 0.01})
    stamps = _stamps(result)
    with pytest.raises(ValueError, match='strictly increasing'):
        replay_law('csmc', stamps[::-1], result.states, result.command, [(0, result.settings)])
    with pytest.raises(ValueError, match='no parameter snapshot'):
        replay_law('csmc', stamps, result.states, result.command, [])
    with pytest.raises(ValueError, match=r'expected \(10, 4\)'):
        replay_law('csmc', stamps, result.states[:, :3], result.command, [(0, result.settings)])
