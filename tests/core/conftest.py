"""Fixtures of the pure (no rclpy) unit tests: Table 1 as printed and the model built from it."""
from __future__ import annotations

import pytest

from flm_core.model import FlexibleLinkParameters, state_space

#: Table 1 of the paper as printed, with K_g = 70 (the SRV02 high gear 14 x 5, printed "14:5").
TABLE1 = {
    'j_eq': 0.0026, 'j_link': 0.0038, 'b_eq': 0.004, 'eta_g': 0.9, 'eta_m': 0.69, 'k_g': 70.0,
    'k_t': 0.00767, 'k_m': 0.00767, 'r_m': 2.6, 'k_stiff': 1.3522, 'link_mass': 0.065,
    'link_length': 0.42,
}


@pytest.fixture
def table1() -> dict:
    return dict(TABLE1)


@pytest.fixture
def params() -> FlexibleLinkParameters:
    return FlexibleLinkParameters(**TABLE1)


@pytest.fixture
def matrices(params):
    """``(A, b)`` of eq 10 for Table 1."""
    return state_space(params)
