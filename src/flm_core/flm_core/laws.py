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

The link-damping laws ``dcsmc`` and ``dismc`` (:class:`DampedSmc`) are here too: their composite
surface :math:`s = \dot e + c_1 e + c_0\int e + k_p\alpha + k_v\dot\alpha` and its equivalent
control are derived in :mod:`flm_core.damping`, which designs :math:`c_1, c_0, k_p, k_v`.

Written once
------------
Every part of a law exists once in this module: each surface and equivalent-control feedback (the
``_surface``/``_feedback``/``_equivalent`` methods of the four law classes), each switching term
(:data:`SWITCHING_TERMS`: adding one is a function and a dictionary entry here), the trapezoidal
integral with clamping anti-windup (:func:`integrate_error`) and the output clamp
(:func:`clamp_output`). :meth:`SlidingModeController.step` composes them. They are written over
values that are Python floats (``runs=None``: the nodes through :meth:`~SlidingModeController.update`,
``flm sim`` through :meth:`~SlidingModeController.step`) or numpy arrays over runs (``runs=R``:
``flm sweep``), with the arithmetic backend of :mod:`flm_core.backend`; the same expression in the
same order gives run ``i`` of a batch the bits of the single run (see there why that matters).
Gains may be per run (:func:`per_run_gains`): arrays broadcast against the state.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from flm_core.backend import ARRAY, SCALAR
from flm_core.damping import DAMPING_SPECS, DampingDesign, SurfaceGains, design_surface
from flm_core.errors import FlmParameterError
from flm_core.model import PHYSICAL_SPECS, FlexibleLinkParameters, LinkCoefficients, coefficients
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.references import REFERENCE_SPECS, make_reference

__all__ = [
    'GAIN_SPECS',
    'CONTROLLER_SPECS',
    'CONTROLLER_KINDS',
    'CONTROLLER_LABELS',
    'LAWS',
    'DAMPED_KINDS',
    'LawEntry',
    'SWITCHING_TERMS',
    'PER_RUN_GAINS',
    'SmcGains',
    'ControlOutput',
    'power_term',
    'boundary_layer_term',
    'super_twisting_term',
    'integrate_error',
    'clamp_output',
    'SlidingModeController',
    'ConventionalSmc',
    'IntegralSmc',
    'DampedSmc',
    'DampedConventionalSmc',
    'DampedIntegralSmc',
    'per_run_gains',
    'law_specs',
    'make_controller',
    'retune_from_values',
]


# ------------------------------------------------------------------------------ switching terms
# sigma(s) of ds/dt = sigma(s), in rad/s^2 (the law divides by the input gain). Each takes the
# backend xp, the gains g, the sliding variable s, the time since the last sample dt (0 at the
# first) and the super-twisting integral v, and returns (sigma, v).
def power_term(xp, g, s, dt: float, twist):
    r"""The paper's :math:`-K|s|^p\operatorname{sgn}(s)`."""
    return -g.switching_gain * xp.power(xp.abs(s), g.exponent) * xp.sign(s), twist


def boundary_layer_term(xp, g, s, dt: float, twist):
    r""":math:`-K\,\mathrm{sat}(s/\phi)`: linear inside the layer :math:`|s| < \phi`."""
    return -g.switching_gain * xp.clip(s / g.boundary_layer, -1.0, 1.0), twist


def super_twisting_term(xp, g, s, dt: float, twist):
    r""":math:`-K|s|^{1/2}\operatorname{sgn}(s) + v`, :math:`\dot v = -K_2\operatorname{sgn}(s)`.

    ``v`` is integrated by one explicit Euler step over the time since the last sample.
    """
    sign = xp.sign(s)
    if dt > 0.0:
        twist = twist - g.super_twisting_gain * sign * dt
    return -g.switching_gain * xp.sqrt(xp.abs(s)) * sign + twist, twist


#: The switching terms by the name of the ``switching`` parameter.
SWITCHING_TERMS = {
    'power': power_term,
    'boundary_layer': boundary_layer_term,
    'super_twisting': super_twisting_term,
}

