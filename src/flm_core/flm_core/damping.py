r"""Sliding-mode laws whose surface also damps the link deflection (see docs/damping.md).

The paper's surfaces contain only the hub error, so on :math:`s = 0` the hub follows the reference
exactly and the deflection obeys :math:`\ddot\alpha = -(D - A)\alpha - \ddot\theta`: an undamped
oscillator at :math:`\sqrt{D - A}` (about 18.9 rad/s with Table 1). The composite surface

.. math::

    s = \dot e + c_1 e + c_0 \int_0^t e\,d\tau + k_p \alpha + k_v \dot\alpha

adds deflection and deflection-rate feedback. With :math:`w = D - A` and :math:`\beta = 1 - k_v`, the
motion on :math:`s = 0` has the characteristic polynomial (regulation, nominal model)

.. math::

    (s^2 + w)(s^2 + c_1 s + c_0) - s^3 (k_p + k_v s)
    = \beta s^4 + (c_1 - k_p) s^3 + (c_0 + w) s^2 + c_1 w s + c_0 w,

(drop the integral, :math:`c_0 = 0`, and divide by :math:`s` for the conventional surface), so the
four (three) coefficients place every pole of the sliding motion. :func:`design_surface` places them
at :math:`-\lambda` (twice for the integral surface, as in I-SMC) and at a link pair of natural
frequency :math:`\omega_n` and damping ratio :math:`\zeta`.

Requiring :math:`\dot s = \sigma(s)` (the switching term of :mod:`flm_core.laws`) gives the
control from the full model (the law itself, :class:`flm_core.laws.DampedSmc`, is written with the
other laws; this module designs its surface and analyses the loop), since
:math:`\ddot\theta + k_v\ddot\alpha = (A - k_v D)\alpha
- \beta B\dot\theta + \beta C u`:

.. math::

    u = \frac{1}{\beta C}\left[-(A - k_v D)\alpha + \beta B \dot\theta + \ddot y_d - c_1 \dot e
        - c_0 e - k_p \dot\alpha + \sigma(s)\right].

This module has no rclpy import.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from flm_core.errors import FlmParameterError
from flm_core.model import FlexibleLinkParameters, LinkCoefficients, coefficients, state_space
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.stepper import ZeroOrderHoldStepper

__all__ = [
    'DAMPING_SPECS',
    'DampingDesign',
    'SurfaceGains',
    'design_poles',
    'design_surface',
    'sliding_matrix',
    'closed_loop_matrix',
    'sampled_loop_matrix',
    'exact_tracking_deflection',
]

DAMPING_SPECS = SpecTable([
    ParameterSpec('damping.link_frequency', 0.0,
                  'natural frequency of the link poles on the sliding surface (rad/s); '
                  '0 = the open-loop link frequency sqrt(D - A) of the nominal model', 0.0, 1.0e3),
    ParameterSpec('damping.link_damping', 0.7,
                  'damping ratio of the link poles on the sliding surface', 0.0, 10.0,
                  open_low=True),
    ParameterSpec('damping.start_on_surface', True,
                  'dismc: set the error integral at the first sample so that s = 0 there '
                  '(no reaching phase)'),
])

class DampingDesign(NamedTuple):
    """Pole specification of the sliding motion.

    Attributes
    ----------
    lambda_ : float
        Tracking pole(s) at ``-lambda_`` (rad/s); double for the integral surface.
    link_frequency : float
        Natural frequency of the link pole pair (rad/s); 0 = ``sqrt(D - A)``.
    link_damping : float
        Damping ratio of the link pole pair.
    integral : bool
        Integral surface (I-SMC-like) or not (C-SMC-like).
    """

    lambda_: float
    link_frequency: float
    link_damping: float
    integral: bool


class SurfaceGains(NamedTuple):
    """Coefficients of ``s = e_dot + c1 e + c0 int e + k_p alpha + k_v alpha_dot``."""

    c1: float
    c0: float
    k_p: float
    k_v: float

    @property
    def beta(self) -> float:
        """``1 - k_v``: the surface's relative weight of the hub acceleration."""
        return 1.0 - self.k_v


def _link_stiffness(coeffs: LinkCoefficients) -> float:
    w = coeffs.d - coeffs.a
    if not w > 0.0:
        raise FlmParameterError(f'nominal model has D - A = {w:g} <= 0; the link is not a spring')
    return w


def design_poles(design: DampingDesign, coeffs: LinkCoefficients) -> np.ndarray:
    """The poles :func:`design_surface` places for ``design`` on the model ``coeffs``."""
    lam, zeta = design.lambda_, design.link_damping
    omega = design.link_frequency or math.sqrt(_link_stiffness(coeffs))
    pair = np.roots([1.0, 2.0 * zeta * omega, omega * omega])
    tracking = [-lam, -lam] if design.integral else [-lam]
    return np.concatenate([tracking, pair])


