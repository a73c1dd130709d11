r"""The flexible link as a uniform Euler-Bernoulli beam: an assumed-modes model with N bending modes.

The paper's plant (eqs 7-15) lumps the link into a rigid bar on a torsional spring. Here the link is a
uniform beam of length :math:`L` clamped to the hub, its deflection in the hub's frame expanded in the
first N clamped-free eigenfunctions,

.. math::

    w(x, t) = \sum_{i=1}^N \phi_i(x)\, q_i(t), \qquad \phi_i(L) = L, \qquad
    \alpha = w(L)/L = \sum_i q_i .

With generalised coordinates :math:`[\theta, q_1 .. q_N]` the Lagrange equations are

.. math::

    \begin{bmatrix} J_{eq} + J_l & h^T \\ h & m \end{bmatrix}
    \begin{bmatrix} \ddot\theta \\ \ddot q \end{bmatrix}
    + \begin{bmatrix} b_v & 0 \\ 0 & c_q \end{bmatrix}
      \begin{bmatrix} \dot\theta \\ \dot q \end{bmatrix}
    + \begin{bmatrix} 0 & 0 \\ 0 & k \end{bmatrix}
      \begin{bmatrix} \theta \\ q \end{bmatrix}
    = \begin{bmatrix} g_v \\ 0 \end{bmatrix} V

with :math:`h_i = \int\rho x\phi_i`, :math:`m_{ij} = \int\rho\phi_i\phi_j`,
:math:`k_{ij} = \int EI\phi_i''\phi_j''`, the hub's motor gain :math:`g_v` and viscous plus back-emf
coefficient :math:`b_v` those of eq 9 (:func:`flm_core.model.motor_torque`, so B and C are the
paper's) and the optional modal damping :math:`c_q = \mathrm{diag}(2\zeta\omega_i m_{ii})`.
:func:`hub_link_state_space` assembles any shape's integrals; with the rigid shape
:math:`\phi(x) = x` and :math:`k = K_s` it gives the paper's eq 10 to round-off (a test).

The mass per length :math:`\rho = 3J_l/L^3` gives the beam the link's inertia about the hub, and
:math:`EI = \rho L^4 \omega_1^2/(\beta_1 L)^4 = 3K_sL/(\beta_1L)^4` makes its first clamped-free
frequency :math:`\omega_1 = \sqrt{K_s/J_l}`, the hub-locked oscillation from which the bench identifies
:math:`K_s`. For Table 1: :math:`\rho = 0.153871` kg/m, :math:`EI = 0.137819` N m\ :sup:`2`.

Table 1's frequencies (rad/s; ``flm modes`` prints them, docs/beam.md derives everything):

====  ==========  ======================  =====================
mode  hub locked  hub free, exact         hub free, N = 6
====  ==========  ======================  =====================
1     18.8638     28.9629                 28.9629
2     118.217     120.394                 120.394
3     331.012     331.779                 331.779
4     648.651     649.041                 649.041
5     1072.27     1072.50                 1072.50
====  ==========  ======================  =====================

The issue's "near 120, 330, 650 rad/s" are modes 2-4 (hub locked 118, 331, 649; hub free 120, 332,
649). The first hub-free mode, 28.96 rad/s, is below the lumped model's :math:`\sqrt{D}` = 29.60
rad/s: the root of a beam moves with the hub, so less of the link swings against it than a rigid bar's.

This module has no rclpy import.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from flm_core.errors import FlmParameterError
from flm_core.link_model import LinkModel
from flm_core.model import FlexibleLinkParameters, motor_torque
from flm_core.parameters import ParameterSpec, SpecTable

__all__ = [
    'BEAM_SPECS',
    'MAX_MODES',
    'BeamProperties',
    'ModeRow',
    'ShapeIntegrals',
    'beam_link_model',
    'beam_properties',
    'beam_shape_integrals',
    'clamped_free_mode',
    'clamped_free_mode_slope',
    'clamped_free_roots',
    'exact_hub_beam_frequencies',
    'gauge_gain',
    'hub_beam_boundary_matrix',
    'hub_beam_frequency_function',
    'hub_link_state_space',
    'link_deflection',
    'mode_table',
    'natural_frequencies',
    'shape_integrals',
    'static_tip_load_errors',
    'static_tip_load_shape',
]

#: Most bending modes the model takes (the eigenfunctions are evaluated stably far beyond this).
MAX_MODES = 8
#: Largest modal damping ratio accepted (critical damping of every mode).
MAX_MODAL_DAMPING = 1.0
#: Gauss-Legendre points on [0, L]: exact for polynomials of degree 255. The products of eight modes
#: (oscillating at up to 2 beta_8 L = 47 rad over the beam) are converged from 32 points on (32 to
#: 256 agree to 2e-14 of the largest entry); m and k then match their closed forms to 1.4e-14.
QUADRATURE_POINTS = 128

#: The lift's shape is rounded to this grid so that its tip sums to 1 exactly (see beam_link_model).
_TIP_GRID = 2.0 ** 40

#: The beam's settings, with their ranges; ``gauge_position`` is further bounded by ``link_length``
#: (checked by :func:`beam_link_model`, since the range depends on another parameter).
BEAM_SPECS = SpecTable([
    ParameterSpec('link_modes', 5, 'bending modes N of the beam link model', 1, MAX_MODES),
    ParameterSpec('modal_damping', 0.0, 'modal damping ratio zeta of every bending mode', 0.0,
                  MAX_MODAL_DAMPING),
    ParameterSpec('gauge_position', 0.0,
                  'strain gauge position x_g from the hub (m), in [0, link_length)', 0.0, 10.0),
])


class BeamProperties(NamedTuple):
    """The uniform beam standing in for the link: length (m), mass per length (kg/m), EI (N m^2)."""

    length: float
    rho: float
    ei: float


class ShapeIntegrals(NamedTuple):
    r"""The integrals of N shape functions that enter the equations of motion.

    ``h`` (N,) :math:`\int\rho x\phi_i` (kg m^2), ``m`` (N, N) :math:`\int\rho\phi_i\phi_j` (kg m^2),
    ``k`` (N, N) :math:`\int EI\phi_i''\phi_j''` (N m).
    """

    h: np.ndarray
    m: np.ndarray
    k: np.ndarray



def _brentq():
    """The ``brentq`` of scipy.optimize, imported when a root is first solved for, not with the module.

    Every plant_node and recorder imports this module (the plant's link models, the recorder's
    drawing of a bent link), and only a beam needs scipy here: ``scipy.optimize`` was 0.43 s of
    plant_node's 1.2 s of imports (``python -X importtime``, 2026-12-23), paid by each of the
    rig's processes at every start; ``eigh`` below is imported the same way.
    """
    from scipy.optimize import brentq

    return brentq

def clamped_free_roots(count: int) -> np.ndarray:
    r"""The first ``count`` roots :math:`\lambda_i = \beta_i L` of :math:`1 + \cos\lambda\cosh\lambda = 0`.

    Solved as :math:`\cos\lambda + 1/\cosh\lambda = 0`, which has one root in each
    :math:`((i-1)\pi, i\pi)` and does not overflow: 1.87510, 4.69409, 7.85476, 10.9955, ...
    """
    brentq = _brentq()

    def equation(lam):
        return math.cos(lam) + 1.0 / math.cosh(lam)

    return np.array([brentq(equation, (i - 1) * math.pi, i * math.pi, xtol=1e-15, rtol=1e-15)
                     for i in range(1, count + 1)])


def clamped_free_mode(lam: float, xi) -> tuple[np.ndarray, np.ndarray]:
    r"""A clamped-free eigenfunction and its second derivative in :math:`\xi = \beta x`, tip value 2.

    .. math::

        \phi(\xi) = \cosh\xi - \cos\xi - \sigma(\sinh\xi - \sin\xi), \qquad
        \sigma = \frac{\cosh\lambda + \cos\lambda}{\sinh\lambda + \sin\lambda}

    Written this way it cancels catastrophically for a high mode (near the tip :math:`\cosh\xi` and
    :math:`\sigma\sinh\xi` agree to about :math:`e^{-\lambda}` relative, 6e-11 for mode 8). With
    :math:`E = e^{-\lambda}` and :math:`\Delta = 1 - E^2 + 2E\sin\lambda`, the hyperbolic part is

    .. math::

        \cosh\xi - \sigma\sinh\xi = a\,e^{\xi-\lambda} + b\,e^{-\xi}, \quad
        a = (\sin\lambda - \cos\lambda - E)/\Delta, \quad b = (1 + E(\sin\lambda + \cos\lambda))/\Delta

    with both exponentials at most 1 on the beam, and :math:`\sigma = (1 + E^2 + 2E\cos\lambda)/\Delta`.

    Parameters
    ----------
    lam : float
        :math:`\beta L`, a root of :func:`clamped_free_roots`.
    xi : array_like
        :math:`\beta x`, in :math:`[0, \lambda]`.

    Returns
    -------
    phi, phi_xixi : ndarray
        :math:`\phi` and :math:`d^2\phi/d\xi^2`; :math:`\phi(\lambda) = \pm 2`.
    """
    xi = np.asarray(xi, dtype=float)
    a, b, sigma = _mode_coefficients(lam)
    hyperbolic = a * np.exp(xi - lam) + b * np.exp(-xi)
    trig = np.cos(xi) - sigma * np.sin(xi)
    return hyperbolic - trig, hyperbolic + trig


def clamped_free_mode_slope(lam: float, xi) -> np.ndarray:
    r""":math:`d\phi/d\xi` of :func:`clamped_free_mode`, in the same stable form; 0 at the root.

    .. math:: \phi'(\xi) = a\,e^{\xi-\lambda} - b\,e^{-\xi} + \sin\xi + \sigma\cos\xi
    """
    xi = np.asarray(xi, dtype=float)
    a, b, sigma = _mode_coefficients(lam)
    return a * np.exp(xi - lam) - b * np.exp(-xi) + np.sin(xi) + sigma * np.cos(xi)


def _mode_coefficients(lam: float) -> tuple[float, float, float]:
    # (a, b, sigma) of clamped_free_mode's stable form.
    e = math.exp(-lam)
    s, c = math.sin(lam), math.cos(lam)
    delta = 1.0 - e * e + 2.0 * e * s
    return (s - c - e) / delta, (1.0 + e * (s + c)) / delta, (1.0 + e * e + 2.0 * e * c) / delta


def beam_properties(params: FlexibleLinkParameters) -> BeamProperties:
    r"""The beam of the link: :math:`\rho = 3J_l/L^3`, :math:`EI = \rho L^4 (K_s/J_l)/(\beta_1L)^4`."""
    length = params.link_length
    rho = 3.0 * params.j_link / length ** 3
    lam1 = clamped_free_roots(1)[0]
    ei = rho * length ** 4 * (params.k_stiff / params.j_link) / lam1 ** 4
    return BeamProperties(length, rho, ei)


@functools.cache
def _unit_rule(points: int) -> tuple[np.ndarray, np.ndarray]:
    # leggauss solves a 128 x 128 eigenproblem (tens of ms); the rule on [-1, 1] is computed once.
    nodes, weights = np.polynomial.legendre.leggauss(points)
    nodes.setflags(write=False)
    weights.setflags(write=False)
    return nodes, weights


def _quadrature(length: float) -> tuple[np.ndarray, np.ndarray]:
    nodes, weights = _unit_rule(QUADRATURE_POINTS)
    return (nodes + 1.0) * (0.5 * length), weights * (0.5 * length)


def shape_integrals(shapes, curvatures, beam: BeamProperties) -> ShapeIntegrals:
    r""":math:`h`, :math:`m`, :math:`k` of any shape functions, by Gauss-Legendre quadrature on [0, L].

    Parameters
    ----------
    shapes, curvatures : callable
        ``f(x)`` for an array ``x`` of positions (m) returning shape (N, len(x)): the shapes
        :math:`\phi_i(x)` (m) and their second derivatives :math:`\phi_i''(x)` (1/m).
    beam : BeamProperties
        Length, mass per length and bending stiffness.
    """
    x, weights = _quadrature(beam.length)
    phi = np.atleast_2d(shapes(x))
    curvature = np.atleast_2d(curvatures(x))
    weighted = phi * (beam.rho * weights)
    h = weighted @ x
    m = weighted @ phi.T
    k = (curvature * (beam.ei * weights)) @ curvature.T
    # The quadrature sums in a different order for (i, j) and (j, i); the matrices are symmetric.
    return ShapeIntegrals(h, 0.5 * (m + m.T), 0.5 * (k + k.T))


@functools.cache
def _normalised_roots(n_modes: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    # (lambda_i, 1 / phi_i(lambda_i)): the roots and the factors that make phi_i(L) = L (times L).
    roots = clamped_free_roots(n_modes)
    return tuple(roots.tolist()), tuple(1.0 / clamped_free_mode(lam, lam)[0] for lam in roots)


def _clamped_free_shapes(length: float, n_modes: int):
    """``(shapes, curvatures, roots)``: the first N clamped-free modes normalised to phi(L) = L."""
    roots, tips = _normalised_roots(n_modes)
    scales = [length * tip for tip in tips]

    def shapes(x):
        return np.array([scale * clamped_free_mode(lam, lam * x / length)[0]
                         for lam, scale in zip(roots, scales)])

    def curvatures(x):
        return np.array([scale * (lam / length) ** 2 * clamped_free_mode(lam, lam * x / length)[1]
                         for lam, scale in zip(roots, scales)])

    return shapes, curvatures, np.array(roots)


def link_deflection(x, q, length: float) -> tuple[np.ndarray, np.ndarray]:
    r"""The beam link's deflection and slope at ``x`` for the modal coordinates ``q``.

    .. math::

        w(x) = \sum_{i=1}^N \phi_i(x)\, q_i, \qquad w'(x) = \sum_{i=1}^N \phi_i'(x)\, q_i

    with the model's shapes (:func:`beam_link_model`: clamped-free, :math:`\phi_i(L) = L`), so
    :math:`w(0) = w'(0) = 0` and :math:`w(L) = L\sum q_i = L\alpha`. In the hub's frame: ``x``
    along the undeflected link, ``w`` across it.

    Parameters
    ----------
    x : array_like
        Positions along the link (m), in [0, ``length``].
    q : array_like, shape (N,)
        Modal coordinates :math:`q_1..q_N` (the plant state's entries after :math:`\theta`), N in 1..8.
    length : float
        The link's length :math:`L` (m), > 0.

    Returns
    -------
    w : ndarray
        Deflection (m), the shape of ``x``.
    slope : ndarray
        :math:`dw/dx` (dimensionless), the shape of ``x``.

    Raises
    ------
    FlmParameterError
        If ``q`` does not hold 1 to 8 finite values or ``length`` is not a positive number.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 1 or not 1 <= q.size <= MAX_MODES or not np.all(np.isfinite(q)):
        raise FlmParameterError(f'q = {q.tolist()!r} must be 1 to {MAX_MODES} finite modal coordinates')
    if not (isinstance(length, (int, float, np.floating)) and math.isfinite(length) and length > 0.0):
        raise FlmParameterError(f'length = {length!r} must be a positive number (m)')
    x = np.asarray(x, dtype=float)
    roots, tips = _normalised_roots(q.size)
    w = np.zeros_like(x)
    slope = np.zeros_like(x)
    for lam, tip, qi in zip(roots, tips, q):
        xi = lam * x / length
        w += (qi * length * tip) * clamped_free_mode(lam, xi)[0]
        slope += (qi * lam * tip) * clamped_free_mode_slope(lam, xi)
    return w, slope


def beam_shape_integrals(params: FlexibleLinkParameters, n_modes: int) -> ShapeIntegrals:
    """:func:`shape_integrals` of the first ``n_modes`` clamped-free modes of the link's beam."""
    shapes, curvatures, _ = _clamped_free_shapes(params.link_length, _check_modes(n_modes))
    return shape_integrals(shapes, curvatures, beam_properties(params))


def static_tip_load_shape(x, length: float) -> np.ndarray:
    r"""The static deflection under a tip load, scaled to a tip of :math:`L` (:math:`\alpha = 1`).

    .. math:: \psi(x) = x^2(3L - x)/(2L^2)
    """
    x = np.asarray(x, dtype=float)
    return x * x * (3.0 * length - x) / (2.0 * length ** 2)


def gauge_gain(length: float, gauge_position: float) -> float:
    r"""The strain gauge's calibration: reading :math:`= G\,w''(x_g)` reads :math:`\alpha` for a static bend.

    The static tip-load bend :math:`w = P x^2(3L - x)/(6EI)` has :math:`w''(x_g) = P(L - x_g)/EI`
    and :math:`\alpha = w(L)/L = PL^2/(3EI)`, so

    .. math:: G = \frac{L^2}{3(L - x_g)}, \qquad G = L/3 \text{ at the root.}

    The calibration is the exact beam's: an N-mode bend reads :math:`\alpha` only to the
    truncation of its curvature series (docs/beam.md gives the figures).
    """
    return length * length / (3.0 * (length - gauge_position))


def hub_link_state_space(params: FlexibleLinkParameters, integrals: ShapeIntegrals,
                         damping=None) -> tuple[np.ndarray, np.ndarray]:
    r"""The state matrix and input vector of hub plus link for any shape functions' integrals.

    State :math:`x = [\theta, q_1..q_N, \dot\theta, \dot q_1..\dot q_N]` (2N + 2); the hub's torque is
    eq 9's (:func:`~flm_core.model.motor_torque`) less the viscous friction :math:`B_{eq}\dot\theta`,
    so with :math:`g_v = T(V{=}1, \dot\theta{=}0)` and
    :math:`b_v = B_{eq} - T(V{=}0, \dot\theta{=}1)`

    .. math::

        A = \begin{bmatrix} 0 & I \\ -M^{-1}K & -M^{-1}C \end{bmatrix}, \quad
        B = \begin{bmatrix} 0 \\ M^{-1} [g_v, 0..0]^T \end{bmatrix}

    with :math:`M`, :math:`K = \mathrm{diag}(0, k)`, :math:`C = \mathrm{diag}(b_v, c_q)` as in the
    module docstring.

    Parameters
    ----------
    params : FlexibleLinkParameters
        Hub, motor and link parameters (``j_eq`` and the motor's; ``j_link`` only through ``h``, ``m``).
    integrals : ShapeIntegrals
        The shapes' ``h``, ``m``, ``k``.
    damping : array_like, shape (N, N), optional
        The link's damping matrix :math:`c_q` (N m s); none by default.

    Returns
    -------
    amat : ndarray, shape (2N + 2, 2N + 2)
    bvec : ndarray, shape (2N + 2,)
    """
    h = np.atleast_1d(np.asarray(integrals.h, dtype=float))
    n = h.size
    size = n + 1
    mass = np.empty((size, size))
    # The link's inertia about the hub is J_link for every shape: rho = 3 J_l / L^3 makes it so.
    mass[0, 0] = params.j_eq + params.j_link
    mass[0, 1:] = h
    mass[1:, 0] = h
    mass[1:, 1:] = integrals.m
    stiffness = np.zeros((size, size))
    stiffness[1:, 1:] = integrals.k
    friction = np.zeros((size, size))
    friction[0, 0] = params.b_eq - motor_torque(params, 0.0, 1.0)
    if damping is not None:
        friction[1:, 1:] = damping
    force = np.zeros(size)
    force[0] = motor_torque(params, 1.0, 0.0)
    amat = np.zeros((2 * size, 2 * size))
    amat[:size, size:] = np.eye(size)
    amat[size:, :size] = -np.linalg.solve(mass, stiffness)
    amat[size:, size:] = -np.linalg.solve(mass, friction)
    bvec = np.concatenate([np.zeros(size), np.linalg.solve(mass, force)])
    return amat, bvec



def _check_modes(n_modes) -> int:
    if isinstance(n_modes, np.integer):
        n_modes = int(n_modes)
    return BEAM_SPECS['link_modes'].validate(n_modes)


def _check_gauge_position(gauge_position, length: float) -> float:
    # Not BEAM_SPECS' own range check: the range ends at link_length, another parameter.
    if isinstance(gauge_position, bool) or not isinstance(gauge_position, (int, float, np.floating)):
        raise FlmParameterError(f"parameter 'gauge_position' = {gauge_position!r} must be a number")
    value = float(gauge_position)
    allowed = f'[0, {length:g}) (below link_length: the free tip has no curvature to read)'
    if not math.isfinite(value):
        raise FlmParameterError(f"parameter 'gauge_position' = {value!r} must be finite, allowed {allowed}")
    if not 0.0 <= value < length:
        raise FlmParameterError(
            f"parameter 'gauge_position' = {value!r} is outside the allowed range {allowed}")
    return value


def _modal_frequencies(beam: BeamProperties, roots: np.ndarray) -> np.ndarray:
    # omega_i = (beta_i L)^2 sqrt(EI / (rho L^4)): the clamped-free (hub locked) frequencies.
    return roots ** 2 * math.sqrt(beam.ei / (beam.rho * beam.length ** 4))


def beam_link_model(params: FlexibleLinkParameters, n_modes: int, modal_damping: float = 0.0,
                    gauge_position: float = 0.0) -> LinkModel:
    r"""The link as a beam with ``n_modes`` clamped-free bending modes: a :class:`LinkModel` 'beam'.

    State :math:`x = [\theta, q_1..q_N, \dot\theta, \dot q_1..\dot q_N]` (2N + 2 states).

    * ``amat``, ``bvec``: :func:`hub_link_state_space` of the modes' integrals, with the modal damping
      :math:`c_q = \mathrm{diag}(2\zeta\omega_i m_{ii})`, :math:`\omega_i` the i-th clamped-free
      (hub locked) frequency and :math:`m_{ii} = \int\rho\phi_i^2` the i-th modal mass, so that the
      hub-locked mode i alone decays as :math:`e^{-\zeta\omega_i t}`.
    * ``joint_map``: :math:`\theta`, :math:`\alpha = \sum q_i`, :math:`\dot\theta`,
      :math:`\dot\alpha = \sum\dot q_i` (:math:`\phi_i(L) = L`).
    * ``gauge_row``: the strain gauge at :math:`x_g` reads the curvature there, calibrated on a static
      tip load so that a static bend reads :math:`\alpha`:
      :math:`g = \frac{L^2}{3(L - x_g)} w''(x_g)`, which is :math:`(L/3)w''(0)` at the root.
    * ``disturbance_map``: eq 27's four channels act on the hub rows only: the
      :math:`\theta'` channel on :math:`\dot\theta`'s row, the :math:`\theta''` channel on
      :math:`\ddot\theta`'s, added as in the lumped model; the two :math:`\alpha` channels map to
      nothing (eq 27 has no distribution along a beam to take them from).
    * ``lift``: an initial :math:`\alpha` (and :math:`\dot\alpha`) is the static tip-load shape
      :func:`static_tip_load_shape` projected on the modes (mass-weighted least squares
      :math:`m c = \int\rho\phi\psi`), rescaled so that :math:`\sum c_i = 1` (and rounded to
      :math:`2^{-40}`, the first mode taking up the rest, so that the sum is exact in floating
      point): the tip is exact and ``joint_map @ lift`` is the identity.

    Parameters
    ----------
    params : FlexibleLinkParameters
        The simulated plant's parameters.
    n_modes : int
        Bending modes N, 1 to 8.
    modal_damping : float
        Damping ratio :math:`\zeta` of every mode, in [0, 1].
    gauge_position : float
        Strain gauge position :math:`x_g` from the hub (m), in [0, link_length).

    Raises
    ------
    FlmParameterError
        If an argument is outside its range (the message names it and the range).
    """
    n_modes = _check_modes(n_modes)
    if isinstance(modal_damping, np.floating):
        modal_damping = float(modal_damping)
    zeta = BEAM_SPECS['modal_damping'].validate(modal_damping)
    length = params.link_length
    x_g = _check_gauge_position(gauge_position, length)
    beam = beam_properties(params)
    shapes, curvatures, roots = _clamped_free_shapes(length, n_modes)
    integrals = shape_integrals(shapes, curvatures, beam)
    omegas = _modal_frequencies(beam, roots)
    damping = np.diag(2.0 * zeta * omegas * np.diag(integrals.m))
    amat, bvec = hub_link_state_space(params, integrals, damping)

    size = n_modes + 1
    joint_map = np.zeros((4, 2 * size))
    joint_map[0, 0] = 1.0
    joint_map[1, 1:size] = 1.0
    joint_map[2, size] = 1.0
    joint_map[3, size + 1:] = 1.0

    gauge_row = np.zeros(2 * size)
    gauge_row[1:size] = gauge_gain(length, x_g) * curvatures(np.array([x_g]))[:, 0]

    disturbance_map = np.zeros((2 * size, 4))
    disturbance_map[0, 0] = 1.0
    disturbance_map[size, 2] = 1.0

    x, weights = _quadrature(length)
    projection = (shapes(x) * (beam.rho * weights)) @ static_tip_load_shape(x, length)
    coefficients = np.linalg.solve(integrals.m, projection)
    coefficients = coefficients / coefficients.sum()
    # Round the shape to multiples of 2^-40 (1e-12, far below the truncation) with the first mode
    # taking up the rest: every partial sum of the tip is then exact, in any order a matrix product
    # adds it, so joint_map @ lift is the identity exactly, not to an ulp.
    coefficients = np.round(coefficients * _TIP_GRID) / _TIP_GRID
    coefficients[0] = 1.0 - coefficients[1:].sum()
    lift = np.zeros((2 * size, 4))
    lift[0, 0] = 1.0
    lift[1:size, 1] = coefficients
    lift[size, 2] = 1.0
    lift[size + 1:, 3] = coefficients
    return LinkModel('beam', amat, bvec, disturbance_map, joint_map, gauge_row, lift)


def natural_frequencies(params: FlexibleLinkParameters, n_modes: int, hub: str = 'free') -> np.ndarray:
    r"""The assumed-modes model's undamped natural frequencies (rad/s), ascending, N of them.

    Undamped: friction, back-emf and modal damping left out.

    * ``hub='locked'``: the hub held, :math:`k v = \omega^2 m v`: the beam's clamped-free frequencies.
    * ``hub='free'``: the hub a free inertia :math:`J_{eq}`; its equation
      :math:`(J_{eq}+J_l)\ddot\theta = -h^T\ddot q` condenses out, leaving
      :math:`k v = \omega^2 (m - h h^T/(J_{eq}+J_l)) v`: the coupled modes without the rigid
      zero-frequency one. Rayleigh-Ritz: each is at or above the exact
      :func:`exact_hub_beam_frequencies` value and falls towards it as N grows.

    Raises
    ------
    FlmParameterError
        If ``n_modes`` is not in 1..8 or ``hub`` is not 'free' or 'locked'.
    """
    if hub not in ('free', 'locked'):
        raise FlmParameterError(f"hub = {hub!r} must be 'free' or 'locked'")
    integrals = beam_shape_integrals(params, n_modes)
    mass = integrals.m
    if hub == 'free':
        mass = mass - np.outer(integrals.h, integrals.h) / (params.j_eq + params.j_link)
    from scipy.linalg import eigh  # with brentq's reason (_brentq): only a beam needs it

    return np.sqrt(eigh(integrals.k, mass, eigvals_only=True))


def hub_beam_boundary_matrix(lam: float, inertia_ratio: float) -> np.ndarray:
    r"""The 4 x 4 boundary-condition matrix of a beam clamped to a free hub, tip free.

    With :math:`Y(x) = A\cosh\beta x + B\sinh\beta x + C\cos\beta x + D\sin\beta x` the absolute
    deflection's shape, :math:`\lambda = \beta L` and :math:`r = \mu\lambda^3`,
    :math:`\mu = J_{eq}/(\rho L^3) = J_{eq}/(3J_l)` (``inertia_ratio``), the rows are
    :math:`Y(0) = 0`, the hub's :math:`-J_{eq}\omega^2 Y'(0) = EI\,Y''(0)` (divided by
    :math:`EI\beta^2`), :math:`Y''(L) = 0`, :math:`Y'''(L) = 0`, acting on :math:`[A, B, C, D]`.
    """
    ch, sh = math.cosh(lam), math.sinh(lam)
    c, s = math.cos(lam), math.sin(lam)
    r = inertia_ratio * lam ** 3
    return np.array([
        [1.0, 0.0, 1.0, 0.0],
        [1.0, r, -1.0, r],
        [ch, sh, -c, -s],
        [sh, ch, s, -c],
    ])


def hub_beam_frequency_function(lam, inertia_ratio: float):
    r"""The hub-beam frequency equation, :math:`\det/(2\cosh\lambda)` of :func:`hub_beam_boundary_matrix`.

    .. math::

        f(\lambda) = \sin\lambda - \cos\lambda\tanh\lambda
                     + \mu\lambda^3\left(\cos\lambda + \frac{1}{\cosh\lambda}\right) = 0

    Bounded by :math:`1 + 2\mu\lambda^3` and continuous, so it changes sign at each simple root.
    :math:`\mu\to\infty` gives the clamped-free :math:`1 + \cos\lambda\cosh\lambda = 0`,
    :math:`\mu = 0` the pinned-free :math:`\tan\lambda = \tanh\lambda`.
    """
    lam = np.asarray(lam, dtype=float)
    return (np.sin(lam) - np.cos(lam) * np.tanh(lam)
            + inertia_ratio * lam ** 3 * (np.cos(lam) + 1.0 / np.cosh(lam)))


def exact_hub_beam_frequencies(params: FlexibleLinkParameters, count: int) -> np.ndarray:
    r"""The first ``count`` exact natural frequencies (rad/s) of the beam on a free hub of inertia J_eq.

    Roots :math:`\lambda_i` of :func:`hub_beam_frequency_function` (the rigid :math:`\lambda = 0`
    excluded), bracketed on a grid of step :math:`\pi/64` from :math:`\lambda = 1` (the roots are
    about :math:`\pi` apart and the first is above the clamped-free 1.875) and refined with brentq;
    :math:`\omega_i = \lambda_i^2\sqrt{EI/(\rho L^4)}`.

    Raises
    ------
    FlmParameterError
        If ``count`` is not an integer in [1, 50].
    """
    if isinstance(count, np.integer):
        count = int(count)
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 50:
        raise FlmParameterError(f'count = {count!r} must be an integer in [1, 50]')
    mu = params.j_eq / (3.0 * params.j_link)
    grid = np.arange(1.0, (count + 2) * math.pi, math.pi / 64)
    values = hub_beam_frequency_function(grid, mu)
    changes = np.flatnonzero(np.signbit(values[:-1]) != np.signbit(values[1:]))[:count]
    brentq = _brentq()
    roots = np.array([brentq(hub_beam_frequency_function, grid[i], grid[i + 1], args=(mu,),
                             xtol=1e-15, rtol=1e-15) for i in changes])
    if roots.size < count:
        raise RuntimeError(f'found {roots.size} of {count} hub-beam roots')  # pragma: no cover
    return _modal_frequencies(beam_properties(params), roots)


class ModeRow(NamedTuple):
    """One bending mode of :func:`mode_table` (frequencies in rad/s)."""

    #: Mode number, from 1.
    mode: int
    #: The beam's frequency with the hub held (clamped-free).
    hub_locked: float
    #: The assumed-modes model's frequency with the hub a free inertia J_eq (undamped).
    hub_free: float
    #: The exact hub-free frequency (:func:`exact_hub_beam_frequencies`).
    hub_free_exact: float
    #: ``hub_free / hub_free_exact - 1`` (>= 0: Rayleigh-Ritz).
    relative_error: float
    #: ``|s|`` of the full model's i-th oscillatory pole pair (motor, friction, modal damping), NaN
    #: where that many pairs do not exist (a mode damped past critical).
    damped_frequency: float
    #: ``-Re(s)/|s|`` of that pole.
    damping_ratio: float
    #: The gauge's reading per unit of ``q_i`` (each ``q_i`` moves alpha by 1).
    gauge_weight: float


def mode_table(params: FlexibleLinkParameters, n_modes: int, modal_damping: float = 0.0,
               gauge_position: float = 0.0) -> list[ModeRow]:
    """The beam's modes, one :class:`ModeRow` each: what ``flm modes`` prints.

    Raises
    ------
    FlmParameterError
        If an argument is outside its range (:func:`beam_link_model`).
    """
    model = beam_link_model(params, n_modes, modal_damping, gauge_position)
    locked = natural_frequencies(params, n_modes, hub='locked')
    free = natural_frequencies(params, n_modes, hub='free')
    exact = exact_hub_beam_frequencies(params, n_modes)
    poles = np.linalg.eigvals(model.amat)
    poles = poles[poles.imag > 0.0]
    poles = poles[np.argsort(np.abs(poles))]
    rows = []
    for i in range(n_modes):
        pole = poles[i] if i < poles.size else complex(math.nan, math.nan)
        rows.append(ModeRow(i + 1, float(locked[i]), float(free[i]), float(exact[i]),
                            float(free[i] / exact[i] - 1.0), float(abs(pole)),
                            float(-pole.real / abs(pole)), float(model.gauge_row[1 + i])))
    return rows


def static_tip_load_errors(params: FlexibleLinkParameters, n_modes: int,
                           gauge_position: float = 0.0) -> tuple[float, float]:
    r"""How well the N-mode model reads a static tip load: (tip error, gauge error), relative.

    The model's own static bend under a tip load P is the Ritz solution :math:`k q = P L (1..1)`
    (a tip load does the work :math:`P w(L) = P L \sum q_i`). Returns
    :math:`\alpha_N/\alpha - 1`, with the exact :math:`\alpha = P L^2/(3EI)`, and the gauge's reading
    over :math:`\alpha_N`, less 1: zero for the exact beam (:func:`gauge_gain`), the truncation of
    the curvature series for N modes.
    """
    model = beam_link_model(params, n_modes, gauge_position=gauge_position)
    q = np.linalg.solve(beam_shape_integrals(params, n_modes).k, np.full(n_modes, params.link_length))
    state = np.concatenate([[0.0], q, np.zeros(n_modes + 1)])
    alpha = (model.joint_map @ state)[1]
    exact = params.link_length ** 2 / (3.0 * beam_properties(params).ei)
    return float(alpha / exact - 1.0), float(model.gauge_row @ state / alpha - 1.0)
