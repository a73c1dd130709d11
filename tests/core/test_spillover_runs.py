"""Real runs of the spillover study, short, with the verdicts they have at the study's 35 s.

Each horizon is chosen so that the verdict is already the 35 s one (checked when the study was
run: docs/spillover.md): the interlock of I-SMC on the undamped beam trips at 3.2 s; the limit-cycle
test needs two 5 s windows, so those runs are at least 10 s (D-ISMC's mode-2 growth, 0.1 1/s, is
above the floor from 15 s on).
"""
from __future__ import annotations

import pytest

from flm_core.spillover import (
    LIMIT_CYCLE_FLOOR,
    SPILLOVER_CONDITIONS,
    SPILLOVER_GOALS,
    TUNED_DISMC,
    run_case,
    spillover_cases,
)

RETUNED = {**SPILLOVER_CONDITIONS,
           **{name: TUNED_DISMC[name] for name in ('switching_gain', 'damping.link_frequency')}}


def _case(controller: str, plant: str):
    return spillover_cases([controller], ['true_state'], [plant], (True,))[0]


def test_ismc_on_the_undamped_beam_trips_the_interlock():
    row = run_case(_case('ismc', 'beam N=5 z=0'), 4.0)
    assert row.verdict == 'interlock'
    assert row.metrics['peak_deflection'] > 0.5


def test_ismc_on_the_lumped_link_rings_for_ever():
    """The undamped zero dynamics at sqrt(K_s/J_l), excited by the disturbance: a limit cycle."""
    row = run_case(_case('ismc', 'lumped'), 10.0)
    assert row.verdict == 'limit cycle'
    assert 5e-3 < row.metrics['rms_deflection_tail'] < 2e-2


def test_dismc_as_tuned_on_the_lumped_model_grows_mode_2_on_the_undamped_beam():
    row = run_case(_case('dismc', 'beam N=5 z=0'), 15.0)
    assert row.verdict == 'limit cycle'
    assert row.metrics['rms_deflection_tail'] > LIMIT_CYCLE_FLOOR


@pytest.mark.parametrize('plant, conditions', [
    ('beam N=5 z=0.02', None), ('beam N=5 z=0', RETUNED)], ids=['study-damped-beam', 'retuned-undamped'])
def test_dismc_tracks_where_its_loop_is_stable(plant, conditions):
    row = run_case(_case('dismc', plant), 10.0, conditions)
    assert row.verdict == 'tracks'
    goal = SPILLOVER_GOALS['true_state']
    assert row.metrics['chattering'] < goal['chattering']
    assert row.metrics['peak_voltage'] < 1.0