GAIN_SPECS = SpecTable([
    ParameterSpec('switching_gain', 5.0, 'K: gain of the switching term (1/s^2 units of s)', 0.0, 1.0e4),
    ParameterSpec('lambda', 2.0, 'lambda: sliding-surface bandwidth (rad/s)', 0.0, 1.0e3, open_low=True),
    ParameterSpec('exponent', 0.5, "the paper's alpha in |s|^alpha sgn(s); 0 < exponent < 1",
                  0.0, 1.0, open_low=True, open_high=True),
    ParameterSpec('law', 'model', 'equivalent control: model (derived) or paper (as printed)',
                  choices=('model', 'paper')),
    ParameterSpec('switching', 'power',
                  'switching term: power (paper), boundary_layer or super_twisting',
                  choices=tuple(SWITCHING_TERMS)),
    ParameterSpec('boundary_layer', 0.05, 'boundary_layer: width phi of sat(s/phi)', 1e-6, 1.0e3),
    ParameterSpec('super_twisting_gain', 10.0, 'super_twisting: integral gain K2', 0.0, 1.0e5),
    ParameterSpec('voltage_limit', 1000.0,
                  'controller output clamp and I-SMC anti-windup threshold (V)', 0.1, 1000.0),
    ParameterSpec('anti_windup', True, 'I-SMC: stop integrating while the output saturates'),
])

CONTROLLER_SPECS = GAIN_SPECS + PHYSICAL_SPECS


# --------------------------------------------------------------------- integral and output clamp
def integrate_error(xp, integral, t: float, last_time: float | None, error, last_error,
                    anti_windup: bool, high, low):
    """One trapezoidal step of ``int e`` over the actual sample spacing, with anti-windup.

    Nothing is integrated at the first sample or for a repeated stamp (``t <= last_time``).
    While the previous output was clamped (``high``/``low``), a step that would push further into
    saturation is skipped (clamping anti-windup): ``u`` falls as the integral rises, so with the
    output high a negative error is not integrated, and with it low a non-negative one.
    """
    if last_time is None or t <= last_time:
        return integral
    step = 0.5 * (t - last_time) * (error + last_error)
    if anti_windup:
        # integral + 0.0 is the integral: a skipped step
        step = xp.where(xp.where(error < 0, high, low), 0.0, step)
    return integral + step


def clamp_output(xp, raw, limit):
    """``(voltage, high, low)``: ``raw`` clamped to ``+/- limit`` and which side clamped it."""
    return xp.clip(raw, -limit, limit), raw > limit, raw < -limit


# ------------------------------------------------------------------------------------- gains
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

    def per_run(self, values: Mapping[str, np.ndarray]) -> SimpleNamespace:
        """These gains with some replaced by per-run arrays (validated by :func:`per_run_gains`).

        The result has the same attribute names; the laws broadcast the arrays against the state.
        """
        attributes = {name: getattr(self, name) for name, _ in self._names()}
        for key, array in values.items():
            if key in GAIN_SPECS:
                attributes[dict((k, n) for n, k in self._names())[key]] = array
        return SimpleNamespace(**attributes)


#: Numeric controller parameters that may differ per run of a batch (``make_controller(runs=R,
#: gains=...)``, :func:`flm_core.sweep.simulate_batch`); ``damping.*`` for dcsmc/dismc only.
PER_RUN_GAINS = ('switching_gain', 'lambda', 'exponent', 'boundary_layer', 'super_twisting_gain',
                 'voltage_limit', 'damping.link_frequency', 'damping.link_damping')


def per_run_gains(gains: Mapping[str, object] | None, runs: int,
                  kind: str | None = None) -> dict[str, np.ndarray]:
    """Validate per-run controller parameters: ``{name: ndarray shape (runs,)}``.

    Parameters
    ----------
    gains : mapping of str to array_like, shape (runs,), or None
        Values of :data:`PER_RUN_GAINS` parameters, one per run.
    runs : int
        Number of runs ``R``.
    kind : str, optional
        The controller; ``damping.*`` is refused unless it is ``'dcsmc'`` or ``'dismc'``.

    Returns
    -------
    dict of str to ndarray
        Float arrays of shape ``(runs,)``, each value checked against its spec.

    Raises
    ------
    FlmParameterError
        For a name that cannot be set per run, a wrong shape, or a value outside its range (the
        message names the run, the parameter and the allowed range).
    """
    specs = GAIN_SPECS + DAMPING_SPECS
    out = {}
    for name, values in (gains or {}).items():
        if name not in PER_RUN_GAINS:
            raise FlmParameterError(
                f"parameter {name!r} cannot be set per run; per-run gains are "
                f"{', '.join(PER_RUN_GAINS)}")
        if name.startswith('damping.') and kind is not None and kind not in DAMPED_KINDS:
            raise FlmParameterError(
                f"parameter '{name}' applies to {', '.join(DAMPED_KINDS)} only, not {kind!r}")
        array = np.asarray(values)
        if array.shape != (runs,):
            raise FlmParameterError(
                f"per-run parameter '{name}' has shape {array.shape}, expected ({runs},): one "
                'value per run')
        if array.dtype.kind not in 'iuf':
            raise FlmParameterError(f"per-run parameter '{name}' must be numbers, not {array.dtype}")
        checked = np.empty(runs)
        for i, value in enumerate(array.tolist()):
            try:
                checked[i] = specs[name].validate(float(value))
            except FlmParameterError as error:
                raise FlmParameterError(f'run {i}: {error}') from None
        out[name] = checked
    return out


