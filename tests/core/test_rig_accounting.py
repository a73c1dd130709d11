"""The plant's accounting without ROS: latency histogram, answer ledger, realtime clock and commands.

Wall times are integers (ns) chosen by the test, so every count below is exact.
"""
from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flm_core.rig_accounting import (
    LATENCY_EDGES_US,
    AnswerLedger,
    LatencyHistogram,
    RealtimeClock,
    RealtimeCommands,
    status_problems,
)

MS = 1_000_000
US = 1_000
PERIOD = MS  # 1 kHz


# -- LatencyHistogram ----------------------------------------------------------------------------
def test_an_edge_belongs_to_the_bin_it_closes_and_the_rest_overflow():
    histogram = LatencyHistogram()
    for latency_ns in (0, 250 * US, 250 * US + 1, 999 * US, 5000 * US, 5000 * US + 1, 10**10):
        histogram.record(latency_ns)
    #                          250 500 750 1000 1500 2000 3000 5000 over
    assert histogram.counts == [2, 1, 0, 1, 0, 0, 0, 1, 2]
    assert histogram.max_ns == 10**10


def test_the_histogram_reports_the_diagnostics_keys_in_order():
    histogram = LatencyHistogram()
    histogram.record(1200 * US)
    values = histogram.as_dict()
    assert list(values) == [f'latency_le_{edge}us' for edge in LATENCY_EDGES_US] + [
        'latency_over_5000us', 'latency_max_ms']
    assert values['latency_le_1500us'] == 1
    assert sum(v for k, v in values.items() if k != 'latency_max_ms') == 1
    assert values['latency_max_ms'] == pytest.approx(1.2, abs=1e-12)


# -- AnswerLedger --------------------------------------------------------------------------------
def test_the_first_answer_is_timed_from_the_first_publication_and_a_resend_does_not_retime():
    ledger = AnswerLedger()
    ledger.published(0, now_ns=10 * MS)
    ledger.published(0, now_ns=210 * MS)  # the re-send of the same sample
    assert ledger.answered(0, now_ns=210 * MS + 400 * US) is False
    assert ledger.latency.max_ns == 200 * MS + 400 * US
    assert ledger.latency.counts[-1] == 1


def test_more_answers_than_publications_is_excess_and_only_that():
    ledger = AnswerLedger()
    ledger.published(5 * MS, 0)
    ledger.published(5 * MS, 1)
    assert [ledger.answered(5 * MS, 2) for _ in range(3)] == [False, False, True]
    assert sum(ledger.latency.counts) == 1  # only the first answer is timed


def test_an_answer_to_a_sample_never_published_counts_nowhere():
    ledger = AnswerLedger()
    assert ledger.answered(7 * MS, 0) is False
    assert ledger.answered(7 * MS, 0) is False
    assert sum(ledger.latency.counts) == 0


def test_the_ledger_keeps_the_newest_4096_samples():
    ledger = AnswerLedger()
    for k in range(4097):
        ledger.published(k * PERIOD, k)
    assert ledger.answered(0, 10**9) is False  # forgotten: not timed
    assert sum(ledger.latency.counts) == 0
    ledger.answered(PERIOD, 10**9)
    assert sum(ledger.latency.counts) == 1


def test_clear_forgets_the_samples_but_keeps_the_histogram():
    ledger = AnswerLedger()
    ledger.published(0, 0)
    ledger.answered(0, 300 * US)
    ledger.clear()
    assert ledger.answered(0, 400 * US) is False
    assert ledger.latency.counts[1] == 1 and sum(ledger.latency.counts) == 1
    ledger.published(0, MS)  # stamps start again at 0 after a reset: a fresh record
    ledger.answered(0, MS + 100 * US)
    assert ledger.latency.counts[0] == 1


# -- RealtimeClock -------------------------------------------------------------------------------
def _run(clock, ticks):
    """Tick ``clock`` at the given (wall ns, k) pairs; the timer says its next call is a period on."""
    for now, k in ticks:
        clock.tick(now, k, lambda: PERIOD)


def test_a_clock_that_keeps_pace_has_no_overruns_and_no_drift():
    clock = RealtimeClock(PERIOD)
    _run(clock, [(k * PERIOD, k) for k in range(100)])
    assert clock.overruns == 0 and clock.drift == 0.0


def test_every_tick_due_and_not_made_is_an_overrun_and_a_period_of_drift():
    clock = RealtimeClock(PERIOD)
    _run(clock, [(0, 0), (PERIOD, 1), (5 * PERIOD, 2)])  # rcl skipped the three periods missed
    assert clock.overruns == 3
    assert clock.drift == pytest.approx(-3e-3, abs=1e-15)
    _run(clock, [(6 * PERIOD, 3)])
    assert clock.overruns == 3  # never counted twice


def test_the_segment_is_anchored_at_the_timers_schedule_not_at_a_late_first_tick():
    clock = RealtimeClock(PERIOD)
    # The first tick ran 0.4 ms late: the timer's next call is 0.6 ms away.
    clock.tick(400 * US, 0, lambda: 600 * US)
    clock.tick(PERIOD, 1, lambda: pytest.fail('asked only at a segment start'))
    assert clock.overruns == 0 and clock.drift == 0.0


def test_without_a_timer_schedule_the_first_tick_is_the_anchor():
    clock = RealtimeClock(PERIOD)
    clock.tick(7 * MS, 0, lambda: None)
    clock.tick(8 * MS, 1, lambda: None)
    assert clock.overruns == 0 and clock.drift == 0.0


