"""The plant's scheduling machines without ROS: watchdog, two-controller latch, lockstep and realtime.

A small driver (:class:`Rig`) plays the node: it passes wall times (integers, ns) chosen by the
test, steps a sample counter when the schedule says so and records what it publishes, so every
transition and count below is exact.
"""
from __future__ import annotations

import math
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flm_core.rig_schedule import (
    CommandDecision,
    CommandWatchdog,
    ControllerLatch,
    PlantSchedule,
    WatchdogDecision,
)

MS = 1_000_000
S = 1_000_000_000
PERIOD = MS  # 1 kHz
TIMEOUT = 0.5  # s
RESEND = 0.2  # s


class Rig:
    """The node's part: a sample counter, what was stepped and published, driven by the schedule."""

    def __init__(self, mode='lockstep', stop_time=0.0, paused=False):
        self.now = 0
        self.schedule = PlantSchedule(mode, PERIOD, self.now, command_timeout=TIMEOUT,
                                      resend_period=RESEND, stop_time=stop_time, paused=paused)
        self.k = 0
        self.applied: list[float] = []  # the command of every step, in order
        self.publications = 0
        self.logs: list[str] = []
        self.publish()

    @property
    def stamp(self) -> int:
        return self.k * PERIOD

    def publish(self):
        self.publications += 1
        self.schedule.on_published(self.k, self.now)

    def step(self, command):
        self.applied.append(self.schedule.on_step(command))
        self.k += 1
        self.publish()

    def command(self, stamp, voltage=1.0, publishers=1, at=None):
        self.now = self.now if at is None else at
        if self.schedule.on_answer(stamp, self.now):
            if self.schedule.on_publishers(publishers):
                self.logs.append('latched')
        decision = self.schedule.on_command(stamp, voltage, self.k, self.now)
        if decision.cleared:
            self.logs.append('cleared')
        if decision.step is not None:
            self.step(decision.step)
        elif decision.resend:
            self.publish()
        return decision

    def watchdog_tick(self, at):
        self.now = at
        decision = self.schedule.on_watchdog_tick(self.k, self.now)
        if decision.tripped:
            self.logs.append('tripped')
        for _ in range(decision.coast):
            self.step(0.0)
        if decision.resend:
            self.publish()
        return decision

    def realtime_tick(self, at, until_next=PERIOD):
        self.now = at
        command = self.schedule.on_realtime_tick(self.k, self.now, lambda: until_next)
        if command is not None:
            self.step(command)
        return command

    def ticks(self, start, stop, every=10 * MS):
        """Watchdog ticks every 10 ms from ``start`` to ``stop`` (wall ns, inclusive)."""
        for at in range(start, stop + 1, every):
            self.watchdog_tick(at)

    def counts(self) -> dict:
        s = self.schedule
        return {'rejected': s.rejected_commands, 'stale': s.stale_commands,
                'trips': s.watchdog.trips, 'active': s.watchdog.active,
                'watchdog_samples': s.watchdog_samples, 'conflicts': s.latch.conflicts,
                'latched': s.latch.latched}


# -- construction ----------------------------------------------------------------------------------
@pytest.mark.parametrize('kwargs,message', [
    ({'mode': 'batch'}, "mode = 'batch' must be one of lockstep, realtime"),
    ({'period_ns': 0}, 'period_ns = 0 must be an integer number of ns > 0'),
    ({'period_ns': 1e6}, 'period_ns = 1000000.0 must be an integer number of ns > 0'),
    ({'command_timeout': 0.0}, 'command_timeout = 0.0 must be a finite number of seconds > 0'),
    ({'resend_period': math.nan}, 'resend_period = nan must be a finite number of seconds > 0'),
    ({'stop_time': -1.0}, 'stop_time = -1.0 must be a finite number of seconds >= 0'),
], ids=['mode', 'period', 'float-period', 'timeout', 'resend', 'stop'])
def test_bad_settings_are_refused_with_the_name_and_the_range(kwargs, message):
    settings_ = {'mode': 'lockstep', 'period_ns': PERIOD, 'command_timeout': TIMEOUT,
                 'resend_period': RESEND, **kwargs}
    mode, period = settings_.pop('mode'), settings_.pop('period_ns')
    with pytest.raises(ValueError, match=f'^{re.escape(message)}$'):
        PlantSchedule(mode, period, 0, **settings_)