# ------------------------------------------------------------------------------------ outputs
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


# --------------------------------------------------------------------------------------- laws
class SlidingModeController:
    """Common machinery of the sampled-data sliding-mode laws, for one run or a batch.

    Parameters
    ----------
    gains : SmcGains
        Gains and options (for a batch, :meth:`SmcGains.per_run` may hold per-run arrays).
    nominal : FlexibleLinkParameters
        The model the law is designed on (not necessarily the simulated plant's).
    reference : callable
        ``t -> (y_d, y_d_dot, y_d_ddot)``.
    runs : int, optional
        ``None``: one run on Python floats. ``R``: a batch, the states given to :meth:`step` and
        the law's memory are arrays of shape ``(R,)``.
    """

    name = 'smc'
    #: The surface has the error integral (I-SMC-like).
    integral = False
    #: The law uses the deflection rate (its non-finite value is refused).
    uses_alpha_dot = False

    def __init__(self, gains: SmcGains, nominal: FlexibleLinkParameters, reference,
                 runs: int | None = None) -> None:
        self.math = SCALAR if runs is None else ARRAY
        self.runs = runs
        self.gains = gains
        self.nominal = nominal
        self.reference = reference
        self.coefficients = coefficients(nominal)
        self._design()
        self.reset()

    def _design(self) -> None:
        """Derived constants of the law from gains and model: the input scale of the control."""
        self.scale = self.coefficients.c
        self._switching = SWITCHING_TERMS[self.gains.switching]

    def reset(self) -> None:
        """Clear the integral and switching states (on a plant reset or a service call)."""
        math_, runs = self.math, self.runs
        self._integral = math_.zeros(runs)
        self._twist = math_.zeros(runs)
        self._high = self._low = math_.falses(runs)
        self._last_error = None
        self._last_time = None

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
        self._design()

    # -- the parts each law defines
    def _start(self, error, error_rate, alpha, alpha_dot) -> None:
        """Hook at the first sample after construction or :meth:`reset` (before the integral)."""

    def _surface(self, error, error_rate, alpha, alpha_dot):
        raise NotImplementedError

    def _equivalent(self, error, error_rate, alpha, theta_dot, alpha_dot, ddy_d):
        """Numerator of the equivalent control (rad/s^2); :meth:`step` divides it by ``scale``."""
        raise NotImplementedError

    # -- one sample
    def step(self, t: float, theta, alpha, theta_dot, alpha_dot) -> tuple:
        """One sample of the law, unchecked: floats for one run, arrays of shape (R,) for a batch.

        Returns
        -------
        tuple
            ``(voltage, equivalent, switching, sliding, error, error_rate, reference)``, as in
            :class:`ControlOutput` (``reference`` is shared by the runs of a batch).
        """
        math_ = self.math
        g = self.gains
        last_time = self._last_time
        dt = 0.0 if last_time is None else t - last_time
        reference = self.reference(t)
        error = theta - reference[0]
        error_rate = theta_dot - reference[1]
        if last_time is None:
            self._start(error, error_rate, alpha, alpha_dot)
        if self.integral:
            self._integral = integrate_error(math_, self._integral, t, last_time, error,
                                             self._last_error, g.anti_windup, self._high, self._low)
        s = self._surface(error, error_rate, alpha, alpha_dot)
        u_eq = self._equivalent(error, error_rate, alpha, theta_dot, alpha_dot, reference[2]) / self.scale
        term, self._twist = self._switching(math_, g, s, dt, self._twist)
        u_sw = term / self.scale
        voltage, self._high, self._low = clamp_output(math_, u_eq + u_sw, g.voltage_limit)
        self._last_time = t
        self._last_error = error
        return voltage, u_eq, u_sw, s, error, error_rate, reference

    def update(self, t: float, state) -> ControlOutput:
        """Compute the voltage for the (measured or estimated) state at time ``t`` (one run).

        Parameters
        ----------
        t : float
            Time of the state (s).
        state : sequence of float, length 4
            ``[theta, alpha, theta_dot, alpha_dot]``.

        Raises
        ------
        ValueError
            If the state has a NaN or infinite entry the law uses.
        """
        t = float(t)
        theta, alpha, theta_dot, alpha_dot = (float(v) for v in state)
        used = (theta, alpha, theta_dot, alpha_dot) if self.uses_alpha_dot else (theta, alpha, theta_dot)
        if not all(math.isfinite(v) for v in used):
            raise ValueError(f'state {list(state)!r} has a non-finite entry')
        voltage, u_eq, u_sw, s, error, error_rate, reference = self.step(
            t, theta, alpha, theta_dot, alpha_dot)
        return ControlOutput(voltage, u_eq, u_sw, s, error, error_rate, self._integral,
                             tuple(reference))


