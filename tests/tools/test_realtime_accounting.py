"""Offline: ``flm analyze``'s realtime section, from the plant's /diagnostics counters."""

from __future__ import annotations

import math

from flm_tools.analysis import realtime_accounting

COUNTERS = {'realtime_samples': 1000, 'on_time_commands': 970, 'late_commands': 20,
            'missing_commands': 6, 'watchdog_samples': 4, 'overruns': 3, 'drift': -0.0031,
            'latency_le_250us': 10, 'latency_le_500us': 900, 'latency_le_1000us': 60,
            'latency_over_5000us': 2, 'latency_max_ms': 7.5, 'watchdog_trips': 1}


def test_counts_add_up_and_are_printed():
    timing = realtime_accounting(COUNTERS)
    assert timing.consistent
    assert timing.late_fraction == 0.026
    assert timing.histogram == [('<=250us', 10), ('<=500us', 900), ('<=1000us', 60),
                                ('>5000us', 2)]
    text = '\n'.join(timing.lines())
    assert 'on time 970 (97.00 %), late 20 (2.00 %), missing 6 (0.60 %), held by the watchdog 4' in text
    assert 'overruns 3' in text and 'drift -3.100 ms' in text
    assert '(max 7.500 ms, 972 answers)' in text


def test_counts_that_do_not_add_up_are_flagged():
    timing = realtime_accounting({**COUNTERS, 'on_time_commands': 900})
    assert not timing.consistent
    assert 'counts do not add up' in timing.lines()[0]


def test_a_lockstep_run_has_no_realtime_section():
    assert realtime_accounting({'watchdog_trips': 0, 'late_commands': 0}) is None
    assert realtime_accounting({'realtime_samples': 0}) is None
    assert math.isnan(realtime_accounting({'realtime_samples': 5}).drift)
