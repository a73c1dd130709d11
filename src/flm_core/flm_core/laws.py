r"""Sampled-data sliding-mode laws for the hub angle: C-SMC (eq 23) and I-SMC (eq 26).

With the tracking error :math:`e = \theta - y_d` and the model
:math:`\ddot\theta = A\alpha - B\dot\theta + C u` (eq 14), the sliding variables are

.. math::

    s_1 = \dot e + \lambda e, \qquad s_2 = \dot e + 2\lambda e + \lambda^2 \int_0^t e\,d\tau.

Requiring :math:`\dot s = -K|s|^{p}\operatorname{sgn}(s)` (``p`` is the paper's α, here called
``exponent`` so it cannot be confused with the deflection) gives, from the model,

.. math::

    u_1 = \frac{1}{C}\left[-A x_2 + B x_3 + \ddot y_d - \lambda(x_3 - \dot y_d)
          - K|s_1|^p \operatorname{sgn} s_1\right]

    u_2 = \frac{1}{C}\left[-A x_2 + B x_3 + \ddot y_d - 2\lambda(x_3 - \dot y_d) - \lambda^2 e
          - K|s_2|^p \operatorname{sgn} s_2\right].

The paper prints :math:`-B x_3` (its eqs 22 and 25 carry :math:`+B x_3` where eq 14 has
:math:`-B x_3`). ``law='model'`` (default) is the law derived here; ``law='paper'`` is the printed one,
which leaves :math:`-2B x_3` uncancelled in :math:`\dot s`. See docs/derivation.md.

Switching terms (``switching``): ``power`` is the paper's :math:`K|s|^p\operatorname{sgn}(s)`;
``boundary_layer`` replaces it by :math:`K\,\mathrm{sat}(s/\phi)`; ``super_twisting`` by
:math:`K|s|^{1/2}\operatorname{sgn}(s) - v,\ \dot v = -K_2\operatorname{sgn}(s)`.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from flm_core.model import PHYSICAL_SPECS, FlexibleLinkParameters, coefficients
from flm_core.parameters import ParameterSpec, SpecTable

__all__ = [
    'CONTROLLER_SPECS',
    'SmcGains',
    'ControlOutput',
    'SlidingModeController',
    'ConventionalSmc',
    'IntegralSmc',
    'make_controller',
]

GAIN_SPECS = SpecTable([
    ParameterSpec('switching_gain', 5.0, 'K: gain of the switching term (1/s^2 units of s)', 0.0, 1.0e4),
    ParameterSpec('lambda', 2.0, 'lambda: sliding-surface bandwidth (rad/s)', 0.0, 1.0e3, open_low=True),
    ParameterSpec('exponent', 0.5, "the paper's alpha in |s|^alpha sgn(s); 0 < exponent < 1",
                  0.0, 1.0, open_low=True, open_high=True),
    ParameterSpec('law', 'model', 'equivalent control: model (derived) or paper (as printed)',
                  choices=('model', 'paper')),
    ParameterSpec('switching', 'power',
                  'switching term: power (paper), boundary_layer or super_twisting',
                  choices=('power', 'boundary_layer', 'super_twisting')),
    ParameterSpec('boundary_layer', 0.05, 'boundary_layer: width phi of sat(s/phi)', 1e-6, 1.0e3),
    ParameterSpec('super_twisting_gain', 10.0, 'super_twisting: integral gain K2', 0.0, 1.0e5),
    ParameterSpec('voltage_limit', 1000.0,
                  'controller output clamp and I-SMC anti-windup threshold (V)', 0.1, 1000.0),
    ParameterSpec('anti_windup', True, 'I-SMC: stop integrating while the output saturates'),
])

CONTROLLER_SPECS = GAIN_SPECS + PHYSICAL_SPECS


@dataclass(frozen=True)
class SmcGains:
    """Validated gains and options of a sliding-mode law (see :data:`GAIN_SPECS`)."""

    switching_gain: float = 5.0
    lambda_: float = 2.0
    exponent: float = 0.5
    law: str = 'model'
    switching: str = 'power'
    boundary_layer: float = 0.05
    super_twisting_gain: float = 10.0
    voltage_limit: float = 1000.0
    anti_windup: bool = True

    def __post_init__(self) -> None:
        for name, key in self._names():
            object.__setattr__(self, name, GAIN_SPECS[key].validate(getattr(self, name)))

    @staticmethod
    def _names():
        return [('switching_gain', 'switching_gain'), ('lambda_', 'lambda'),
                ('exponent', 'exponent'), ('law', 'law'), ('switching', 'switching'),
                ('boundary_layer', 'boundary_layer'),
                ('super_twisting_gain', 'super_twisting_gain'),
                ('voltage_limit', 'voltage_limit'), ('anti_windup', 'anti_windup')]

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> SmcGains:
        """Build from parameter names (``'lambda'``, not ``'lambda_'``); others are ignored."""
        return cls(**{name: values[key] for name, key in cls._names() if key in values})


@dataclass(frozen=True)
class ControlOutput:
    """One sample of a sliding-mode law.

    Attributes
    ----------
    voltage : float
        Commanded voltage after the controller's own clamp (V).
    equivalent : float
        Equivalent-control part (V).
    switching : float
        Switching part (V); ``equivalent + switching`` is the unclamped command.
    sliding : float
        Sliding variable ``s``.
    error, error_rate, error_integral : float
        ``e`` (rad), ``e_dot`` (rad/s) and ``int e dt`` (rad s; 0 for C-SMC).
    reference : tuple of float
        ``(y_d, y_d_dot, y_d_ddot)`` used.
    """

    voltage: float
    equivalent: float
    switching: float
    sliding: float
    error: float
    error_rate: float
    error_integral: float
    reference: tuple


class SlidingModeController:
    """Common machinery of the sampled-data sliding-mode laws.

    Parameters
    ----------
    gains : SmcGains
        Gains and options.
    nominal : FlexibleLinkParameters
        The model the law is designed on (not necessarily the simulated plant's).
    reference : callable
        ``t -> (y_d, y_d_dot, y_d_ddot)``.
    """

    name = 'smc'

    def __init__(self, gains: SmcGains, nominal: FlexibleLinkParameters, reference) -> None:
        self.gains = gains
        self.nominal = nominal
        self.reference = reference
        self.coefficients = coefficients(nominal)
        self.reset()

    def reset(self) -> None:
        """Clear the integral and switching states (on a plant reset or a service call)."""
        self._integral = 0.0
        self._last_error = None
        self._last_time = None
        self._twist = 0.0
        self._last_saturation = 0

    def retune(self, gains: SmcGains | None = None, nominal: FlexibleLinkParameters | None = None,
               reference=None) -> None:
        """Replace gains, nominal model or reference from the next sample on; keep the state."""
        if gains is not None:
            self.gains = gains
        if nominal is not None:
            self.nominal = nominal
            self.coefficients = coefficients(nominal)
        if reference is not None:
            self.reference = reference

    def _surface(self, error: float, error_rate: float) -> float:
        raise NotImplementedError

    def _feedback(self, error: float, error_rate: float) -> float:
        """Error terms of the equivalent control, already with their sign (rad/s^2)."""
        raise NotImplementedError

    def _advance_integral(self, t: float, error: float) -> None:
        """Trapezoidal integral of e; I-SMC only."""

    def _integrate_error(self, t: float, error: float) -> None:
        """One trapezoidal step of ``int e`` over the actual sample spacing, with anti-windup.

        While the previous output was clamped, a step that would push further into saturation is
        skipped (clamping anti-windup): ``u`` falls as the integral rises, so with the output high a
        negative error is not integrated, and with it low a positive one.
        """
        if self._last_time is None or t <= self._last_time:
            return
        saturation = self._last_saturation
        if self.gains.anti_windup and saturation and (saturation > 0) == (error < 0):
            return
        self._integral += 0.5 * (t - self._last_time) * (error + self._last_error)

    def _switching(self, s: float, dt: float) -> float:
        g = self.gains
        if g.switching == 'power':
            return -g.switching_gain * abs(s) ** g.exponent * math.copysign(1.0, s) if s else 0.0
        if g.switching == 'boundary_layer':
            return -g.switching_gain * max(-1.0, min(1.0, s / g.boundary_layer))
        sign = math.copysign(1.0, s) if s else 0.0
        if dt > 0.0:
            self._twist -= g.super_twisting_gain * sign * dt
        return -g.switching_gain * math.sqrt(abs(s)) * sign + self._twist

    def update(self, t: float, state) -> ControlOutput:
        """Compute the voltage for the (measured or estimated) state at time ``t``.

        Parameters
        ----------
        t : float
            Time of the state (s).
        state : sequence of float, length 4
            ``[theta, alpha, theta_dot, alpha_dot]``.

        Raises
        ------
        ValueError
            If the state has a NaN or infinite entry.
        """
        t = float(t)
        theta, alpha, theta_dot, _ = (float(v) for v in state)
        if not (math.isfinite(theta) and math.isfinite(alpha) and math.isfinite(theta_dot)):
            raise ValueError(f'state {list(state)!r} has a non-finite entry')
        dt, (y_d, dy_d, ddy_d), error, error_rate = self._tracking(t, theta, theta_dot)
        self._advance_integral(t, error)
        s = self._surface(error, error_rate)
        a, b, c, _ = self.coefficients
        damping = b * theta_dot if self.gains.law == 'model' else -b * theta_dot
        u_eq = (-a * alpha + damping + ddy_d + self._feedback(error, error_rate)) / c
        u_sw = self._switching(s, dt) / c
        return self._output(t, u_eq, u_sw, s, error, error_rate, (y_d, dy_d, ddy_d))

    def _tracking(self, t: float, theta: float, theta_dot: float) -> tuple:
        """``(dt, (y_d, y_d_dot, y_d_ddot), e, e_dot)`` at ``t``; ``dt`` is 0 at the first sample."""
        dt = 0.0 if self._last_time is None else t - self._last_time
        reference = self.reference(t)
        return dt, reference, theta - reference[0], theta_dot - reference[1]

    def _output(self, t: float, u_eq: float, u_sw: float, s: float, error: float, error_rate: float,
                reference: tuple) -> ControlOutput:
        """Clamp ``u_eq + u_sw`` to the voltage limit, remember this sample, and return it all."""
        raw = u_eq + u_sw
        limit = self.gains.voltage_limit
        voltage = min(limit, max(-limit, raw))
        self._last_saturation = (raw > limit) - (raw < -limit)
        self._last_time = t
        self._last_error = error
        return ControlOutput(voltage, u_eq, u_sw, s, error, error_rate, self._integral, reference)


class ConventionalSmc(SlidingModeController):
    """C-SMC, eq 23: ``s = e_dot + lambda e``."""

    name = 'csmc'

    def _surface(self, error: float, error_rate: float) -> float:
        return error_rate + self.gains.lambda_ * error

    def _feedback(self, error: float, error_rate: float) -> float:
        return -self.gains.lambda_ * error_rate


class IntegralSmc(SlidingModeController):
    """I-SMC, eq 26: ``s = e_dot + 2 lambda e + lambda^2 int e``, with anti-windup.

    The integral is trapezoidal over the actual sample spacing, with clamping anti-windup
    (:meth:`SlidingModeController._integrate_error`).
    """

    name = 'ismc'

    def _advance_integral(self, t: float, error: float) -> None:
        self._integrate_error(t, error)

    def _surface(self, error: float, error_rate: float) -> float:
        lam = self.gains.lambda_
        return error_rate + 2.0 * lam * error + lam * lam * self._integral

    def _feedback(self, error: float, error_rate: float) -> float:
        lam = self.gains.lambda_
        return -2.0 * lam * error_rate - lam * lam * error


_CONTROLLERS = {'csmc': ConventionalSmc, 'ismc': IntegralSmc}
#: Link-damping laws of flm_core.damping (imported lazily: that module imports this one).
_DAMPED_KINDS = ('dcsmc', 'dismc')


def make_controller(kind: str, values: Mapping[str, object] | None = None, reference=None):
    """Build ``'csmc'`` or ``'ismc'`` (or ``'dcsmc'``/``'dismc'``, see :mod:`flm_core.damping`).

    Raises
    ------
    FlmParameterError
        For an unknown controller, parameter name or an invalid value.
    """
    from flm_core.errors import FlmParameterError
    from flm_core.references import REFERENCE_SPECS, make_reference

    if kind in _DAMPED_KINDS:
        from flm_core.damping import make_damped_controller
        return make_damped_controller(kind, values, reference)
    if kind not in _CONTROLLERS:
        raise FlmParameterError(
            f"controller {kind!r} is not one of {', '.join((*_CONTROLLERS, *_DAMPED_KINDS))}")
    values = dict(values or {})
    table = CONTROLLER_SPECS + REFERENCE_SPECS
    resolved = table.resolve({k: v for k, v in values.items() if k in table})
    gains = SmcGains.from_mapping(resolved)
    nominal = FlexibleLinkParameters.from_mapping(resolved)
    return _CONTROLLERS[kind](gains, nominal, reference or make_reference(resolved))