class _PaperSurfaceSmc(SlidingModeController):
    """The paper's equivalent control: the model's terms plus the surface's error feedback."""

    def _feedback(self, error, error_rate):
        """Error terms of the equivalent control, already with their sign (rad/s^2)."""
        raise NotImplementedError

    def _equivalent(self, error, error_rate, alpha, theta_dot, alpha_dot, ddy_d):
        a, b, _, _ = self.coefficients
        damping = b * theta_dot if self.gains.law == 'model' else -b * theta_dot
        return -a * alpha + damping + ddy_d + self._feedback(error, error_rate)

    def linear_feedback(self, slope: float | None = None) -> np.ndarray:
        r"""Gain row ``F`` of the law with its switching term replaced by ``-slope * s``.

        For regulation (:math:`y_d = 0`), :math:`u = F [\theta, \alpha, \dot\theta, \dot\alpha,
        \int e]^T`; the rows are read off :meth:`_surface` and :meth:`_equivalent` by evaluating them
        on the unit vectors (both are linear in the state), so they cannot drift from the law.

        Parameters
        ----------
        slope : float, optional
            Slope of the linearised switching term (1/s). Default: ``switching_gain /
            boundary_layer`` for ``switching='boundary_layer'`` (the law inside the layer); the
            paper's power term has no slope at 0, so then it must be given (0: the equivalent
            control alone).

        Raises
        ------
        ValueError
            If ``slope`` is not given and ``switching`` is not ``'boundary_layer'``.
        """
        return _linear_row(self, slope)


class ConventionalSmc(_PaperSurfaceSmc):
    """C-SMC, eq 23: ``s = e_dot + lambda e``."""

    name = 'csmc'

    def _surface(self, error, error_rate, alpha, alpha_dot):
        return error_rate + self.gains.lambda_ * error

    def _feedback(self, error, error_rate):
        return -self.gains.lambda_ * error_rate


class IntegralSmc(_PaperSurfaceSmc):
    """I-SMC, eq 26: ``s = e_dot + 2 lambda e + lambda^2 int e``, with anti-windup.

    The integral is trapezoidal over the actual sample spacing, with clamping anti-windup
    (:func:`integrate_error`).
    """

    name = 'ismc'
    integral = True

    def _surface(self, error, error_rate, alpha, alpha_dot):
        lam = self.gains.lambda_
        return error_rate + 2.0 * lam * error + lam * lam * self._integral

    def _feedback(self, error, error_rate):
        lam = self.gains.lambda_
        return -2.0 * lam * error_rate - lam * lam * error