def design_surface(design: DampingDesign, coeffs: LinkCoefficients) -> SurfaceGains:
    r"""Surface coefficients that place the sliding poles of ``design``.

    Matching :math:`\beta s^4 + (c_1 - k_p)s^3 + (c_0 + w)s^2 + c_1 w s + c_0 w` to
    :math:`\beta(s^4 + m_3 s^3 + m_2 s^2 + m_1 s + m_0)` gives
    :math:`\beta = w/(m_2 - m_0/w)`, :math:`c_0 = \beta m_0/w`, :math:`c_1 = \beta m_1/w`,
    :math:`k_p = c_1 - \beta m_3` (conventional: one degree lower, :math:`c_0 = 0`,
    :math:`\beta = w/m_1`, :math:`c_1 = \beta m_0/w`, :math:`k_p = c_1 - \beta m_2`).

    Parameters
    ----------
    design : DampingDesign
        The pole specification.
    coeffs : LinkCoefficients
        The nominal model's A, B, C, D.

    Returns
    -------
    SurfaceGains

    Raises
    ------
    FlmParameterError
        If the poles cannot be placed with ``0 < beta``, i.e. the link frequency asked for is too
        high for the tracking bandwidth.
    """
    w = _link_stiffness(coeffs)
    monic = np.real(np.poly(design_poles(design, coeffs)))
    if design.integral:
        _, m3, m2, m1, m0 = monic
        denominator = m2 - m0 / w
        beta = w / denominator if denominator > 0.0 else -1.0
        c0, c1 = beta * m0 / w, beta * m1 / w
        k_p = c1 - beta * m3
    else:
        _, m2, m1, m0 = monic
        beta = w / m1
        c0, c1 = 0.0, beta * m0 / w
        k_p = c1 - beta * m2
    if not beta > 0.0:
        raise FlmParameterError(
            f"parameter 'damping.link_frequency' = {design.link_frequency!r} cannot be placed with "
            f"lambda = {design.lambda_!r}: the surface would need 1 - k_v <= 0; lower it")
    return SurfaceGains(float(c1), float(c0), float(k_p), float(1.0 - beta))


def sliding_matrix(controller) -> np.ndarray:
    r"""State matrix of the motion on :math:`s = 0` (nominal model, regulation).

    Built from the state equations, not from the characteristic polynomial, so its eigenvalues
    check :func:`design_surface`. States ``[int e, e, alpha, alpha_dot]`` (integral surface) or
    ``[e, alpha, alpha_dot]``: on the surface :math:`\dot e = -c_1 e - c_0 E - k_p\alpha - k_v
    \dot\alpha` and :math:`\beta\ddot\alpha = -w\alpha + c_1\dot e + c_0 e + k_p\dot\alpha`.
    """
    a, _, _, d = controller.coefficients
    g = controller.surface
    w = d - a
    # rows over [E, e, alpha, alpha_dot]
    e_dot = np.array([-g.c0, -g.c1, -g.k_p, -g.k_v])
    alpha_ddot = (np.array([0.0, g.c0, -w, g.k_p]) + g.c1 * e_dot) / g.beta
    matrix = np.array([
        [0.0, 1.0, 0.0, 0.0],
        e_dot,
        [0.0, 0.0, 0.0, 1.0],
        alpha_ddot,
    ])
    return matrix if controller.integral else matrix[1:, 1:]


def closed_loop_matrix(controller, plant: FlexibleLinkParameters | None = None,
                       ) -> np.ndarray:
    """Continuous closed-loop state matrix with the boundary-layer law, regulation about 0.

    States ``[theta, alpha, theta_dot, alpha_dot, int e]`` (without ``int e`` for the conventional
    surface, where it does not feed back). On the nominal plant its eigenvalues
    are the sliding poles plus ``-switching_gain / boundary_layer``; pass ``plant`` to linearize on
    a perturbed plant (the controller keeps its nominal design).
    """
    amat, bvec = state_space(plant or controller.nominal)
    gain = controller.linear_feedback()
    closed = np.zeros((5, 5))
    closed[:4, :4] = amat
    closed[:4, :] += np.outer(bvec, gain)
    closed[4, 0] = 1.0
    return closed if controller.integral else closed[:4, :4]


