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
control from the full model, since :math:`\ddot\theta + k_v\ddot\alpha = (A - k_v D)\alpha
- \beta B\dot\theta + \beta C u`:

.. math::

    u = \frac{1}{\beta C}\left[-(A - k_v D)\alpha + \beta B \dot\theta + \ddot y_d - c_1 \dot e
        - c_0 e - k_p \dot\alpha + \sigma(s)\right].

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from flm_core.errors import FlmParameterError
from flm_core.laws import (
    CONTROLLER_SPECS,
    ControlOutput,
    SlidingModeController,
    SmcGains,
)
from flm_core.model import FlexibleLinkParameters, LinkCoefficients, coefficients, state_space
from flm_core.parameters import ParameterSpec, SpecTable

__all__ = [
    'DAMPING_SPECS',
    'DAMPED_KINDS',
    'DampingDesign',
    'SurfaceGains',
    'design_poles',
    'design_surface',
    'DampedSmc',
    'DampedConventionalSmc',
    'DampedIntegralSmc',
    'make_damped_controller',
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

#: Controller kinds added by this module (``make_controller`` accepts them).
DAMPED_KINDS = ('dcsmc', 'dismc')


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


class DampedSmc(SlidingModeController):
    """Sliding-mode law on the composite surface (module docstring), conventional or integral.

    Parameters
    ----------
    gains : SmcGains
        Gains and options shared with C-SMC/I-SMC; ``lambda`` is the tracking pole, ``law`` must
        be ``'model'`` (the printed law has no counterpart here).
    nominal : FlexibleLinkParameters
        The design model.
    reference : callable
        ``t -> (y_d, y_d_dot, y_d_ddot)``.
    link_frequency, link_damping : float
        Link pole pair on the surface (see :data:`DAMPING_SPECS`).
    start_on_surface : bool
        Integral surface only: at the first sample after construction or :meth:`reset`, set the
        error integral so that ``s = 0`` (integral sliding mode without a reaching phase).
    """

    name = 'damped'
    integral = False

    def __init__(self, gains: SmcGains, nominal: FlexibleLinkParameters, reference,
                 link_frequency: float = 0.0, link_damping: float = 0.7,
                 start_on_surface: bool = True) -> None:
        self.link_frequency = DAMPING_SPECS['damping.link_frequency'].validate(link_frequency)
        self.link_damping = DAMPING_SPECS['damping.link_damping'].validate(link_damping)
        self.start_on_surface = DAMPING_SPECS['damping.start_on_surface'].validate(start_on_surface)
        self.surface = self._design(gains, coefficients(nominal), self.link_frequency,
                                    self.link_damping)
        super().__init__(gains, nominal, reference)

    @property
    def design(self) -> DampingDesign:
        """The pole specification in use."""
        return DampingDesign(self.gains.lambda_, self.link_frequency, self.link_damping,
                             self.integral)

    def _design(self, gains: SmcGains, coeffs: LinkCoefficients, link_frequency: float,
                link_damping: float) -> SurfaceGains:
        if gains.law != 'model':
            raise FlmParameterError(
                f"parameter 'law' = {gains.law!r} must be 'model' for the {self.name} controller")
        return design_surface(DampingDesign(gains.lambda_, link_frequency, link_damping,
                                            self.integral), coeffs)

    def retune(self, gains: SmcGains | None = None, nominal: FlexibleLinkParameters | None = None,
               reference=None, link_frequency: float | None = None,
               link_damping: float | None = None, start_on_surface: bool | None = None) -> None:
        """Replace gains, model, reference or damping design from the next sample on.

        The surface is redesigned; the integral state is kept. Nothing changes if the new
        design is invalid.

        Raises
        ------
        FlmParameterError
            If ``law`` is not ``'model'``, a damping value is out of range or the surface cannot
            be designed.
        """
        frequency = self.link_frequency if link_frequency is None else \
            DAMPING_SPECS['damping.link_frequency'].validate(link_frequency)
        damping = self.link_damping if link_damping is None else \
            DAMPING_SPECS['damping.link_damping'].validate(link_damping)
        start = self.start_on_surface if start_on_surface is None else \
            DAMPING_SPECS['damping.start_on_surface'].validate(start_on_surface)
        surface = self._design(gains or self.gains,
                               coefficients(nominal) if nominal is not None else self.coefficients,
                               frequency, damping)
        super().retune(gains, nominal, reference)
        self.link_frequency, self.link_damping, self.start_on_surface = frequency, damping, start
        self.surface = surface

    def _advance_integral(self, t: float, error: float) -> None:
        # Clamping anti-windup as in IntegralSmc holds here too: u falls as the integral rises (c0 > 0).
        if self.integral:
            self._integrate_error(t, error)

    def sliding_value(self, error: float, error_rate: float, alpha: float, alpha_dot: float) -> float:
        """The sliding variable for the given errors and the current integral."""
        g = self.surface
        return (error_rate + g.c1 * error + g.c0 * self._integral + g.k_p * alpha
                + g.k_v * alpha_dot)

    def update(self, t: float, state) -> ControlOutput:
        """Compute the voltage for the (measured or estimated) state at time ``t``.

        Parameters
        ----------
        t : float
            Time of the state (s).
        state : sequence of float, length 4
            ``[theta, alpha, theta_dot, alpha_dot]``; all four are used.

        Raises
        ------
        ValueError
            If the state has a NaN or infinite entry.
        """
        t = float(t)
        theta, alpha, theta_dot, alpha_dot = (float(v) for v in state)
        if not all(math.isfinite(v) for v in (theta, alpha, theta_dot, alpha_dot)):
            raise ValueError(f'state {list(state)!r} has a non-finite entry')
        dt, (y_d, dy_d, ddy_d), error, error_rate = self._tracking(t, theta, theta_dot)
        g = self.surface
        if self._last_time is None and self.integral and self.start_on_surface:
            self._integral = 0.0
            self._integral = -self.sliding_value(error, error_rate, alpha, alpha_dot) / g.c0
        self._advance_integral(t, error)
        s = self.sliding_value(error, error_rate, alpha, alpha_dot)
        a, b, c, d = self.coefficients
        scale = g.beta * c
        u_eq = (-(a - g.k_v * d) * alpha + g.beta * b * theta_dot + ddy_d - g.c1 * error_rate
                - g.c0 * error - g.k_p * alpha_dot) / scale
        u_sw = self._switching(s, dt) / scale
        return self._output(t, u_eq, u_sw, s, error, error_rate, (y_d, dy_d, ddy_d))

    def linear_feedback(self) -> np.ndarray:
        r"""Gain row ``F`` of the law inside the boundary layer, for regulation (:math:`y_d = 0`).

        With ``switching='boundary_layer'`` and :math:`|s| < \phi` the law is linear,
        :math:`u = F [\theta, \alpha, \dot\theta, \dot\alpha, \int e]^T`.

        Raises
        ------
        ValueError
            If ``switching`` is not ``'boundary_layer'`` (the others have no linearization at 0).
        """
        if self.gains.switching != 'boundary_layer':
            raise ValueError(f"linear_feedback needs switching 'boundary_layer', "
                             f'not {self.gains.switching!r}')
        a, b, c, d = self.coefficients
        g = self.surface
        k = self.gains.switching_gain / self.gains.boundary_layer
        surface_row = np.array([g.c1, g.k_p, 1.0, g.k_v, g.c0])
        equivalent_row = np.array([-g.c0, -(a - g.k_v * d), g.beta * b - g.c1, -g.k_p, 0.0])
        return (equivalent_row - k * surface_row) / (g.beta * c)


class DampedConventionalSmc(DampedSmc):
    """``dcsmc``: C-SMC-like composite surface, poles at ``-lambda`` and the link pair."""

    name = 'dcsmc'
    integral = False


class DampedIntegralSmc(DampedSmc):
    """``dismc``: I-SMC-like composite surface, poles twice at ``-lambda`` and the link pair."""

    name = 'dismc'
    integral = True


_DAMPED = {'dcsmc': DampedConventionalSmc, 'dismc': DampedIntegralSmc}


def make_damped_controller(kind: str, values: Mapping[str, object] | None = None, reference=None):
    """Build ``'dcsmc'`` or ``'dismc'`` from parameter values (gains, damping, model, reference).

    Raises
    ------
    FlmParameterError
        For an unknown controller, parameter name or an invalid value.
    """
    from flm_core.references import REFERENCE_SPECS, make_reference

    if kind not in _DAMPED:
        raise FlmParameterError(f"controller {kind!r} is not one of {', '.join(_DAMPED)}")
    values = dict(values or {})
    table = CONTROLLER_SPECS + DAMPING_SPECS + REFERENCE_SPECS
    resolved = table.resolve({k: v for k, v in values.items() if k in table})
    gains = SmcGains.from_mapping(resolved)
    nominal = FlexibleLinkParameters.from_mapping(resolved)
    return _DAMPED[kind](gains, nominal, reference or make_reference(resolved),
                         resolved['damping.link_frequency'], resolved['damping.link_damping'],
                         resolved['damping.start_on_surface'])


def sliding_matrix(controller: DampedSmc) -> np.ndarray:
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


def closed_loop_matrix(controller: DampedSmc, plant: FlexibleLinkParameters | None = None,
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


def sampled_loop_matrix(controller: DampedSmc, dt: float, plant: FlexibleLinkParameters | None = None,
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
    from flm_core.stepper import ZeroOrderHoldStepper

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