class DampedSmc(SlidingModeController):
    r"""Sliding-mode law on the composite surface of :mod:`flm_core.damping`, conventional or integral.

    .. math::

        s = \dot e + c_1 e + c_0 \int e + k_p \alpha + k_v \dot\alpha,\qquad
        u = \frac{1}{\beta C}\left[-(A - k_v D)\alpha + \beta B \dot\theta + \ddot y_d
            - c_1 \dot e - c_0 e - k_p \dot\alpha + \sigma(s)\right],\quad \beta = 1 - k_v.

    Parameters
    ----------
    gains : SmcGains
        Gains and options shared with C-SMC/I-SMC; ``lambda`` is the tracking pole, ``law`` must
        be ``'model'`` (the printed law has no counterpart here).
    nominal : FlexibleLinkParameters
        The design model.
    reference : callable
        ``t -> (y_d, y_d_dot, y_d_ddot)``.
    link_frequency, link_damping : float or ndarray
        Link pole pair on the surface (see :data:`~flm_core.damping.DAMPING_SPECS`); arrays of
        shape (R,) for per-run designs.
    start_on_surface : bool
        Integral surface only: at the first sample after construction or :meth:`reset`, set the
        error integral so that ``s = 0`` (integral sliding mode without a reaching phase).
    runs : int, optional
        See :class:`SlidingModeController`.
    """

    name = 'damped'
    uses_alpha_dot = True

    def __init__(self, gains: SmcGains, nominal: FlexibleLinkParameters, reference,
                 link_frequency=0.0, link_damping=0.7, start_on_surface: bool = True,
                 runs: int | None = None) -> None:
        self.link_frequency = _validate_damping('damping.link_frequency', link_frequency)
        self.link_damping = _validate_damping('damping.link_damping', link_damping)
        self.start_on_surface = DAMPING_SPECS['damping.start_on_surface'].validate(start_on_surface)
        super().__init__(gains, nominal, reference, runs)

    @property
    def design(self) -> DampingDesign:
        """The pole specification in use."""
        return DampingDesign(self.gains.lambda_, self.link_frequency, self.link_damping,
                             self.integral)

    def _design(self) -> None:
        self.surface = _design_surfaces(self.name, self.gains, self.coefficients, self.link_frequency,
                                        self.link_damping, self.integral)
        self._switching = SWITCHING_TERMS[self.gains.switching]

    @property
    def surface(self) -> SurfaceGains:
        """Coefficients of the composite surface in use (set: the input scale follows)."""
        return self._surface_gains

    @surface.setter
    def surface(self, value: SurfaceGains) -> None:
        self._surface_gains = value
        self.scale = value.beta * self.coefficients.c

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
            _validate_damping('damping.link_frequency', link_frequency)
        damping = self.link_damping if link_damping is None else \
            _validate_damping('damping.link_damping', link_damping)
        start = self.start_on_surface if start_on_surface is None else \
            DAMPING_SPECS['damping.start_on_surface'].validate(start_on_surface)
        _design_surfaces(self.name, gains or self.gains,
                         coefficients(nominal) if nominal is not None else self.coefficients,
                         frequency, damping, self.integral)
        self.link_frequency, self.link_damping, self.start_on_surface = frequency, damping, start
        super().retune(gains, nominal, reference)

    def _start(self, error, error_rate, alpha, alpha_dot) -> None:
        if self.integral and self.start_on_surface:
            self._integral = self.math.zeros(self.runs)
            self._integral = -self._surface(error, error_rate, alpha, alpha_dot) / self.surface.c0

    def _surface(self, error, error_rate, alpha, alpha_dot):
        g = self.surface
        return (error_rate + g.c1 * error + g.c0 * self._integral + g.k_p * alpha
                + g.k_v * alpha_dot)

    def sliding_value(self, error, error_rate, alpha, alpha_dot):
        """The sliding variable for the given errors and the current integral."""
        return self._surface(error, error_rate, alpha, alpha_dot)

    def _equivalent(self, error, error_rate, alpha, theta_dot, alpha_dot, ddy_d):
        a, b, _, d = self.coefficients
        g = self.surface
        return (-(a - g.k_v * d) * alpha + g.beta * b * theta_dot + ddy_d - g.c1 * error_rate
                - g.c0 * error - g.k_p * alpha_dot)

    def linear_feedback(self, slope: float | None = None) -> np.ndarray:
        r"""Gain row ``F`` of the law inside the boundary layer, for regulation (:math:`y_d = 0`).

        With ``switching='boundary_layer'`` and :math:`|s| < \phi` the law is linear,
        :math:`u = F [\theta, \alpha, \dot\theta, \dot\alpha, \int e]^T`.

        Parameters
        ----------
        slope : float, optional
            Slope of the linearised switching term (1/s); default ``switching_gain /
            boundary_layer``.

        Raises
        ------
        ValueError
            If ``slope`` is not given and ``switching`` is not ``'boundary_layer'`` (the others
            have no linearization at 0).
        """
        if slope is None and self.gains.switching != 'boundary_layer':
            raise ValueError(f"linear_feedback needs switching 'boundary_layer', "
                             f'not {self.gains.switching!r}')
        a, b, c, d = self.coefficients
        g = self.surface
        k = self.gains.switching_gain / self.gains.boundary_layer if slope is None else float(slope)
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