# -- ControllerLatch -------------------------------------------------------------------------------
def test_the_latch_asks_the_graph_at_most_twice_a_second_and_latches_on_two_publishers():
    latch = ControllerLatch()
    assert latch.on_excess_answer(0)
    assert not latch.on_excess_answer(499 * MS)
    assert not latch.on_publishers(1)  # one publisher sending twice: not a second rig
    assert latch.voltage(2.0) == 2.0
    assert latch.on_excess_answer(500 * MS)
    assert latch.on_publishers(2)
    assert (latch.latched, latch.conflicts, latch.voltage(2.0)) == (True, 1, 0.0)
    assert not latch.on_excess_answer(10 * S)  # latched: nothing more to ask
    assert not latch.on_publishers(3)
    latch.reset()
    assert (latch.latched, latch.conflicts, latch.voltage(2.0)) == (False, 1, 2.0)


def test_a_second_controller_latches_0_v_until_reset():
    rig = Rig()
    for k in range(3):
        rig.command(rig.stamp, voltage=1.0, at=k * MS)
    rig.command(2 * PERIOD, voltage=1.0, publishers=2, at=3 * MS)  # sample 2 answered twice
    assert rig.logs == ['latched']
    rig.command(rig.stamp, voltage=1.0, at=4 * MS)
    assert rig.applied == [1.0, 1.0, 1.0, 0.0]
    assert rig.counts()['conflicts'] == 1 and rig.counts()['stale'] == 1
    rig.schedule.reset(5 * MS)
    rig.k = 0
    rig.publish()
    rig.command(0, voltage=1.0, at=6 * MS)
    assert rig.applied[-1] == 1.0
    assert rig.counts()['latched'] is False and rig.counts()['conflicts'] == 1


def test_an_answer_to_each_resend_is_not_a_second_controller():
    rig = Rig()
    rig.publish()  # the re-send: sample 0 published twice, answered twice
    rig.schedule.on_answer(0, MS)
    assert not rig.schedule.on_answer(0, MS)
    assert rig.schedule.on_answer(0, MS)  # a third answer is one too many


# -- CommandWatchdog -------------------------------------------------------------------------------
TIMEOUT_NS = 500 * MS


def test_an_unarmed_watchdog_never_trips():
    watchdog = CommandWatchdog(TIMEOUT_NS, 0)
    assert not any(watchdog.on_tick(t, True, 0) for t in range(0, 5 * S, 10 * MS))
    assert (watchdog.active, watchdog.trips) == (False, 0)


def test_an_armed_watchdog_trips_once_after_the_timeout_strictly():
    watchdog = CommandWatchdog(TIMEOUT_NS, 0, armed=True)
    trips = []
    for t in range(10 * MS, 700 * MS, 10 * MS):
        if t == 100 * MS:
            watchdog.feed(t)
        if watchdog.on_tick(t, True, 7 * MS):
            trips.append(t)
    assert trips == [610 * MS]  # at 600 ms the silence is exactly the timeout: not yet
    assert (watchdog.active, watchdog.trips, watchdog.trip_stamp_ns) == (True, 1, 7 * MS)
    assert watchdog.clear() is True and watchdog.clear() is False
    assert watchdog.trips == 1


def test_a_late_tick_is_the_plants_deafness_not_the_controllers_silence():
    watchdog = CommandWatchdog(TIMEOUT_NS, 0, armed=True)
    watchdog.feed(0)
    # No tick for 2 s (a long callback, no CPU): all but the 50 ms slack is excused.
    assert not watchdog.on_tick(2 * S, True, 0)
    trips = [t for t in range(2 * S + 10 * MS, 3 * S, 10 * MS) if watchdog.on_tick(t, True, 0)]
    assert trips == [2 * S + 460 * MS]  # 0.5 s after 1.95 s


def test_a_paused_or_stopped_plant_excuses_the_silence():
    watchdog = CommandWatchdog(TIMEOUT_NS, 0, armed=True)
    for t in range(10 * MS, 3 * S, 10 * MS):
        assert not watchdog.on_tick(t, False, 0)
    trips = [t for t in range(3 * S, 4 * S, 10 * MS) if watchdog.on_tick(t, True, 0)]
    assert trips == [3 * S + 500 * MS]  # timed from the last tick that did not run, 2.99 s


