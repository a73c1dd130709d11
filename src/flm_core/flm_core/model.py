r"""Linear model of the Quanser SRV02 rotary flexible link (Kumar and Ohri, eqs 7-15).

States ``x = [theta, alpha, theta_dot, alpha_dot]`` (hub angle, link deflection, their rates; rad and
rad/s); input motor voltage ``V`` (volt). From the Lagrange equations (7) and (8) and the motor torque (9),

.. math::

    \ddot\theta = A\alpha - B\dot\theta + C V, \qquad
    \ddot\alpha = -D\alpha + B\dot\theta - C V

with :math:`A = K_s/J_{eq}`, :math:`B = (\eta_m\eta_g K_t K_m K_g^2 + B_{eq}R_m)/(J_{eq}R_m)`,
:math:`C = \eta_m\eta_g K_t K_g/(J_{eq}R_m)`, :math:`D = K_s(J_{eq}+J_l)/(J_{eq}J_l)`.
The paper prints :math:`K_m` in C where eq 9 gives :math:`K_t`; the two are equal in Table 1, and we use
the :math:`K_t` that the derivation gives (see docs/derivation.md).

This module has no rclpy import.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import NamedTuple

import numpy as np

from flm_core.parameters import ParameterSpec, SpecTable

__all__ = [
    'PHYSICAL_SPECS',
    'UNCERTAINTY_SPECS',
    'FlexibleLinkParameters',
    'LinkCoefficients',
    'coefficients',
    'state_space',
    'motor_torque',
    'dynamics',
    'open_loop_poles',
]

#: Table 1 of the paper. ``k_g`` is the SRV02 high-gear train, 14 x 5 = 70 (the paper's "14:5").
PHYSICAL_SPECS = SpecTable([
    ParameterSpec('j_eq', 0.0026, 'equivalent hub inertia J_eq (kg m^2)', 1e-6, 10.0, open_low=False),
    ParameterSpec('j_link', 0.0038, 'link inertia J_link about the hub (kg m^2)', 1e-6, 10.0),
    ParameterSpec('b_eq', 0.004, 'equivalent viscous friction B_eq (N m s/rad)', 0.0, 10.0),
    ParameterSpec('eta_g', 0.9, 'gearbox efficiency eta_g', 0.01, 1.0),
    ParameterSpec('eta_m', 0.69, 'motor efficiency eta_m', 0.01, 1.0),
    ParameterSpec('k_g', 70.0, 'total gear ratio K_g (SRV02 high gear 14 x 5)', 1.0, 1000.0),
    ParameterSpec('k_t', 0.00767, 'motor torque constant K_t (N m/A)', 1e-5, 10.0),
    ParameterSpec('k_m', 0.00767, 'motor back-emf constant K_m (V s/rad)', 1e-5, 10.0),
    ParameterSpec('r_m', 2.6, 'armature resistance R_m (ohm)', 1e-3, 1000.0),
    ParameterSpec('k_stiff', 1.3522, 'link stiffness K_stiff (N m/rad)', 1e-4, 1000.0),
    ParameterSpec('link_mass', 0.065, 'link mass m (kg); documents the rig, not in the model', 1e-4, 100.0),
    ParameterSpec('link_length', 0.42, 'link length l (m); tip deflection = l * alpha', 1e-3, 10.0),
])

#: Per-parameter scale factors: the simulated plant uses ``nominal * factor``.
UNCERTAINTY_SPECS = SpecTable([
    ParameterSpec(f'uncertainty.{spec.name}', 1.0,
                  f'scale factor on {spec.name} in the simulated plant (controller keeps nominal)',
                  0.1, 10.0)
    for spec in PHYSICAL_SPECS
])


@dataclass(frozen=True)
class FlexibleLinkParameters:
    """Physical parameters of the rig (Table 1), validated on construction.

    Parameters
    ----------
    j_eq, j_link, b_eq, eta_g, eta_m, k_g, k_t, k_m, r_m, k_stiff, link_mass, link_length : float
        See :data:`PHYSICAL_SPECS` for meaning, units and allowed ranges.

    Raises
    ------
    FlmParameterError
        If a value is not finite or outside its range (a ``ValueError``).
    """

    j_eq: float = 0.0026
    j_link: float = 0.0038
    b_eq: float = 0.004
    eta_g: float = 0.9
    eta_m: float = 0.69
    k_g: float = 70.0
    k_t: float = 0.00767
    k_m: float = 0.00767
    r_m: float = 2.6
    k_stiff: float = 1.3522
    link_mass: float = 0.065
    link_length: float = 0.42

    def __post_init__(self) -> None:
        for item in fields(self):
            object.__setattr__(self, item.name,
                               PHYSICAL_SPECS[item.name].validate(getattr(self, item.name)))

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> FlexibleLinkParameters:
        """Build from a ``{name: value}`` mapping, ignoring names that are not physical."""
        names = {item.name for item in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})

    def scaled(self, factors: Mapping[str, float]) -> FlexibleLinkParameters:
        """Return a copy with each named parameter multiplied by its factor.

        ``factors`` may use bare names (``'k_stiff'``) or uncertainty names
        (``'uncertainty.k_stiff'``).
        """
        changes = {}
        for name, factor in factors.items():
            bare = name.removeprefix('uncertainty.')
            UNCERTAINTY_SPECS[f'uncertainty.{bare}'].validate(factor)
            changes[bare] = getattr(self, bare) * float(factor)
        return replace(self, **changes)

    def as_dict(self) -> dict[str, float]:
        """Return ``{name: value}``."""
        return {item.name: getattr(self, item.name) for item in fields(self)}


class LinkCoefficients(NamedTuple):
    """The coefficients A, B, C, D of eqs 12-15 (1/s^2, 1/s, rad/(V s^2), 1/s^2)."""

    a: float
    b: float
    c: float
    d: float


def coefficients(params: FlexibleLinkParameters) -> LinkCoefficients:
    r"""Return A, B, C, D of eqs 12-15.

    .. math::

        A = K_s/J_{eq},\quad B = \frac{\eta_m\eta_g K_t K_m K_g^2 + B_{eq}R_m}{J_{eq}R_m},\quad
        C = \frac{\eta_m\eta_g K_t K_g}{J_{eq}R_m},\quad D = \frac{K_s(J_{eq}+J_l)}{J_{eq}J_l}
    """
    p = params
    gain = p.eta_m * p.eta_g * p.k_t
    a = p.k_stiff / p.j_eq
    b = (gain * p.k_m * p.k_g ** 2 + p.b_eq * p.r_m) / (p.j_eq * p.r_m)
    c = gain * p.k_g / (p.j_eq * p.r_m)
    d = p.k_stiff * (p.j_eq + p.j_link) / (p.j_eq * p.j_link)
    return LinkCoefficients(a, b, c, d)


def state_space(params: FlexibleLinkParameters) -> tuple[np.ndarray, np.ndarray]:
    """Return the state matrix (4 x 4) and input vector (4,) of eq 10.

    Row 4 has ``+B`` on ``theta_dot`` and ``-C`` on the voltage, from eq 8: the link deflection is
    driven by minus the hub acceleration.
    """
    a, b, c, d = coefficients(params)
    amat = np.array([
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
        [0.0, a, -b, 0.0],
        [0.0, -d, b, 0.0],
    ])
    bvec = np.array([0.0, 0.0, c, -c])
    return amat, bvec


def motor_torque(params: FlexibleLinkParameters, voltage: float, hub_rate: float) -> float:
    r"""Torque on the hub from the DC motor through the gearbox, eq 9 (N m).

    .. math:: T = \eta_m\eta_g K_t K_g (V_m - K_g K_m \dot\theta)/R_m
    """
    p = params
    return p.eta_m * p.eta_g * p.k_t * p.k_g * (voltage - p.k_g * p.k_m * hub_rate) / p.r_m


def dynamics(t: float, x: np.ndarray, u: float, params: FlexibleLinkParameters,
             disturbance=None) -> np.ndarray:
    """State derivative ``f(t, x, u, params)`` for ``solve_ivp``: eq 10 plus the disturbance.

    Built from the Lagrange equations directly (not from :func:`state_space`) so that tests can
    check one against the other.

    Parameters
    ----------
    t : float
        Time (s), used by the disturbance only.
    x : array_like, shape (4,)
        State ``[theta, alpha, theta_dot, alpha_dot]``.
    u : float
        Motor voltage (V).
    params : FlexibleLinkParameters
        Physical parameters of the simulated plant.
    disturbance : object with ``value(t)`` returning shape (4,), optional
        Additive disturbance on each state derivative (eq 27).
    """
    p = params
    theta_dot, alpha, alpha_dot = x[2], x[1], x[3]
    torque = motor_torque(p, u, theta_dot)
    # J_eq th'' + J_l (th'' + al'') = T - B_eq th',  J_l (th'' + al'') + K al = 0
    theta_ddot = (torque - p.b_eq * theta_dot + p.k_stiff * alpha) / p.j_eq
    alpha_ddot = -p.k_stiff * alpha / p.j_link - theta_ddot
    dx = np.array([theta_dot, alpha_dot, theta_ddot, alpha_ddot], dtype=float)
    if disturbance is not None:
        dx = dx + disturbance.value(t)
    return dx


def open_loop_poles(params: FlexibleLinkParameters) -> np.ndarray:
    """Eigenvalues of the state matrix, sorted by real then imaginary part."""
    poles = np.linalg.eigvals(state_space(params)[0])
    return poles[np.lexsort((poles.imag, poles.real))]