def _linear_row(law: _PaperSurfaceSmc, slope: float | None) -> np.ndarray:
    """:meth:`_PaperSurfaceSmc.linear_feedback`: the surface and equivalent rows on unit vectors."""
    if slope is None:
        if law.gains.switching != 'boundary_layer':
            raise ValueError(f"linear_feedback needs a slope for switching {law.gains.switching!r}")
        slope = law.gains.switching_gain / law.gains.boundary_layer
    saved = law._integral
    surface_row, equivalent_row = np.zeros(5), np.zeros(5)
    try:
        for j, unit in enumerate(np.eye(5)):
            theta, alpha, theta_dot, alpha_dot, integral = (float(v) for v in unit)
            law._integral = integral
            # y_d = 0: the error is theta and its rate theta_dot
            surface_row[j] = law._surface(theta, theta_dot, alpha, alpha_dot)
            equivalent_row[j] = law._equivalent(theta, theta_dot, alpha, theta_dot, alpha_dot, 0.0)
    finally:
        law._integral = saved
    return (equivalent_row - float(slope) * surface_row) / law.scale


def _validate_damping(name: str, value):
    """A damping design value, or per-run array of them (already checked by per_run_gains)."""
    if isinstance(value, np.ndarray):
        return value
    return DAMPING_SPECS[name].validate(value)


def _design_surfaces(kind: str, gains, coeffs: LinkCoefficients, link_frequency, link_damping,
                     integral: bool) -> SurfaceGains:
    """The composite surface, or per-run surfaces (SurfaceGains of arrays) for per-run designs."""
    if gains.law != 'model':
        raise FlmParameterError(
            f"parameter 'law' = {gains.law!r} must be 'model' for the {kind} controller")
    per_run = [np.ndim(v) > 0 for v in (gains.lambda_, link_frequency, link_damping)]
    if not any(per_run):
        return design_surface(DampingDesign(gains.lambda_, link_frequency, link_damping, integral),
                              coeffs)
    runs = max(np.size(v) for v in (gains.lambda_, link_frequency, link_damping))
    columns = [np.broadcast_to(np.asarray(v, dtype=float), (runs,)).tolist()
               for v in (gains.lambda_, link_frequency, link_damping)]
    rows = []
    for i, (lam, frequency, damping) in enumerate(zip(*columns)):
        try:
            rows.append(design_surface(DampingDesign(lam, frequency, damping, integral), coeffs))
        except FlmParameterError as error:
            raise FlmParameterError(f'run {i}: {error}') from None
    return SurfaceGains(*(np.array(values) for values in zip(*rows)))


@dataclass(frozen=True)
class LawEntry:
    """One sliding-mode law of the suite: the registry's row.

    Attributes
    ----------
    kind : str
        Its name everywhere (``flm sim --controller``, the ``<kind>_node`` executable, bags).
    label : str
        How tables and figures name it.
    description : str
        One line for help texts.
    law : type
        The class :func:`make_controller` builds.
    damped : bool
        Whether it adds the link-damping surface (``damping.*`` settings, :class:`DampedSmc`).
    """

    kind: str
    label: str
    description: str
    law: type
    damped: bool = False


#: The laws, in the order every list shows them: the one registry of laws (node executables, CLI
#: choices, table labels and the launch file's choices all derive from it).
LAWS = {entry.kind: entry for entry in (
    LawEntry('csmc', 'C-SMC', 'conventional SMC, eq 23', ConventionalSmc),
    LawEntry('ismc', 'I-SMC', 'integral SMC with anti-windup, eq 26', IntegralSmc),
    LawEntry('dcsmc', 'D-CSMC', 'C-SMC with the link-damping surface (docs/damping.md)',
             DampedConventionalSmc, damped=True),
    LawEntry('dismc', 'D-ISMC', 'I-SMC with the link-damping surface (docs/damping.md)',
             DampedIntegralSmc, damped=True),
)}
#: The link-damping controller kinds (:class:`DampedSmc`).
DAMPED_KINDS = tuple(kind for kind, entry in LAWS.items() if entry.damped)
#: Every controller kind :func:`make_controller` builds.
CONTROLLER_KINDS = tuple(LAWS)
#: How tables and figures name each law.
CONTROLLER_LABELS = {kind: entry.label for kind, entry in LAWS.items()}