def sampled_loop_matrix(controller, dt: float, plant: FlexibleLinkParameters | None = None,
                        observer=None) -> np.ndarray:
    r"""One-sample map of the sampled closed loop with the boundary-layer law (regulation about 0).

    The loop is the one :func:`flm_core.simulation.simulate` runs: the plant held over each
    sample (exact ZOH), the law fed by the true state or by a linear observer in current-estimator
    form (``observer.phi``, ``gamma``, ``h``, ``gain``: :class:`~flm_core.observers.KalmanObserver`),
    the I-SMC integral trapezoidal on the error the law sees. The loop is stable when the spectral
    radius is below 1.

    Parameters
    ----------
    controller : DampedSmc
        With ``switching='boundary_layer'``.
    dt : float
        Sample time (s).
    plant : FlexibleLinkParameters, optional
        Simulated plant; default the controller's nominal model.
    observer : KalmanObserver, optional
        ``None``: the law sees the true state.

    Returns
    -------
    ndarray
        Square matrix over ``[x_k, z_k^-, E_{k-1}, e_{k-1}]`` (observer prediction only with an
        observer; the integral states only for the integral surface).
    """
    stepper = ZeroOrderHoldStepper(plant or controller.nominal, dt)
    gain = controller.linear_feedback()
    n_obs = 0 if observer is None else observer.phi.shape[0]
    n_int = 2 if controller.integral else 0
    size = 4 + n_obs + n_int
    # Rows that express, in the loop state, the estimate the law sees and the integral E_k.
    seen = np.zeros((4, size))
    if observer is None:
        seen[:, :4] = np.eye(4)
    else:
        corrected = np.zeros((n_obs, size))
        corrected[:, 4:4 + n_obs] = np.eye(n_obs) - observer.gain @ observer.h
        corrected[:, :4] = observer.gain @ observer.h[:, :4]
        seen = corrected[:4]
    integral = np.zeros(size)
    if n_int:
        i_e, i_prev = 4 + n_obs, 5 + n_obs
        integral[i_e] = 1.0
        integral[i_prev] += 0.5 * dt
        integral += 0.5 * dt * seen[0]
    voltage = gain[:4] @ seen + gain[4] * integral
    out = np.zeros((size, size))
    out[:4] = stepper.phi @ np.eye(4, size) + np.outer(stepper.gamma, voltage)
    if observer is not None:
        out[4:4 + n_obs] = observer.phi @ corrected + np.outer(observer.gamma, voltage)
    if n_int:
        out[4 + n_obs] = integral
        out[5 + n_obs] = seen[0]
    return out


def exact_tracking_deflection(plant: FlexibleLinkParameters, reference, disturbance, times) -> np.ndarray:
    r"""Periodic deflection of ``plant`` while the hub follows the paper's reference exactly.

    With :math:`\theta = y_d` and the disturbances :math:`d_i` on the state derivatives (eq 27),
    the plant's equations give, with :math:`w = D - A` of the plant,

    .. math::

        \ddot\alpha + w\alpha = d_3 + d_4 + \dot d_1 + \dot d_2 - \ddot y_d,

    whose bounded periodic solution is the sum over the sinusoids of :math:`f_j/(w - \omega_j^2)`
    (plus the biases over :math:`w`). The tip must accelerate with the hub, so no controller that
    tracks the hub angle can keep the deflection below this: it is the floor of
    "RMS deflection" for a controller that tracks and removes every oscillation.

    Parameters
    ----------
    plant : FlexibleLinkParameters
        The simulated plant (not the nominal model).
    reference : PaperReference
        The eq 28 reference (``sin_amplitude``, ``cos_amplitude``, ``frequency``).
    disturbance : SinusoidalDisturbance or None
        The plant's disturbance.
    times : array_like
        Times (s).

    Returns
    -------
    ndarray
        Deflection (rad) at ``times``.

    Raises
    ------
    ValueError
        If a forcing frequency equals the link frequency (no bounded solution).
    """
    a, _, _, d = coefficients(plant)
    w = d - a
    t = np.asarray(times, dtype=float)

    def response(omega: float) -> float:
        if math.isclose(omega * omega, w, rel_tol=1e-9):
            raise ValueError(f'forcing at {omega:g} rad/s resonates with the link (sqrt(D - A))')
        return 1.0 / (w - omega * omega)

    omega = reference.frequency
    y_d = reference.sin_amplitude * np.sin(omega * t) + reference.cos_amplitude * np.cos(omega * t)
    alpha = omega * omega * y_d * response(omega)
    if disturbance is not None:
        for i, (amp, freq, phase, bias) in enumerate(zip(disturbance.amplitude, disturbance.frequency,
                                                         disturbance.phase, disturbance.bias)):
            angle = freq * t + phase
            if i >= 2:
                alpha = alpha + bias / w + amp * np.sin(angle) * response(freq)
            else:
                alpha = alpha + amp * freq * np.cos(angle) * response(freq)
    return alpha