def test_the_coast_keeps_real_time_pace_up_to_the_limit():
    watchdog = CommandWatchdog(TIMEOUT_NS, 0, armed=True)
    assert watchdog.coast(S, PERIOD) == 0  # not tripped: no coast
    for t in range(10 * MS, 511 * MS, 10 * MS):
        watchdog.on_tick(t, True, 0)
    start = 510 * MS
    assert watchdog.active
    assert watchdog.coast(start, PERIOD) == 0
    assert watchdog.coast(start + 10 * MS + 500_000, PERIOD) == 10
    assert watchdog.coast(start + 20 * MS, PERIOD, limit=4) == 4
    assert watchdog.coast(start + 20 * MS, PERIOD) == 6
    assert watchdog.coast(start + 20 * MS, PERIOD, limit=0) == 0
    assert watchdog.coasted == 20
    watchdog.restart_coast(start + 60 * S)  # resumed after a minute's pause: no burst
    assert watchdog.coast(start + 60 * S + 3 * MS, PERIOD) == 3
    watchdog.reset(start + 61 * S)
    assert (watchdog.active, watchdog.trip_stamp_ns, watchdog.trips, watchdog.coasted) == (
        False, 0, 1, 23)


# -- lockstep --------------------------------------------------------------------------------------
def test_lockstep_steps_only_on_the_current_sample_and_counts_the_rest_stale():
    rig = Rig()
    rig.command(0, 1.0)
    rig.command(0, 2.0)  # a duplicate of sample 0: late but alive
    rig.command(5 * PERIOD, 3.0)  # the future
    rig.command(PERIOD, 4.0)
    assert rig.applied == [1.0, 4.0]
    assert rig.counts()['stale'] == 2


def test_answers_to_earlier_samples_keep_the_watchdog_fed_unless_older_than_the_trip():
    rig = Rig()
    rig.command(0, 1.0, at=0)
    for at in range(10 * MS, 2 * S, 10 * MS):
        if at % (100 * MS) == 0:
            rig.command(0, 1.0, at=at)  # a controller working through a re-send's duplicates
        rig.watchdog_tick(at)
    assert rig.counts()['trips'] == 0 and rig.counts()['stale'] == 19
    rig = _tripped_rig()
    rig.command(rig.stamp, 1.0, at=601 * MS)  # back: cleared, stepped to sample 92
    for at in range(610 * MS, 2 * S, 10 * MS):
        if at % (100 * MS) == 0:
            rig.command(0, 1.0, at=at)  # older than the trip (sample 1): proves nothing
        rig.watchdog_tick(at)
    assert rig.counts()['trips'] == 2


def test_a_non_finite_command_is_counted_stepped_and_never_feeds_the_watchdog():
    rig = Rig()
    decision = rig.command(0, math.nan)
    assert math.isnan(decision.step)  # the plant's amplifier turns it into 0 V and counts it
    rig.command(rig.stamp, math.inf)
    rig.command(7 * PERIOD, -math.inf)  # stale too
    assert rig.counts()['rejected'] == 3 and rig.counts()['stale'] == 1
    rig.ticks(10 * MS, 5 * S)
    assert rig.counts()['trips'] == 0  # no valid command yet: the watchdog is not armed


def test_lockstep_waits_at_t_0_for_its_first_controller_resending_the_sample():
    rig = Rig()
    rig.ticks(10 * MS, 3 * S)
    assert rig.k == 0 and rig.counts()['trips'] == 0
    # Re-sent every resend_period (more than 0.2 s since the last publish, on a 10 ms tick).
    assert rig.publications == 1 + 14
    rig.command(0, 1.0, at=3 * S + 5 * MS)
    assert rig.applied == [1.0]


