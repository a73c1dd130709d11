r"""The plant-model seam: a linear model of hub and link, whatever the link's discretisation.

Every plant the simulator steps is a linear time-invariant system driven by the motor voltage and by
the four channels of the paper's disturbance (eq 27: one on each of ``theta', alpha', theta'',
alpha''``):

.. math::

    \dot x = A x + B V + G d(t), \qquad
    [\theta, \alpha, \dot\theta, \dot\alpha]^T = J x, \qquad
    g_{\mathrm{raw}} = c_g^T x

with ``n`` states. :class:`LinkModel` holds those matrices and nothing else, so the exact
zero-order-hold stepper, the batch of ``flm sweep``, the plant node and the offline simulator treat the
paper's lumped link (``n = 4``, :func:`lumped_link_model`) and a link with bending modes alike. ``J``
is what ``flm/joint_states`` reports (hub angle, link deflection angle, their rates); ``c_g`` is the
strain gauge's reading before its calibration gain, noise and quantisation.

This module has no rclpy import.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flm_core.backend import ordered_matvec
from flm_core.model import FlexibleLinkParameters, state_space

__all__ = [
    'JOINT_COORDINATES',
    'LinkModel',
    'lumped_link_model',
]

#: What :attr:`LinkModel.joint_map` computes from a state, in order.
JOINT_COORDINATES = ('theta', 'alpha', 'theta_dot', 'alpha_dot')


def _frozen(value, shape: tuple[int, ...], name: str) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != shape:
        raise ValueError(f'LinkModel.{name} has shape {array.shape}, expected {shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'LinkModel.{name} has a non-finite entry')
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class LinkModel:
    """A linear model of the rig: state matrices plus how the rig's outputs read its state.

    Parameters
    ----------
    name : str
        ``'lumped'`` or ``'beam'`` (what ``link_model`` says).
    amat : array_like, shape (n, n)
        State matrix ``A``.
    bvec : array_like, shape (n,)
        Input vector ``B`` (per volt).
    disturbance_map : array_like, shape (n, 4)
        ``G``: how the four channels of eq 27 (``theta', alpha', theta'', alpha''``) enter the state
        derivatives.
    joint_map : array_like, shape (4, n)
        ``J``: ``[theta, alpha, theta_dot, alpha_dot] = J x``.
    gauge_row : array_like, shape (n,)
        ``c_g``: the strain gauge's raw reading ``c_g . x`` (rad, before gain and noise).
    lift : array_like, shape (n, 4)
        The state of the rig whose joint coordinates are a given ``initial_state`` (4 values):
        ``x0 = lift @ initial_state``; ``joint_map @ lift`` is the identity.

    Raises
    ------
    ValueError
        If a matrix has the wrong shape or a non-finite entry.
    """

    name: str
    amat: np.ndarray
    bvec: np.ndarray
    disturbance_map: np.ndarray
    joint_map: np.ndarray
    gauge_row: np.ndarray
    lift: np.ndarray

    def __post_init__(self) -> None:
        amat = np.asarray(self.amat, dtype=float)
        if amat.ndim != 2 or amat.shape[0] != amat.shape[1] or amat.shape[0] < 4:
            raise ValueError(f'LinkModel.amat has shape {amat.shape}, expected (n, n) with n >= 4')
        n = amat.shape[0]
        for name, shape in (('amat', (n, n)), ('bvec', (n,)), ('disturbance_map', (n, 4)),
                            ('joint_map', (4, n)), ('gauge_row', (n,)), ('lift', (n, 4))):
            object.__setattr__(self, name, _frozen(getattr(self, name), shape, name))

    @property
    def n_states(self) -> int:
        """Number of states ``n``."""
        return self.amat.shape[0]

    @property
    def states_are_joints(self) -> bool:
        """True when the state *is* the joint coordinates (``J`` and ``lift`` the identity), as in
        the lumped model: then a plant reads its joints without a product.
        """
        eye = np.eye(4)
        return (self.n_states == 4 and np.array_equal(self.joint_map, eye)
                and np.array_equal(self.lift, eye))

    @property
    def gauge_reads_alpha(self) -> bool:
        """True when the gauge's raw reading is the link angle itself (``c_g`` is row 1 of ``J``)."""
        return bool(np.array_equal(self.gauge_row, self.joint_map[1]))

    def initial_state(self, joints) -> np.ndarray:
        """The state whose joint coordinates are ``joints`` (4 values), shape (n,).

        ``lift @ joints`` in the order of :func:`~flm_core.backend.ordered_matvec`, which a batch of
        plants reproduces run by run.
        """
        return ordered_matvec(self.lift, np.asarray(joints, dtype=float))


def lumped_link_model(params: FlexibleLinkParameters) -> LinkModel:
    """The paper's 4-state model (eqs 7-15): the state *is* the joint coordinates.

    The gauge reads ``alpha``; the disturbance's four channels act on the four derivatives.
    """
    amat, bvec = state_space(params)
    eye = np.eye(4)
    return LinkModel('lumped', amat, bvec, eye, eye, eye[1], eye)