def law_specs(kind: str) -> SpecTable:
    """Every parameter the law ``kind`` is built from: gains, nominal model, ``reference.*`` and,
    for the link-damping laws, ``damping.*`` (what :func:`make_controller` reads).
    """
    law = CONTROLLER_SPECS + DAMPING_SPECS if kind in DAMPED_KINDS else CONTROLLER_SPECS
    return law + REFERENCE_SPECS


def make_controller(kind: str, values: Mapping[str, object] | None = None, reference=None,
                    runs: int | None = None, gains: Mapping[str, object] | None = None):
    """Build ``'csmc'``, ``'ismc'``, ``'dcsmc'`` or ``'dismc'`` from parameter values.

    Parameters
    ----------
    kind : str
        One of :data:`CONTROLLER_KINDS`.
    values : mapping, optional
        Gains, ``damping.*`` (damped laws), nominal model and ``reference.*`` parameters.
    reference : callable, optional
        Overrides the ``reference.*`` settings.
    runs : int, optional
        ``None`` for one run on floats; ``R`` for a batch of ``R`` runs (arrays).
    gains : mapping of str to array_like, shape (R,), optional
        Batch only: :data:`PER_RUN_GAINS` values per run (validated by :func:`per_run_gains`).

    Raises
    ------
    FlmParameterError
        For an unknown controller, parameter name or an invalid value.
    """
    if kind not in LAWS:
        raise FlmParameterError(f"controller {kind!r} is not one of {', '.join(CONTROLLER_KINDS)}")
    damped = kind in DAMPED_KINDS
    values = dict(values or {})
    table = law_specs(kind)
    resolved = table.resolve({k: v for k, v in values.items() if k in table})
    if gains and runs is None:
        raise FlmParameterError('per-run gains need a batch (runs=R)')
    run_values = per_run_gains(gains, runs, kind) if gains else {}
    shared = SmcGains.from_mapping(resolved)
    smc_gains = shared.per_run(run_values) if run_values else shared
    nominal = FlexibleLinkParameters.from_mapping(resolved)
    reference = reference or make_reference(resolved)
    if damped:
        return LAWS[kind].law(
            smc_gains, nominal, reference,
            run_values.get('damping.link_frequency', resolved['damping.link_frequency']),
            run_values.get('damping.link_damping', resolved['damping.link_damping']),
            resolved['damping.start_on_surface'], runs=runs)
    return LAWS[kind].law(smc_gains, nominal, reference, runs=runs)


def retune_from_values(controller: SlidingModeController, kind: str, changed: Iterable[str],
                       values: Mapping[str, object]) -> None:
    """Apply a live parameter change to a running law, as the controller node does.

    The node calls it after each accepted ``ros2 param set``; :func:`flm_core.law_replay.replay_law`
    calls it at the same sample when it recomputes a recorded run, so both keep the law's state (integral,
    switching memory) and change only what ``changed`` names.

    Parameters
    ----------
    controller : SlidingModeController
        The law built by :func:`make_controller` for ``kind``.
    kind : str
        One of :data:`CONTROLLER_KINDS`.
    changed : iterable of str
        The parameter names whose values changed.
    values : mapping
        Every parameter in force after the change (validated).
    """
    changed = set(changed)
    reference = make_reference(values) if any(name in REFERENCE_SPECS for name in changed) else None
    nominal = (FlexibleLinkParameters.from_mapping(values)
               if changed & set(FlexibleLinkParameters.__dataclass_fields__) else None)
    damping = {}
    if kind in DAMPED_KINDS:
        damping = {'link_frequency': values['damping.link_frequency'],
                   'link_damping': values['damping.link_damping'],
                   'start_on_surface': values['damping.start_on_surface']}
    controller.retune(SmcGains.from_mapping(values), nominal, reference, **damping)