def test_the_watchdog_arms_at_the_first_valid_command_and_then_coasts_at_0_v():
    rig = Rig()
    rig.ticks(10 * MS, 2 * S)
    rig.command(0, 1.0, at=2 * S)  # the controller comes: armed
    rig.ticks(2 * S + 10 * MS, 2 * S + 500 * MS)
    assert rig.counts()['trips'] == 0
    assert rig.watchdog_tick(2 * S + 510 * MS) == WatchdogDecision(tripped=True)
    assert rig.logs == ['tripped']
    rig.ticks(2 * S + 520 * MS, 2 * S + 610 * MS)
    assert rig.applied == [1.0] + [0.0] * 100  # 100 ms at 1 kHz
    assert rig.counts()['watchdog_samples'] == 100 and rig.counts()['active']
    rig.publications = 0
    rig.ticks(2 * S + 620 * MS, 3 * S)
    assert rig.publications == rig.k - 101  # while coasting, no re-send: only the steps publish


def _tripped_rig():
    rig = Rig()
    rig.command(0, 1.0, at=0)
    rig.ticks(10 * MS, 600 * MS)  # tripped at 510 ms, at sample 1: 90 samples coasted
    assert rig.schedule.watchdog.trip_stamp_ns == PERIOD and rig.k == 91
    return rig


def test_an_answer_older_than_the_trip_does_not_clear_the_watchdog():
    rig = _tripped_rig()
    decision = rig.command(0, 2.0, at=601 * MS)
    assert decision == CommandDecision() and rig.counts()['active']
    assert rig.counts()['stale'] == 1


def test_an_answer_since_the_trip_clears_the_watchdog_and_the_plant_waits_for_the_current_one():
    rig = _tripped_rig()
    published = rig.publications
    decision = rig.command(50 * PERIOD, 2.0, at=601 * MS)
    assert decision == CommandDecision(resend=True, cleared=True)
    assert rig.publications == published + 1 and rig.logs == ['tripped', 'cleared']
    assert rig.counts()['stale'] == 1 and not rig.counts()['active']
    rig.ticks(610 * MS, 700 * MS)  # held: no more coasting, and a fresh feed
    assert rig.k == 91
    rig.command(rig.stamp, 3.0, at=701 * MS)
    assert rig.applied[-1] == 3.0 and rig.counts()['watchdog_samples'] == 90


def test_the_current_answer_while_tripped_clears_and_steps_at_once():
    rig = _tripped_rig()
    assert rig.command(rig.stamp, 2.5, at=601 * MS) == CommandDecision(step=2.5, cleared=True)
    assert rig.applied[-1] == 2.5 and rig.counts()['stale'] == 0


def test_an_invalid_answer_while_tripped_is_stale_and_clears_nothing():
    rig = _tripped_rig()
    assert rig.command(rig.stamp, math.nan, at=601 * MS) == CommandDecision()
    assert rig.counts()['active'] and rig.counts()['stale'] == 1 and rig.counts()['rejected'] == 1


def test_the_coast_stops_at_the_stop_time_and_the_stopped_plant_ignores_commands():
    rig = Rig(stop_time=0.55)
    rig.command(0, 1.0, at=0)
    rig.ticks(10 * MS, 2 * S)
    assert rig.k == 550 and rig.schedule.stopped(rig.k) and not rig.schedule.running(rig.k)
    assert rig.counts()['watchdog_samples'] == 549
    assert rig.command(rig.stamp, 1.0) == CommandDecision()
    assert rig.counts()['stale'] == 0  # a stopped plant steps nothing and counts nothing stale


def test_a_paused_lockstep_plant_ignores_commands_and_the_silence():
    rig = Rig(paused=True)
    assert rig.command(0, 1.0) == CommandDecision()
    rig.ticks(10 * MS, 5 * S)
    assert rig.publications == 1 and rig.counts() == Rig().counts()  # nothing re-sent or counted
    rig.schedule.pause(False, 5 * S)
    rig.command(0, 1.0, at=5 * S + MS)
    assert rig.applied == [1.0]


def test_a_resume_while_tripped_coasts_on_without_a_burst_for_the_paused_time():
    rig = _tripped_rig()
    rig.schedule.pause(True, 600 * MS)
    rig.ticks(610 * MS, 60 * S)
    assert rig.k == 91
    rig.schedule.pause(False, 60 * S)
    rig.ticks(60 * S + 10 * MS, 60 * S + 20 * MS)
    assert rig.k == 91 + 20


