"""Fault: the controller process dies (SIGKILL) in the middle of a lockstep run, then comes back.

Promise: the plant applies 0 V from the first sample the dead controller does not answer (within
``command_timeout`` of wall time it stops waiting and coasts at 0 V, real-time paced), counts the trip
on /diagnostics, and a restarted controller takes over exactly as a fresh one would: the whole run is
replayed sample by sample on the core to prove it.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
from faultkit import (
    ISMC_STATUS,
    PLANT_STATUS,
    Probe,
    assert_grid,
    replay_law,
    replay_states,
    start_controller,
    start_plant,
)

pytestmark = pytest.mark.slow

COMMAND_TIMEOUT = 0.3  # s of wall time
# 200 Hz: while the plant coasts it publishes at real-time pace, and the probe must keep every sample
# even on a loaded machine.
RATE = 200.0
PERIOD_NS = round(1e9 / RATE)


def test_controller_sigkill_gives_zero_volts_and_a_restarted_controller_takes_over(ros_context, processes):
    probe = Probe(ros_context)
    start_plant(processes, rate=RATE, command_timeout=COMMAND_TIMEOUT, diagnostics_period=0.1,
                stop_time=120.0, start_paused=True)
    first = start_controller(processes, 'ismc')
    probe.wait_connected(timeout=60)
    probe.set_paused(False)
    probe.wait_sim_time(0.4, timeout=60)
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=10)

    # The plant notices within command_timeout, reports it and coasts at 0 V.
    status = probe.wait_status(PLANT_STATUS, lambda s: s['watchdog_active'], timeout=20)
    assert status['watchdog_trips'] == 1
    assert status['level'] == 1 and 'watchdog' in status['message']
    killed_at = probe['voltage_command'].newest
    probe.wait_sim_time(killed_at * 1e-9 + 0.3, timeout=20)  # some coasting to see in the record

    # Paused while the new controller joins, so the probe hears its very first command.
    probe.set_paused(True)
    known = probe.publisher_gids('flm/voltage_command')
    start_controller(processes, 'ismc')
    probe.wait(lambda: probe.publisher_gids('flm/voltage_command') - known, timeout=60,
               message='the restarted controller does not show up on the graph')
    ros_context.spin_for(1.0)  # let the probe's reader match it too
    probe.set_paused(False)
    probe.wait_status(PLANT_STATUS, lambda s: not s['watchdog_active'], timeout=30)
    resumed_from = probe['joint_states'].newest
    probe.wait_sim_time(resumed_from * 1e-9 + 2.5, timeout=120)
    end = probe['joint_states'].newest - 20 * PERIOD_NS  # well inside what every topic has delivered
    final = probe.fresh_status(PLANT_STATUS, timeout=10)
    assert final['watchdog_trips'] == 1 and not final['watchdog_active']
    assert probe.fresh_status(ISMC_STATUS, timeout=10)['resets'] == 0

    # Every sample was published and stepped: the plant never skipped time, only the input changed.
    stamps, states = probe['joint_states'].states(hi=end + PERIOD_NS)
    assert_grid(stamps, period_ns=PERIOD_NS)
    applied_stamps, applied = probe['applied_voltage'].series('effort', hi=end)
    assert_grid(applied_stamps, period_ns=PERIOD_NS)
    np.testing.assert_array_equal(states, replay_states(applied, PERIOD_NS), err_msg='the plant integrated '
                                  'something other than the voltage it reports as applied')

    # The command record shows the gap: nothing between the last answer of the first controller
    # and the first answer of the second.
    command_stamps, commands = probe['voltage_command'].series('effort', hi=end)
    gaps = np.flatnonzero(np.diff(command_stamps) > PERIOD_NS)
    assert len(gaps) == 1, f'expected one gap in the commands, found {len(gaps)}'
    last_first = command_stamps[gaps[0]]      # last sample the first controller answered
    first_second = command_stamps[gaps[0] + 1]  # first sample the second controller saw
    assert last_first == killed_at
    command_at = dict(zip(command_stamps.tolist(), commands))

    applied_at = dict(zip(applied_stamps.tolist(), applied))
    before = applied_stamps <= last_first
    np.testing.assert_array_equal(applied[before], [command_at[s] for s in applied_stamps[before]])
    # From the first unanswered sample on, 0 V until the plant accepts an answer of the new
    # controller for the sample it is at; from then on that controller's commands.
    resume = next(s for s in applied_stamps.tolist()
                  if s >= first_second and s in command_at and applied_at[s] == command_at[s])
    coasting = (applied_stamps > last_first) & (applied_stamps < resume)
    assert np.count_nonzero(coasting) >= 0.25 * RATE, 'the record must show the coasting gap'
    np.testing.assert_array_equal(applied[coasting], 0.0)
    tail = applied_stamps >= resume
    np.testing.assert_array_equal(applied[tail], [command_at[s] for s in applied_stamps[tail]])

    # Both controllers computed exactly what a fresh law computes from the states they saw.
    np.testing.assert_array_equal(commands[command_stamps <= last_first],
                                  replay_law('ismc', stamps[stamps <= last_first],
                                             states[stamps <= last_first]))
    seen = (stamps >= first_second) & (stamps < end)
    np.testing.assert_array_equal(commands[command_stamps >= first_second],
                                  replay_law('ismc', stamps[seen], states[seen]))

    # And it tracks again: within 1 s of sim time the error is back to the size of a normal run.
    error_stamps, error = probe['controller_state'].named('error', lo=resume + 1_000_000_000, hi=end)
    assert len(error_stamps) >= 0.5 * RATE
    assert np.max(np.abs(error)) < 0.02, f'max |e| = {np.max(np.abs(error)):.4f} rad after the restart'
