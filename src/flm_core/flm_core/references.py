"""Hub-angle reference trajectories with analytic first and second derivatives.

Every generator returns ``(y_d, y_d_dot, y_d_ddot)`` at a time ``t`` (s), in rad, rad/s, rad/s^2, so
the sliding-mode laws get exact feed-forward terms. :func:`make_reference` builds one from the
``reference.*`` settings that the controller nodes declare.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from flm_core.parameters import ParameterSpec, SpecTable

__all__ = [
    'REFERENCE_SPECS',
    'PaperReference',
    'SmoothStep',
    'SquareWave',
    'Chirp',
    'make_reference',
]

REFERENCE_SPECS = SpecTable([
    ParameterSpec('reference.type', 'paper', 'reference trajectory: paper (eq 28), step, square, chirp',
                  choices=('paper', 'step', 'square', 'chirp')),
    ParameterSpec('reference.sin_amplitude', 0.3, 'paper: amplitude of the sine term (rad)',
                  -10.0, 10.0),
    ParameterSpec('reference.cos_amplitude', 0.2, 'paper: amplitude of the cosine term (rad)',
                  -10.0, 10.0),
    ParameterSpec('reference.frequency', 0.5, 'paper: angular frequency (rad/s)', 0.0, 100.0),
    ParameterSpec('reference.amplitude', 0.3,
                  'step: final angle; square: half peak-to-peak; chirp: amplitude (rad)',
                  -10.0, 10.0),
    ParameterSpec('reference.offset', 0.0, 'step: initial angle; square and chirp: mean (rad)',
                  -10.0, 10.0),
    ParameterSpec('reference.start_time', 1.0, 'step: time the move starts (s)', 0.0, 1.0e6),
    ParameterSpec('reference.transition_time', 0.5,
                  'step and square: duration of each smooth (quintic) move (s)', 1e-3, 1.0e3),
    ParameterSpec('reference.period', 8.0, 'square: period (s)', 1e-2, 1.0e6),
    ParameterSpec('reference.f0', 0.05, 'chirp: start frequency (Hz)', 0.0, 100.0),
    ParameterSpec('reference.f1', 2.0, 'chirp: end frequency (Hz)', 0.0, 100.0),
    ParameterSpec('reference.sweep_time', 30.0, 'chirp: sweep duration (s)', 1e-2, 1.0e6),
])


@dataclass(frozen=True)
class PaperReference:
    """Eq 28: ``y_d = a sin(w t) + b cos(w t)`` (paper: a = 0.3, b = 0.2, w = 0.5 rad/s).

    Eq 29 prints ``y_d_dot``; ``y_d_ddot = -w^2 y_d`` is not printed and follows by differentiating.
    """

    sin_amplitude: float = 0.3
    cos_amplitude: float = 0.2
    frequency: float = 0.5

    def __call__(self, t: float) -> tuple[float, float, float]:
        """Return ``(y_d, y_d_dot, y_d_ddot)`` at time ``t``."""
        w = self.frequency
        s, c = math.sin(w * t), math.cos(w * t)
        y = self.sin_amplitude * s + self.cos_amplitude * c
        dy = w * (self.sin_amplitude * c - self.cos_amplitude * s)
        return y, dy, -w * w * y


def _quintic(tau: float) -> tuple[float, float, float]:
    """Minimum-jerk blend 0 -> 1 on tau in [0, 1]: value, d/dtau, d2/dtau2."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    value = t3 * (10.0 - 15.0 * tau + 6.0 * t2)
    first = 30.0 * t2 * (1.0 - tau) ** 2
    second = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau)
    return value, first, second


@dataclass(frozen=True)
class SmoothStep:
    """A move from ``initial`` to ``final`` starting at ``start_time``, lasting ``transition_time``.

    The quintic blend has zero velocity and acceleration at both ends, so the feed-forward
    acceleration is bounded (an ideal step would need an impulse).
    """

    initial: float = 0.0
    final: float = 0.3
    start_time: float = 1.0
    transition_time: float = 0.5

    def __call__(self, t: float) -> tuple[float, float, float]:
        """Return ``(y_d, y_d_dot, y_d_ddot)`` at time ``t``."""
        span = self.final - self.initial
        duration = self.transition_time
        value, first, second = _quintic((t - self.start_time) / duration)
        return (self.initial + span * value, span * first / duration,
                span * second / duration ** 2)


@dataclass(frozen=True)
class SquareWave:
    """Levels ``offset +/- amplitude`` alternating every half ``period``, joined by quintic moves.

    It starts at ``offset - amplitude`` and the first move up begins at t = 0, so the first half
    period is spent reaching and holding the upper level.
    """

    amplitude: float = 0.3
    period: float = 8.0
    offset: float = 0.0
    transition_time: float = 0.5

    def __call__(self, t: float) -> tuple[float, float, float]:
        """Return ``(y_d, y_d_dot, y_d_ddot)`` at time ``t``."""
        half = 0.5 * self.period
        duration = min(self.transition_time, half)
        index = math.floor(t / half) if t > 0.0 else 0
        going_up = index % 2 == 0
        low, high = self.offset - self.amplitude, self.offset + self.amplitude
        start, end = (low, high) if going_up else (high, low)
        value, first, second = _quintic((t - index * half) / duration)
        span = end - start
        return start + span * value, span * first / duration, span * second / duration ** 2


@dataclass(frozen=True)
class Chirp:
    """``offset + amplitude sin(phase(t))``, frequency swept linearly ``f0 -> f1`` Hz over ``sweep_time``.

    After the sweep the frequency stays at ``f1``.
    """

    amplitude: float = 0.3
    f0: float = 0.05
    f1: float = 2.0
    sweep_time: float = 30.0
    offset: float = 0.0

    def __call__(self, t: float) -> tuple[float, float, float]:
        """Return ``(y_d, y_d_dot, y_d_ddot)`` at time ``t``."""
        two_pi = 2.0 * math.pi
        rate = (self.f1 - self.f0) / self.sweep_time
        if t <= self.sweep_time:
            phase = two_pi * (self.f0 * t + 0.5 * rate * t * t)
            omega = two_pi * (self.f0 + rate * t)
            omega_dot = two_pi * rate
        else:
            end_phase = two_pi * (self.f0 * self.sweep_time + 0.5 * rate * self.sweep_time ** 2)
            phase = end_phase + two_pi * self.f1 * (t - self.sweep_time)
            omega = two_pi * self.f1
            omega_dot = 0.0
        s, c = math.sin(phase), math.cos(phase)
        a = self.amplitude
        return (self.offset + a * s, a * omega * c, a * (omega_dot * c - omega * omega * s))


def make_reference(values: Mapping[str, object] | None = None):
    """Build the reference generator that the ``reference.*`` settings describe.

    Raises
    ------
    FlmParameterError
        For an unknown name or an invalid value.
    """
    v = REFERENCE_SPECS.resolve({k: x for k, x in (values or {}).items()
                                 if k.startswith('reference.')})
    kind = v['reference.type']
    if kind == 'paper':
        return PaperReference(v['reference.sin_amplitude'], v['reference.cos_amplitude'],
                              v['reference.frequency'])
    if kind == 'step':
        return SmoothStep(v['reference.offset'], v['reference.amplitude'],
                          v['reference.start_time'], v['reference.transition_time'])
    if kind == 'square':
        return SquareWave(v['reference.amplitude'], v['reference.period'], v['reference.offset'],
                          v['reference.transition_time'])
    return Chirp(v['reference.amplitude'], v['reference.f0'], v['reference.f1'],
                 v['reference.sweep_time'], v['reference.offset'])