def test_a_closed_segment_keeps_its_counts_and_paused_time_is_not_drift():
    clock = RealtimeClock(PERIOD)
    _run(clock, [(0, 0), (4 * PERIOD, 1)])  # 3 overruns, -3 ms
    clock.end_segment()
    clock.end_segment()  # a second close changes nothing
    # Resumed 10 s later at k = 1: a new segment, the 10 s paused are neither overruns nor drift.
    _run(clock, [(10**10, 1), (10**10 + PERIOD, 2), (10**10 + 3 * PERIOD, 3)])
    assert clock.overruns == 3 + 1
    assert clock.drift == pytest.approx(-4e-3, abs=1e-15)


def test_time_going_back_starts_a_new_segment_at_k_0():
    clock = RealtimeClock(PERIOD)
    _run(clock, [(0, 0), (PERIOD, 1), (2 * PERIOD, 2)])
    clock.end_segment()  # the reset
    _run(clock, [(3 * PERIOD, 0), (4 * PERIOD, 1)])
    assert clock.overruns == 0 and clock.drift == 0.0


# -- RealtimeCommands ----------------------------------------------------------------------------
def test_each_tick_is_on_time_late_missing_or_held():
    commands = RealtimeCommands(PERIOD)
    assert commands.at_tick(0, held=False) == 0.0  # nothing yet: missing, 0 V
    assert commands.receive(0, 1.5, current_ns=PERIOD)
    assert commands.at_tick(PERIOD, held=False) == 1.5  # answers the sample before: late
    assert commands.receive(PERIOD, 2.5, current_ns=PERIOD)
    assert commands.at_tick(PERIOD, held=False) == 2.5  # on time
    assert commands.at_tick(3 * PERIOD, held=False) == 2.5  # two samples old: missing, held on
    assert commands.at_tick(4 * PERIOD, held=True) == 0.0  # the watchdog's 0 V
    assert (commands.on_time, commands.late, commands.missing, commands.held,
            commands.samples) == (1, 1, 2, 1, 5)


def test_a_command_from_the_future_or_older_than_the_one_held_is_refused():
    commands = RealtimeCommands(PERIOD)
    assert not commands.receive(2 * PERIOD, 1.0, current_ns=PERIOD)
    assert commands.receive(PERIOD, 1.0, current_ns=PERIOD)
    assert not commands.receive(0, 9.0, current_ns=PERIOD)
    assert commands.receive(PERIOD, 2.0, current_ns=PERIOD)  # the same sample again: newest wins
    assert commands.latest == (PERIOD, 2.0)


def test_a_reset_forgets_the_command_held_so_time_can_go_back():
    commands = RealtimeCommands(PERIOD)
    commands.receive(5 * PERIOD, 1.0, current_ns=5 * PERIOD)
    commands.at_tick(5 * PERIOD, held=False)
    commands.reset()
    assert commands.latest is None
    assert commands.receive(0, 3.0, current_ns=0)  # sample 0 of the new run is not "older"
    assert commands.at_tick(0, held=False) == 3.0
    assert (commands.on_time, commands.samples) == (2, 2)  # the counts run on


EVENTS = st.lists(st.one_of(
    st.tuples(st.just('command'), st.integers(-3, 1), st.floats(-5, 5)),
    st.tuples(st.just('tick'), st.booleans(), st.integers(0, 3)),
    st.tuples(st.just('reset'), st.none(), st.none()),
), max_size=200)


@settings(deadline=None, database=None, max_examples=200)
@given(events=EVENTS)
def test_on_time_late_missing_and_held_always_add_up_to_the_samples(events):
    commands = RealtimeCommands(PERIOD)
    k = 0
    for kind, a, b in events:
        if kind == 'command':
            commands.receive((k + a) * PERIOD, b, k * PERIOD)
        elif kind == 'tick':
            commands.at_tick(k * PERIOD, held=a)
            k += 1 + b  # b ticks the timer skipped
        else:
            commands.reset()
            k = 0
        assert (commands.on_time + commands.late + commands.missing + commands.held
                == commands.samples)


# -- status_problems -----------------------------------------------------------------------------
QUIET = {'conflict_latched': False, 'interlock_latched': False, 'watchdog_active': False,
         'late_commands': 3, 'missing_commands': 2, 'overruns': 1, 'rejected_commands': 0}


def test_a_quiet_report_names_nothing_and_only_growth_is_named():
    assert status_problems(QUIET, QUIET, []) == []
    assert status_problems(QUIET, {}, []) == [
        '3 late commands', '2 missing commands', '1 ticks the plant could not make (overruns)']
    grown = {**QUIET, 'missing_commands': 7, 'rejected_commands': 4}
    assert status_problems(grown, QUIET, []) == ['5 missing commands',
                                                 '4 non-finite commands rejected']


def test_latched_states_come_first_and_name_the_controllers():
    latched = {**QUIET, 'conflict_latched': True, 'interlock_latched': True,
               'watchdog_active': True}
    assert status_problems(latched, QUIET, ['/csmc_node', '/ismc_node']) == [
        '2 controllers on one plant (/csmc_node, /ismc_node): 0 V latched until reset',
        'deflection interlock latched (0 V until reset)',
        'watchdog: no valid commands, 0 V applied']
