"""Fault: both cores busy with other work while the loop runs.

Promise: in lockstep the results do not depend on the machine's load (the plant waits for each
command), so a run under load is sample for sample the idle run; in real time the plant cannot wait,
and every sample that did not get the command computed for it is counted on /diagnostics (late:
the previous sample's command was applied; missing: an older one or none; watchdog: 0 V), never
silently, and the plant's own accounting adds up (on time + late + missing + held by the watchdog
= samples stepped; the ticks it could not make itself are its overruns, and its sim-vs-wall drift
is what they cost).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest
from faultkit import (
    PLANT_STATUS,
    Probe,
    assert_grid,
    busy_loop_code,
    classify_realtime,
    offline_loop,
    start_controller,
    start_plant,
)
from std_srvs.srv import SetBool

from flm_bringup import system

pytestmark = pytest.mark.slow

BUSY_SECONDS = 120.0  # upper bound only: the processes are stopped when the test ends


def _load_both_cores(processes) -> list:
    workers = [processes.start(sys.executable, '-c', busy_loop_code(BUSY_SECONDS), name=f'busy{i}')
               for i in range(max(2, os.cpu_count() or 2))]
    return workers


def _lockstep_run(ros_context, processes, duration, label):
    # A probe of its own per run: one reused across two rigs took the stopped plant's reports
    # ("matched everything") and its own match of the stopped writer for the new rig's, and the
    # plant resumed before the probe heard it (ci-v: sample 0 missing from the second run).
    probe = Probe(ros_context, topics=('joint_states',), name=f'fault_probe_{label}')
    # Identical whatever the load as long as no answer takes longer than command_timeout (then
    # the watchdog trips, counted and reported: a stalled controller is a failed controller).
    plant = start_plant(processes, stop_time=duration, command_timeout=5.0, start_paused=True)
    controller = start_controller(processes, 'ismc')
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    stop_ns = round(duration * 1e9)
    probe.wait_sim_time(duration, timeout=180)
    probe.wait(lambda: probe['joint_states'].newest >= stop_ns, timeout=30)
    states = probe['joint_states'].states(hi=stop_ns + 1)
    applied = probe['joint_states'].applied(hi=stop_ns)
    controller.stop()
    plant.stop()
    probe.wait_rig_gone(timeout=60)
    return states, applied


def test_lockstep_under_cpu_load_is_identical_to_the_idle_run(ros_context, processes):
    duration = 0.15
    (idle_stamps, idle_states), (_, idle_applied) = _lockstep_run(ros_context, processes, duration, 'idle')
    workers = _load_both_cores(processes)
    (busy_stamps, busy_states), (_, busy_applied) = _lockstep_run(ros_context, processes, duration, 'busy')
    assert all(w.running for w in workers), 'the load must last the whole loaded run'

    assert_grid(idle_stamps)
    np.testing.assert_array_equal(busy_stamps, idle_stamps)
    np.testing.assert_array_equal(busy_states, idle_states)
    np.testing.assert_array_equal(busy_applied, idle_applied)
    # And both are the offline loop, so "identical" is not "identically wrong".
    expected = offline_loop('ismc', round(duration * 1000))
    np.testing.assert_array_equal(idle_states[:-1], expected['states'])
    np.testing.assert_array_equal(idle_applied, expected['applied'])


def test_realtime_under_cpu_load_counts_every_sample_without_its_command(ros_context, processes):
    # 5 kHz: a tick every 0.2 ms, below the state->command round trip of two Python processes
    # (~0.5 ms at the median idle, bench figure 4), so with both cores busy commands are late.
    rate = 5000.0
    period = round(1e9 / rate)
    duration = 0.4
    samples = round(duration * rate)
    probe = Probe(ros_context)
    plant = start_plant(processes, mode='realtime', rate=rate, stop_time=duration, start_paused=True,
                        diagnostics_period=0.2)
    controller = start_controller(processes, 'ismc', diagnostics_period=0.2)
    # Connected both ways before the clock starts, each side matched on its own: the controller
    # hears the states, the plant hears the controller (and the probe hears both). Resumed only
    # once both cores are loaded.
    probe.start_rig(system.rig('ismc', record=False), [plant, controller], timeout=60, resume=False)
    workers = _load_both_cores(processes)
    response = probe.call(probe.node.create_client(SetBool, 'flm/pause'), SetBool.Request(data=False))
    assert response.success
    stop_ns = round(duration * 1e9)
    probe.wait_sim_time(duration, timeout=120)
    probe.wait(lambda: probe['joint_states'].newest >= stop_ns, timeout=30)
    status = probe.fresh_status(PLANT_STATUS, timeout=20)
    probe.wait_commands_taken(timeout=30)
    assert all(w.running for w in workers)

    applied_stamps, applied = probe['joint_states'].applied(hi=stop_ns, period_ns=period)
    np.testing.assert_array_equal(applied_stamps, np.arange(samples, dtype=np.int64) * period)
    command_at = {k: m.effort[0] for k, m in probe['voltage_command'].by_stamp.items()}
    counts = classify_realtime(applied_stamps, applied, command_at, period)
    late, other = counts['late'], counts['other']
    assert late + other > 0, 'two busy cores and a 5 kHz Python loop: some commands must be late'
    assert status['late_commands'] == late
    assert status['missing_commands'] + status['watchdog_samples'] == other
    assert sum(counts.values()) == samples
    # The plant's own accounting adds up: every stepped sample counted once.
    assert status['realtime_samples'] == samples
    assert status['on_time_commands'] == counts['on_time']
    assert (status['on_time_commands'] + status['late_commands'] + status['missing_commands']
            + status['watchdog_samples']) == samples
    # Ticks it could not make itself are reported, and the drift is what they cost.
    assert status['overruns'] >= 0
    assert -(status['overruns'] + 1) * period * 1e-9 <= status['drift'] <= 0.0
    answered = sum(v for k, v in status.items() if k.startswith(('latency_le_', 'latency_over_')))
    assert 0 < answered <= len(command_at)
    # Not only counted: the status level says so too (a monitor may show nothing else).
    warnings = [h for h in probe.status_history if h[1] == PLANT_STATUS and h[2] == 1
                and ('late commands' in h[3] or 'missing commands' in h[3])]
    assert warnings, 'late or missing commands must raise the plant status to WARN'
