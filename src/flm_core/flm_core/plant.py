"""The simulated rig: flexible-link model, amplifier, encoder, strain gauge and safety interlocks.

:class:`FlexibleLinkPlant` is what the plant node and the offline simulator step. It keeps time as
``k * dt`` on an integer-nanosecond grid (no accumulated rounding) and applies, in this order, the
rules a real amplifier and interlock apply to a command: a non-finite command is rejected (0 V,
counted), the voltage is clamped to ``amplifier.voltage_limit``, and once ``|alpha|`` passes
``deflection_limit`` the output is held at 0 V until :meth:`FlexibleLinkPlant.reset`.

Two presets set the sensor and amplifier defaults:

``paper``
    Ideal sensors, no gauge noise, and a 1000 V limit that the paper's controllers never reach
    (peak 0.29 V for C-SMC and 0.41 V for I-SMC in its four cases), so the paper's results are
    reproduced while a hostile command still cannot drive the model to overflow.
``bench``
    The SRV02 as it is wired on a bench: 4096 counts/rev quadrature encoder (1024-line optical
    encoder x 4), +/-10 V amplifier output (the DAQ's analog range), strain gauge with
    5e-4 rad (0.03 deg) of white noise (an assumption for a 12-bit ADC over the gauge range).

This module has no rclpy import.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flm_core.model import PHYSICAL_SPECS, UNCERTAINTY_SPECS, FlexibleLinkParameters
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.stepper import DISTURBANCE_SPECS, SinusoidalDisturbance, ZeroOrderHoldStepper

__all__ = [
    'PRESETS',
    'plant_specs',
    'PlantSettings',
    'SensorReading',
    'FlexibleLinkPlant',
]

PRESETS = {
    'paper': {
        'encoder.counts_per_rev': 0,
        'strain_gauge.noise_std': 0.0,
        'amplifier.voltage_limit': 1000.0,
        'deflection_limit': 1.5,
    },
    'bench': {
        'encoder.counts_per_rev': 4096,
        'strain_gauge.noise_std': 5e-4,
        'amplifier.voltage_limit': 10.0,
        'deflection_limit': 0.5,
    },
}


def plant_specs(preset: str = 'paper') -> SpecTable:
    """All settings of the simulated plant, with the defaults of ``preset``.

    Raises
    ------
    FlmParameterError
        If ``preset`` is not ``'paper'`` or ``'bench'``.
    """
    preset_spec = ParameterSpec('preset', 'paper', 'sensor and amplifier defaults: paper or bench',
                                choices=tuple(PRESETS), read_only=True)
    preset = preset_spec.validate(preset)
    p = PRESETS[preset]
    rig = SpecTable([
        preset_spec,
        ParameterSpec('initial_state', [0.1, 0.0, 0.0, 0.0],
                      'state at t = 0 and after reset: [theta, alpha, theta_dot, alpha_dot] '
                      '(rad, rad, rad/s, rad/s)', -100.0, 100.0, length=4),
        ParameterSpec('encoder.counts_per_rev', p['encoder.counts_per_rev'],
                      'encoder resolution (counts per hub revolution); 0 = ideal', 0, 10_000_000),
        ParameterSpec('strain_gauge.gain', 1.0,
                      'strain-gauge calibration: reading = gain * alpha + noise (1 = calibrated)',
                      0.01, 100.0),
        ParameterSpec('strain_gauge.noise_std', p['strain_gauge.noise_std'],
                      'strain-gauge white noise standard deviation (rad)', 0.0, 1.0),
        ParameterSpec('noise_seed', 0, 'seed of the sensor noise (same seed, same noise)',
                      0, 2 ** 31 - 1),
        ParameterSpec('amplifier.voltage_limit', p['amplifier.voltage_limit'],
                      'amplifier saturation: applied voltage is clamped to +/- this (V)',
                      0.1, 1000.0),
        ParameterSpec('deflection_limit', p['deflection_limit'],
                      'interlock: |alpha| above this latches 0 V until reset (rad)', 0.01, 3.2),
    ])
    return rig + PHYSICAL_SPECS + UNCERTAINTY_SPECS + DISTURBANCE_SPECS


@dataclass(frozen=True)
class PlantSettings:
    """Everything needed to build a :class:`FlexibleLinkPlant`, validated.

    Build it with :meth:`from_mapping` from the same names the plant node declares.
    """

    nominal: FlexibleLinkParameters
    simulated: FlexibleLinkParameters
    disturbance: SinusoidalDisturbance | None
    initial_state: tuple
    counts_per_rev: int
    gauge_gain: float
    gauge_noise_std: float
    noise_seed: int
    voltage_limit: float
    deflection_limit: float
    preset: str = 'paper'

    @classmethod
    def from_mapping(cls, overrides=None) -> PlantSettings:
        """Resolve ``overrides`` against :func:`plant_specs` of their ``preset`` and build.

        Raises
        ------
        FlmParameterError
            For an unknown name or an invalid value.
        """
        overrides = dict(overrides or {})
        values = plant_specs(overrides.get('preset', 'paper')).resolve(overrides)
        nominal = FlexibleLinkParameters.from_mapping(values)
        factors = {name: values[name] for name in UNCERTAINTY_SPECS.defaults()
                   if values[name] != 1.0}
        return cls(
            nominal=nominal,
            simulated=nominal.scaled(factors),
            disturbance=SinusoidalDisturbance.from_mapping(values),
            initial_state=tuple(values['initial_state']),
            counts_per_rev=values['encoder.counts_per_rev'],
            gauge_gain=values['strain_gauge.gain'],
            gauge_noise_std=values['strain_gauge.noise_std'],
            noise_seed=values['noise_seed'],
            voltage_limit=values['amplifier.voltage_limit'],
            deflection_limit=values['deflection_limit'],
            preset=values['preset'],
        )


@dataclass(frozen=True)
class SensorReading:
    """What the rig's sensors report at one sample."""

    encoder_angle: float
    """Hub angle after encoder quantization (rad)."""
    gauge_deflection: float
    """Strain-gauge reading of the link deflection, calibrated to rad, with noise."""


