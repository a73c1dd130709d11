"""Fault: the plant goes back to t = 0 under a running controller (flm/reset, or the plant process
killed and started again).

Promise: the controller notices the jump back in time, clears its integral and switching state, and
the run after the reset is sample for sample the run of a fresh plant with a fresh controller: the
integral starts again at 0 and nothing accumulated before (or while the plant was away) winds it up.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
from faultkit import (
    ISMC_STATUS,
    PLANT_STATUS,
    Probe,
    StampLog,
    assert_grid,
    offline_loop,
    start_controller,
    start_plant,
)
from std_srvs.srv import Trigger

from flm_bringup import system

pytestmark = pytest.mark.slow

DURATION = 0.3  # s of sim time per run
DURATION_NS = round(DURATION * 1e9)


def _second_run(log: StampLog, mark: int) -> StampLog | None:
    """The messages from the first stamp-0 message after arrival *mark* on (the run after the reset)."""
    for index in range(mark, len(log.arrivals)):
        if log.arrivals[index][0] == 0:
            return log.since(index)
    return None


@pytest.mark.parametrize('how', ['reset_service', 'plant_sigkill_and_restart'])
def test_plant_reset_restarts_the_controller_integral(ros_context, processes, how):
    # The integral is read from the controller's internals: published per sample on request.
    probe = Probe(ros_context, topics=('joint_states', 'voltage_command', 'controller_state'))
    plant = start_plant(processes, stop_time=DURATION, diagnostics_period=0.2, start_paused=True)
    controller = start_controller(processes, 'ismc', diagnostics_period=0.2, publish_internals=True)
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    probe.wait_sim_time(DURATION / 2, timeout=120, key='controller_state')
    _, integral = probe['controller_state'].named('error_integral')
    assert abs(integral[-1]) > 1e-3, 'the integral must be well away from 0 before the reset'

    marks = {key: len(log.arrivals) for key, log in probe.logs.items()}
    if how == 'reset_service':
        response = probe.call(probe.node.create_client(Trigger, 'flm/reset'), Trigger.Request())
        assert response.success, response.message
    else:
        plant.send_signal(signal.SIGKILL)
        plant.wait(timeout=10)
        # Paused until the probe hears the new plant, so it sees its first sample (t = 0) too.
        known = probe.publisher_gids('flm/joint_states')
        matched = dict(probe.matches)
        # Joins the rig by hand (see below), but its death stops every wait as the others' does.
        ros_context.depend_on([start_plant(processes, stop_time=DURATION, diagnostics_period=0.2,
                                           start_paused=True)])
        probe.wait(lambda: probe.publisher_gids('flm/joint_states') - known, timeout=60,
                   message='the new plant does not show up on the graph')
        # Reports from here on are the new plant's: the killed one's last, still queued at the
        # kill, were taken while the new one was awaited (same status name; they said it had
        # matched everything). Its writers must have matched the probe (its report), and the
        # probe's subscriptions its writers (their matches since made rise: the current count
        # still holds the killed plant until its lease runs out).
        since = len(probe.status_history)
        probe.wait_matched_all([PLANT_STATUS], timeout=60, since=since)
        probe.wait_matched_since(matched, ('joint_states',), timeout=60)
        probe.set_paused(False)

    def finished():
        # both logs: the controller's answer to the final state may reach the probe before the
        # plant's state does (two writers; ci-h judged the states one sample short)
        runs = [_second_run(probe[key], marks[key]) for key in ('controller_state', 'joint_states')]
        return all(run is not None and run.newest >= DURATION_NS for run in runs)

    def seen():
        # what a stall leaves to go on: which side went quiet (states, answers, or both)
        parts = []
        for key in ('joint_states', 'voltage_command', 'controller_state'):
            run = _second_run(probe[key], marks[key]) if key in marks else None
            arrived = len(probe[key].arrivals) - marks.get(key, 0)
            newest = 'no t = 0 yet' if run is None else f'newest {run.newest * 1e-9:.3f} s'
            parts.append(f'{key}: {arrived} since the reset, {newest}')
        return 'the run after the reset did not reach its stop time; ' + '; '.join(parts)

    probe.wait(finished, timeout=120, message=seen)
    states_log = _second_run(probe['joint_states'], marks['joint_states'])
    internals = _second_run(probe['controller_state'], marks['controller_state'])

    expected = offline_loop('ismc', round(DURATION * 1000))
    stamps, states = states_log.states(hi=DURATION_NS)
    assert_grid(stamps)
    np.testing.assert_array_equal(states, expected['states'])
    np.testing.assert_array_equal(states_log.states(lo=DURATION_NS)[1][0], expected['final_state'])
    integral_stamps, integral = internals.named('error_integral', hi=DURATION_NS)
    assert_grid(integral_stamps)
    assert integral[0] == 0.0
    np.testing.assert_array_equal(integral, expected['error_integral'])
    np.testing.assert_array_equal(internals.named('error', hi=DURATION_NS)[1], expected['error'])

    status = probe.fresh_status(ISMC_STATUS, timeout=10)
    assert status['resets'] == 1
