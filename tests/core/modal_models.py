"""A synthetic plant model of more than four states, for the tests of the plant-model seam.

The paper's lumped link (hub and one link mode) with ``extra`` further link oscillators ``r_i``
driven by the hub's acceleration and acting back on the hub, as a beam's higher modes are: states
``[theta, q, theta_dot, q_dot, r_1, r_1_dot, ...]`` (``n = 4 + 2 extra``), link angle
``alpha = q + sum r_i`` and a strain gauge that weighs the oscillators more than ``q`` (as a root
gauge weighs a beam's higher modes). Every entry depends on the physical parameters, so a sweep's
draws change it. Not a model of the rig: a linear system with the seam's shapes to step.
"""
from __future__ import annotations

import numpy as np

from flm_core.link_model import LinkModel
from flm_core.model import FlexibleLinkParameters, state_space

#: Frequencies of the extra oscillators in units of the link's sqrt(k_stiff / j_link), their
#: damping ratio, how hard the hub's acceleration drives them, how hard they pull on the hub,
#: and the gauge's weight on them.
FREQUENCY_RATIOS = (6.4, 17.5)
DAMPING = 0.02
DRIVE = 0.05
BACK = 0.02
GAUGE_WEIGHT = 5.0


def oscillator_link_model(params: FlexibleLinkParameters, extra: int = 1) -> LinkModel:
    """The lumped model plus ``extra`` (1 or 2) oscillators: ``n = 4 + 2 extra`` states."""
    lumped_a, lumped_b = state_space(params)
    n = 4 + 2 * extra
    amat = np.zeros((n, n))
    bvec = np.zeros(n)
    amat[:4, :4] = lumped_a
    bvec[:4] = lumped_b
    base = np.sqrt(params.k_stiff / params.j_link)
    joint_map = np.zeros((4, n))
    joint_map[:, :4] = np.eye(4)
    gauge_row = np.zeros(n)
    gauge_row[1] = 1.0
    oscillators = [(4 + 2 * i, 5 + 2 * i, FREQUENCY_RATIOS[i] * base) for i in range(extra)]
    for r, _, _ in oscillators:
        amat[2, r] = BACK * lumped_a[2, 1]          # the hub feels each oscillator's spring
    for r, rdot, omega in oscillators:
        amat[r, rdot] = 1.0
        # r'' = -omega^2 r - 2 zeta omega r' - DRIVE theta''   (theta'' is row 2 of A)
        amat[rdot] = -DRIVE * amat[2]
        bvec[rdot] = -DRIVE * bvec[2]
        amat[rdot, r] += -omega ** 2
        amat[rdot, rdot] += -2.0 * DAMPING * omega
        joint_map[1, r] = 1.0
        joint_map[3, rdot] = 1.0
        gauge_row[r] = GAUGE_WEIGHT
    lift = np.zeros((n, 4))
    lift[:4] = np.eye(4)
    disturbance_map = np.zeros((n, 4))
    disturbance_map[:4] = np.eye(4)
    return LinkModel(f'oscillators{extra}', amat, bvec, disturbance_map, joint_map, gauge_row, lift)


def oscillator_builder(extra: int):
    """A :data:`flm_core.plant.LINK_MODELS` entry for ``extra`` oscillators."""
    def build(params: FlexibleLinkParameters) -> LinkModel:
        return oscillator_link_model(params, extra)

    def entry(values):
        return build
    return entry