class FlexibleLinkPlant:
    """The simulated rig, stepped one sample at a time with the voltage held.

    Parameters
    ----------
    settings : PlantSettings
        Model, sensors, amplifier and interlock settings.
    dt : float
        Sample time (s).

    Attributes
    ----------
    k : int
        Sample index; time is ``k * dt``.
    state : ndarray, shape (4,)
        True state ``[theta, alpha, theta_dot, alpha_dot]``.
    rejected_commands : int
        Non-finite commands refused (0 V applied instead).
    saturated_samples : int
        Samples in which the amplifier clamped the command.
    interlock_latched : bool
        True once ``|alpha|`` passed ``deflection_limit``; cleared by :meth:`reset`.
    """

    def __init__(self, settings: PlantSettings, dt: float) -> None:
        self.settings = settings
        self.stepper = ZeroOrderHoldStepper(settings.simulated, dt, settings.disturbance)
        self.dt = self.stepper.dt
        self._period_ns = round(self.dt * 1e9)
        self.reset()

    @property
    def t(self) -> float:
        """Simulated time of the current state (s), on the node's integer-nanosecond grid."""
        return (self.k * self._period_ns) * 1e-9

    def reset(self) -> None:
        """Return to the initial state at t = 0; clear the interlock and counters; re-seed noise."""
        self.k = 0
        self.state = np.array(self.settings.initial_state, dtype=float)
        self.applied_voltage = 0.0
        self.rejected_commands = 0
        self.saturated_samples = 0
        self.interlock_latched = False
        self.interlock_trips = 0
        self._rng = np.random.default_rng(self.settings.noise_seed)

    def condition(self, command: float) -> float:
        """Voltage the amplifier applies for ``command``, updating the safety counters.

        Non-finite commands give 0 V and count as rejected; the interlock forces 0 V; otherwise
        the command is clamped to the voltage limit.
        """
        limit = self.settings.voltage_limit
        try:
            command = float(command)
        except (TypeError, ValueError):
            command = math.nan
        if not math.isfinite(command):
            self.rejected_commands += 1
            return 0.0
        if self.interlock_latched:
            return 0.0
        if command > limit or command < -limit:
            self.saturated_samples += 1
            return limit if command > 0 else -limit
        return command

    def step(self, command: float, increment=None) -> float:
        """Apply ``command`` through the amplifier for one sample and advance; return the volts.

        ``increment`` is the disturbance's effect over this sample when the caller has computed
        it for a whole run at once (:meth:`ZeroOrderHoldStepper.disturbance_increment`).
        """
        applied = self.condition(command)
        self.applied_voltage = applied
        self.state = self.stepper.step(self.state, applied, self.t, increment)
        self.k += 1
        if abs(self.state[1]) > self.settings.deflection_limit and not self.interlock_latched:
            self.interlock_latched = True
            self.interlock_trips += 1
        return applied

    def measure(self) -> SensorReading:
        """Read the encoder and the strain gauge at the current state."""
        s = self.settings
        theta = float(self.state[0])
        if s.counts_per_rev > 0:
            quantum = 2.0 * math.pi / s.counts_per_rev
            theta = math.floor(theta / quantum + 0.5) * quantum
        alpha = s.gauge_gain * float(self.state[1])
        if s.gauge_noise_std > 0.0:
            alpha += s.gauge_noise_std * float(self._rng.standard_normal())
        return SensorReading(theta, alpha)