def test_a_reset_sends_time_back_and_an_answer_to_sample_0_feeds_the_watchdog_again():
    rig = _tripped_rig()
    rig.schedule.reset(601 * MS)
    rig.k = 0
    rig.publish()
    assert not rig.counts()['active'] and rig.schedule.watchdog.trip_stamp_ns == 0
    rig.ticks(610 * MS, 1090 * MS)  # less than the timeout since the reset: no second trip
    assert rig.counts()['trips'] == 1 and rig.k == 0
    rig.command(0, 4.0, at=1095 * MS)
    assert rig.applied[-1] == 4.0 and rig.k == 1
    assert rig.counts()['watchdog_samples'] == 90  # the counters keep counting since start


def test_a_live_change_of_the_settings_applies_at_once():
    rig = Rig()
    rig.command(0, 1.0, at=0)
    rig.schedule.configure(command_timeout=2.0, stop_time=0.0035)  # off the grid: k = 4
    rig.ticks(10 * MS, 1990 * MS)
    assert rig.counts()['trips'] == 0
    rig.watchdog_tick(2010 * MS)
    assert rig.counts()['trips'] == 1 and rig.k == 1
    rig.watchdog_tick(2020 * MS)
    assert rig.k == 4  # coasted up to the new stop time only
    rig.schedule.configure(stop_time=0.0)
    rig.watchdog_tick(2030 * MS)
    assert rig.k == 4 + 17  # 20 due since the trip, 3 made


def test_any_stop_time_above_0_stops_even_below_a_nanosecond():
    rig = Rig(stop_time=1e-10)
    assert rig.schedule.stopped(0) and rig.command(0, 1.0) == CommandDecision()
    rig.schedule.configure(stop_time=0.0)
    assert not rig.schedule.stopped(10**9)


# -- realtime --------------------------------------------------------------------------------------
def test_a_realtime_plant_steps_on_its_tick_with_the_command_held():
    rig = Rig('realtime')
    half = MS // 2
    rig.realtime_tick(0)  # nothing yet: missing, 0 V
    rig.command(0, 1.0, at=half)  # answers sample 0; the plant is at 1 already
    rig.realtime_tick(MS)  # late
    rig.command(3 * PERIOD, 9.0, at=MS + half)  # the plant is at 2: from the future, stale
    rig.command(PERIOD, 2.0, at=MS + half)
    rig.command(PERIOD, 3.0, at=MS + half)  # the newest answer to one sample wins
    rig.realtime_tick(2 * MS)  # answers sample 1 at sample 2: late
    rig.command(0, 5.0, at=2 * MS + half)  # older than the command held: stale
    rig.command(3 * PERIOD, 4.0, at=2 * MS + half)
    rig.realtime_tick(3 * MS)  # on time
    assert rig.applied == [0.0, 1.0, 3.0, 4.0]
    timing = rig.schedule.timing()
    assert (timing['realtime_samples'], timing['on_time_commands']) == (4, 1)
    commands = rig.schedule.commands
    assert (commands.late, commands.missing, rig.counts()['stale']) == (2, 1, 2)


def test_the_realtime_watchdog_is_armed_from_the_start_and_holds_0_v():
    rig = Rig('realtime')
    rig.ticks(10 * MS, 500 * MS)
    assert rig.counts()['trips'] == 0
    assert rig.watchdog_tick(510 * MS) == WatchdogDecision(tripped=True)
    rig.command(0, 1.0, at=511 * MS)
    assert rig.logs == ['tripped', 'cleared'] and not rig.counts()['active']
    rig.ticks(520 * MS, 1010 * MS)
    assert rig.k == 0  # the realtime watchdog never coasts: the timer steps
    rig.watchdog_tick(1020 * MS)
    assert rig.counts()['trips'] == 2
    rig.realtime_tick(1021 * MS)
    rig.realtime_tick(1022 * MS)
    assert rig.applied == [0.0, 0.0]
    assert rig.counts()['watchdog_samples'] == 2 and rig.schedule.commands.held == 2
    assert rig.command(0, math.nan, at=1023 * MS) == CommandDecision()  # not valid: still held
    assert rig.counts()['active']


