"""The linearised spillover loop (flm_core.spillover.closed_loop_poles, laws' linear_feedback).

The numbers docs/spillover.md explains the verdicts with: the paper's laws leave the lumped link's
mode exactly undamped (the zero dynamics of the equivalent control), so the beam's mismatch pushes
it into the right half plane for every switching slope; the D-laws damp it on the lumped model,
and their gains decide whether the beam's higher modes stay stable.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flm_core.beam import beam_link_model
from flm_core.extended import VARIANTS
from flm_core.laws import make_controller
from flm_core.link_model import lumped_link_model
from flm_core.model import FlexibleLinkParameters, coefficients
from flm_core.spillover import TUNED_DISMC, closed_loop_poles

PARAMS = FlexibleLinkParameters()
DT = 1e-3


def _settings(kind: str) -> dict:
    return dict(next(v for v in VARIANTS if v.controller == kind).settings)


def test_paper_law_rows_are_the_hand_derived_ones():
    a, b, c, _ = coefficients(PARAMS)
    lam, k = 2.0, 7.0
    np.testing.assert_allclose(make_controller('csmc', {}).linear_feedback(k),
                               np.array([-k * lam, -a, b - lam - k, 0.0, 0.0]) / c, rtol=1e-14)
    np.testing.assert_allclose(make_controller('ismc', {}).linear_feedback(k),
                               np.array([-lam ** 2 - 2 * k * lam, -a, b - 2 * lam - k, 0.0,
                                         -k * lam ** 2]) / c, rtol=1e-14)
    with pytest.raises(ValueError, match='slope'):
        make_controller('ismc', {}).linear_feedback()


@pytest.mark.parametrize('kind', ['csmc', 'ismc'])
def test_equivalent_control_leaves_the_lumped_link_mode_undamped(kind):
    """On the design model the cancellation is exact: the link rings at sqrt(K_s/J_l) forever."""
    poles = closed_loop_poles(lumped_link_model(PARAMS), make_controller(kind, {}).linear_feedback(0.0))
    assert abs(poles[0].real) < 1e-9
    assert abs(abs(poles[0].imag) - math.sqrt(PARAMS.k_stiff / PARAMS.j_link)) < 1e-9


@pytest.mark.parametrize('kind', ['csmc', 'ismc'])
@pytest.mark.parametrize('slope', [0.0, 1.0, 10.0, 100.0, 1000.0])
def test_paper_laws_on_the_undamped_beam_are_unstable_for_every_slope(kind, slope):
    poles = closed_loop_poles(beam_link_model(PARAMS, 5, 0.0),
                              make_controller(kind, {}).linear_feedback(slope), DT)
    assert poles[0].real > 1e-3
    assert 15.0 < abs(poles[0].imag) < 20.0


def test_paper_law_on_the_damped_beam_is_unstable_only_at_middle_slopes():
    """zeta = 0.02: stable for a small or a large slope, unstable between (the limit cycle)."""
    model = beam_link_model(PARAMS, 5, 0.02)
    growth = {k: closed_loop_poles(model, make_controller('ismc', {}).linear_feedback(k), DT)[0].real
              for k in (0.0, 10.0, 1000.0)}
    assert growth[0.0] < -0.1 and growth[1000.0] < -0.1
    assert growth[10.0] > 0.3


def test_dismc_as_tuned_on_the_lumped_model_loses_the_undamped_beam():
    row = make_controller('dismc', _settings('dismc')).linear_feedback()
    assert closed_loop_poles(lumped_link_model(PARAMS), row, DT)[0].real < -4.0
    assert closed_loop_poles(beam_link_model(PARAMS, 5, 0.02), row, DT)[0].real < -1.0
    unstable = closed_loop_poles(beam_link_model(PARAMS, 5, 0.0), row, DT)
    assert unstable[0].real > 0.05
    assert 100.0 < abs(unstable[0].imag) < 1100.0


def test_the_retuned_dismc_is_stable_on_every_plant_of_the_goal():
    row = make_controller('dismc', TUNED_DISMC).linear_feedback()
    for zeta in (0.0, 0.02):
        assert closed_loop_poles(beam_link_model(PARAMS, 5, zeta), row, DT)[0].real < -0.01
    assert closed_loop_poles(lumped_link_model(PARAMS), row, DT)[0].real < -4.0
