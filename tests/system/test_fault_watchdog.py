"""Fault: the controller process dies (SIGKILL) in the middle of a lockstep run, then comes back.

Promise: the plant applies 0 V from the first sample the dead controller does not answer (within
``command_timeout`` of wall time it stops waiting and coasts at 0 V, real-time paced), counts the trip
on /diagnostics, and a restarted controller takes over exactly as a fresh one would: the whole run is
replayed sample by sample on the core to prove it. A recorder runs alongside: the bag shows the gap.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
import rosutil
from faultkit import (
    ISMC_STATUS,
    PLANT_STATUS,
    Probe,
    assert_grid,
    replay_law,
    replay_states,
    ros_args,
    start_controller,
    start_plant,
)

from flm_bringup import system
from flm_ros_common.interface import TOPICS
from flm_tools.bag import read_bag, stamp_from_cdr

pytestmark = pytest.mark.slow

# s of wall time. A controller that stalls this long before the kill trips the watchdog by design
# (a stalled controller is a failed one), and the test would see two trips: 0.3 s is within reach
# of a scheduling stall on two cores shared by several test runs, 2 s leaves a wide margin; the
# coasting the test judges starts at the trip whatever its length.
COMMAND_TIMEOUT = 2.0
# 200 Hz: while the plant coasts it publishes at real-time pace, and the probe must keep every sample
# even on a loaded machine.
RATE = 200.0
PERIOD_NS = round(1e9 / RATE)
RECORDER_STATUS = 'recorder: bag'


def test_controller_sigkill_gives_zero_volts_and_a_restarted_controller_takes_over(ros_context, processes,
                                                                                  tmp_path):
    # The controllers publish their internals: the probe reads the error the restarted one tracks.
    probe = Probe(ros_context, topics=('joint_states', 'voltage_command', 'controller_state'))
    bag = tmp_path / 'run.mcap'
    recorder = processes.start('recorder', *ros_args(bag=str(bag), sample_tap=True))
    plant = start_plant(processes, sample_tap=True, rate=RATE, command_timeout=COMMAND_TIMEOUT,
                        diagnostics_period=0.1,
                        stop_time=120.0, start_paused=True)
    first = start_controller(processes, 'ismc', publish_internals=True)
    # The plant, the recorder and the probe must each get the controller's first command (a fixed
    # 2 s wait lost the restarted controller's first 2.7 s of commands in the bag once): resumed
    # on the launcher's rule.
    probe.start_rig(system.rig('ismc'), [recorder, plant, first], timeout=60)
    probe.wait_sim_time(0.4, timeout=60)
    before_kill = probe.fresh_status(PLANT_STATUS, timeout=10)
    assert before_kill['watchdog_trips'] == 0, f'the watchdog tripped before the kill: {before_kill}'
    first.send_signal(signal.SIGKILL)
    first.wait(timeout=10)

    # The plant notices within command_timeout, reports it and coasts at 0 V.
    status = probe.wait_status(PLANT_STATUS, lambda s: s['watchdog_active'], timeout=20)
    assert status['watchdog_trips'] == 1
    assert status['level'] == 1 and 'watchdog' in status['message']
    # Some coasting to see in the record. The last command is read only then: under load the
    # probe's command backlog lags behind the /diagnostics report (read at once, it was 0.6 s
    # short of the true last answer once).
    coasting_at = round(status['sim_time'] * 1e9)
    probe.wait_sim_time(coasting_at * 1e-9 + 0.3, timeout=20)
    killed_at = probe['voltage_command'].newest
    # (<=: SIGKILL can land between the deliveries of one command, so the probe may hold an
    # answer the plant never got; the plant then tripped at that very sample.)
    assert killed_at <= coasting_at

    # Paused while the new controller joins, so the probe hears its very first command. Not
    # Probe.start_rig: the killed controller's endpoints and last reports (same status name) stay
    # on the graph until its lease runs out, so the rule would pass on them; the waits below
    # count what was matched since the restart.
    probe.set_paused(True)
    known = probe.publisher_gids('flm/voltage_command')
    probe_matched = dict(probe.matches)
    since = len(probe.status_history)
    # its death stops every wait
    ros_context.depend_on([start_controller(processes, 'ismc', publish_internals=True)])
    probe.wait(lambda: probe.publisher_gids('flm/voltage_command') - known, timeout=60,
               message='the restarted controller does not show up on the graph')
    # The plant and the probe must each get its first command: its writer must have matched
    # each of them (a fixed 2 s wait lost its first 2.7 s of commands in the bag once). The
    # recorder writes the commands the plant takes, from the plant's tap (sample_tap): it has
    # no reader of the command to wait for.
    probe.wait_matched_all([ISMC_STATUS], timeout=60, since=since)
    # ...and the probe's own subscriptions have matched its writers (matches since made: the
    # current count still holds the killed controller).
    probe.wait_matched_since(probe_matched, ('voltage_command', 'controller_state'), timeout=60)
    probe.set_paused(False)
    probe.wait_status(PLANT_STATUS, lambda s: not s['watchdog_active'], timeout=30)
    resumed_from = probe['joint_states'].newest
    probe.wait_sim_time(resumed_from * 1e-9 + 4.1, timeout=180)
    # Paused, so that the probe and the recorder get everything sent so far; judge up to there.
    probe.set_paused(True)
    ros_context.spin_for(2.0)
    end = min(log.newest for log in probe.logs.values()) - PERIOD_NS
    final = probe.fresh_status(PLANT_STATUS, timeout=10)
    assert final['watchdog_trips'] == 1 and not final['watchdog_active']
    assert probe.fresh_status(ISMC_STATUS, timeout=10)['resets'] == 0
    # The bag holds a plant report from the pause too (a report lost on the way comes back only
    # at the writer's next heartbeat): flm analyze reads the trip from it. And every sample up
    # to the end judged: the last stamp the recorder wrote on each topic is past it (delivery is
    # in order per writer; the restarted controller is the only one left on its topic).
    probe.wait_status(RECORDER_STATUS, lambda s: s.get('sim_time /plant_node: plant', -1.0)
                      >= final['sim_time']
                      and all(s.get(f'stamp /{TOPICS[key]}', -1) >= end
                              for key in ('joint_states', 'voltage_command')),
                      timeout=60)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0, recorder.describe()

    # Every sample was published and stepped: the plant never skipped time, only the input changed.
    stamps, states = probe['joint_states'].states(hi=end + PERIOD_NS)
    assert_grid(stamps, period_ns=PERIOD_NS)
    applied_stamps, applied = probe['joint_states'].applied(hi=end, period_ns=PERIOD_NS)
    assert_grid(applied_stamps, period_ns=PERIOD_NS)
    np.testing.assert_array_equal(states, replay_states(applied, PERIOD_NS), err_msg='the plant integrated '
                                  'something other than the voltage it reports as applied')

    # The command record shows the gap: nothing between the last answer of the first controller
    # and the first answer of the second. The new controller's first answers may be to samples
    # the plant coasted past while it computed them (the plant then re-sends the sample it is at,
    # and the controller answers the newest state only): further gaps, but only before the plant
    # accepts its first answer. (This test expected exactly one gap, which held only when the
    # first answer beat the watchdog's next 10 ms tick: it reran once in CI.)
    command_stamps, commands = probe['voltage_command'].series('effort', hi=end)
    gaps = np.flatnonzero(np.diff(command_stamps) > PERIOD_NS)
    assert len(gaps) >= 1, 'expected a gap in the commands'
    last_first = command_stamps[gaps[0]]      # last sample the first controller answered
    first_second = command_stamps[gaps[0] + 1]  # first sample the second controller saw
    assert last_first == killed_at
    command_at = dict(zip(command_stamps.tolist(), commands))

    applied_at = dict(zip(applied_stamps.tolist(), applied))
    # The first sample the plant stepped without an answer: the one after the last answer, or
    # that last one itself when the kill stopped it from reaching the plant.
    unanswered = next(s for s in applied_stamps.tolist()
                      if s not in command_at or applied_at[s] != command_at[s])
    assert unanswered in (last_first, last_first + PERIOD_NS), (unanswered, last_first)
    before = applied_stamps < unanswered
    np.testing.assert_array_equal(applied[before], [command_at[s] for s in applied_stamps[before]])
    # SIGKILL can land between the deliveries the other way round too: the plant got the dead
    # controller's answer to the next sample and the probe did not (nobody is left to repeat it,
    # ci-k). The plant then applied a voltage the probe never saw at that one sample, and coasts
    # from the next.
    coast_from = unanswered
    if unanswered not in command_at and applied_at[unanswered] != 0.0:
        assert unanswered == last_first + PERIOD_NS, (unanswered, last_first)
        coast_from = unanswered + PERIOD_NS
    # From the first unanswered sample on, 0 V until the plant accepts an answer of the new
    # controller for the sample it is at; from then on that controller's commands.
    resume = next(s for s in applied_stamps.tolist()
                  if s >= first_second and s in command_at and applied_at[s] == command_at[s])
    rejoin_gaps = command_stamps[gaps[1:] + 1]
    assert np.all(rejoin_gaps <= resume), (f'commands missing after the new controller took over '
                                           f'at {resume}: gaps before {rejoin_gaps.tolist()}')
    coasting = (applied_stamps >= coast_from) & (applied_stamps < resume)
    assert np.count_nonzero(coasting) >= 0.25 * RATE, 'the record must show the coasting gap'
    np.testing.assert_array_equal(applied[coasting], 0.0)
    tail = applied_stamps >= resume
    np.testing.assert_array_equal(applied[tail], [command_at[s] for s in applied_stamps[tail]])

    # Both controllers computed exactly what a fresh law computes from the states they saw (each
    # answers every state it takes, so the states it saw are those of its answers' stamps).
    state_at = dict(zip(stamps.tolist(), states))
    for answered in (command_stamps <= last_first, command_stamps >= first_second):
        seen = command_stamps[answered]
        np.testing.assert_array_equal(
            commands[answered], replay_law('ismc', seen, np.array([state_at[k] for k in seen.tolist()])))

    # And it tracks again: the longer the plant coasted the farther it drifted, but within 3.5 s of
    # sim time the error is back to the size of a normal run (offline: also after 20 s of coasting).
    error_stamps, error = probe['controller_state'].named('error', lo=resume + 3_500_000_000, hi=end)
    assert len(error_stamps) >= 0.4 * RATE
    assert np.max(np.abs(error)) < 0.02, f'max |e| = {np.max(np.abs(error)):.4f} rad after the restart'

    # The bag shows it too: the same one gap in the commands, the plant's samples unbroken, and
    # flm analyze reports the trip.
    contents = read_bag(bag)
    assert contents.complete

    def recorded(topic):
        return np.array(sorted({stamp_from_cdr(m.data) for m in contents.messages if m.topic == topic}))

    bag_commands = recorded('/flm/voltage_command')
    bag_commands = bag_commands[bag_commands < end]
    # (The recorder may have matched the plant and the first controller a little after the probe:
    # a subscription on the graph is not yet a matched one.)
    assert bag_commands[0] < last_first
    first_part = command_stamps[(command_stamps >= bag_commands[0]) & (command_stamps <= last_first)]
    # The killed controller's last answers may be missing from the bag (never one before them):
    # a lagging reader cannot get what a SIGKILLed writer had not yet delivered, since nobody is
    # left to repeat it. How many depends on how far the recorder lags at the kill, which is
    # the machine's load, not our code (ci-f: 45 answers; with other tests beside it 1.8 s of
    # them), so no bound on it is asserted: only that what the bag holds is unbroken.
    first_bag = bag_commands[bag_commands <= last_first]
    assert len(first_bag), 'the bag holds none of the first controller\'s answers'
    np.testing.assert_array_equal(first_bag, first_part[:len(first_bag)])
    # The restarted controller was matched on both sides before the plant resumed: the bag holds
    # every one of its answers.
    second = bag_commands[bag_commands >= first_second]
    np.testing.assert_array_equal(second, command_stamps[command_stamps >= first_second])
    bag_states = recorded('/flm/joint_states')
    bag_states = bag_states[bag_states <= end]
    assert bag_states[0] < last_first
    assert_grid(bag_states, first=bag_states[0], period_ns=PERIOD_NS)
    result = rosutil.run_script('flm', 'analyze', bag, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'watchdog_trips=1' in result.stdout, result.stdout