def test_a_realtime_plant_does_not_resend():
    rig = Rig('realtime')
    rig.schedule.configure(command_timeout=60.0)
    rig.ticks(10 * MS, 5 * S)
    assert rig.publications == 1


def test_a_paused_or_stopped_realtime_tick_steps_nothing_and_paused_time_is_not_drift():
    rig = Rig('realtime', stop_time=0.005)
    rig.schedule.configure(command_timeout=60.0)
    for k in range(3):
        rig.realtime_tick(k * MS)
    rig.schedule.pause(True, 3 * MS)
    assert rig.realtime_tick(3 * MS) is None and rig.k == 3
    rig.schedule.pause(False, 10 * S)
    for k in range(5):
        rig.realtime_tick(10 * S + k * MS)
    assert rig.k == 5 and rig.realtime_tick(10 * S + 5 * MS) is None  # stopped at 5 ms
    timing = rig.schedule.timing()
    assert (timing['overruns'], timing['drift'], timing['realtime_samples']) == (0, 0.0, 5)


def test_realtime_overruns_and_drift_from_ticks_the_plant_could_not_make():
    rig = Rig('realtime')
    rig.schedule.configure(command_timeout=60.0)
    for at in (0, MS, 2 * MS, 6 * MS, 7 * MS):  # the timer skipped 3, 4 and 5 ms
        rig.realtime_tick(at)
    timing = rig.schedule.timing()
    assert timing['overruns'] == 3
    assert timing['drift'] == pytest.approx(-0.003, abs=1e-15)
    assert timing['realtime_samples'] == 5  # what was stepped; the overruns were never samples


def test_a_realtime_reset_sends_time_back_and_forgets_the_command_held():
    rig = Rig('realtime')
    rig.schedule.configure(command_timeout=60.0)
    for k in range(10):
        rig.command(rig.stamp, 1.0, at=k * MS)
        rig.realtime_tick(k * MS)
    rig.schedule.reset(10 * MS)
    rig.k = 0
    rig.command(0, 2.0, at=10 * MS)  # older than the 9 ms command held before the reset: accepted
    rig.realtime_tick(11 * MS)
    assert rig.applied[-1] == 2.0 and rig.counts()['stale'] == 0
    assert rig.schedule.timing()['on_time_commands'] == 11


def test_the_timing_report_has_the_diagnostics_keys_in_order():
    rig = Rig()
    rig.command(0, 1.0, at=300_000)
    timing = rig.schedule.timing()
    assert list(timing)[:4] == ['realtime_samples', 'on_time_commands', 'overruns', 'drift']
    assert timing['latency_le_500us'] == 1
    assert timing['latency_max_ms'] == pytest.approx(0.3, abs=1e-15)
    assert len(timing) == 4 + 9 + 1


def test_the_loop_rate_is_steps_per_wall_second_since_the_last_report():
    rig = Rig()
    for k in range(250):
        rig.command(rig.stamp, 0.0, at=k * MS)
    assert rig.schedule.loop_rate(500 * MS) == pytest.approx(500.0)
    assert rig.schedule.loop_rate(S) == 0.0


@settings(deadline=None, database=None, max_examples=200)
@given(events=st.lists(st.tuples(
    st.sampled_from(['command', 'tick', 'watchdog', 'pause', 'resume', 'reset']),
    st.integers(-2, 1), st.booleans(), st.integers(0, 700)), max_size=150))
def test_every_realtime_sample_is_counted_once_whatever_happens(events):
    rig = Rig('realtime')
    for kind, offset, valid, wait_ms in events:
        at = rig.now + wait_ms * MS // 10
        if kind == 'command':
            rig.command(rig.stamp + offset * PERIOD, 1.0 if valid else math.nan, at=at)
        elif kind == 'tick':
            rig.realtime_tick(at)
        elif kind == 'watchdog':
            rig.watchdog_tick(at)
        elif kind in ('pause', 'resume'):
            rig.now = at
            rig.schedule.pause(kind == 'pause', at)
        else:
            rig.now = at
            rig.schedule.reset(at)
            rig.k = 0
        c = rig.schedule.commands
        assert c.on_time + c.late + c.missing + c.held == c.samples == len(rig.applied)
        assert rig.schedule.watchdog_samples == c.held
