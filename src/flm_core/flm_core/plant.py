"""The simulated rig: flexible-link model, amplifier, encoder, strain gauge and safety interlocks.

:class:`FlexibleLinkPlant` is what the plant node and the offline simulator step. It keeps time as
``k * dt`` on an integer-nanosecond grid (no accumulated rounding) and applies, in this order, the
rules a real amplifier and interlock apply to a command: a non-finite command is rejected (0 V,
counted), the voltage is clamped to ``amplifier.voltage_limit``, and once ``|alpha|`` passes
``deflection_limit`` the output is held at 0 V until :meth:`FlexibleLinkPlant.reset`.

Those rules (:func:`amplifier_output`, :func:`interlock`) and the exact ZOH map
(:func:`flm_core.stepper.zoh_map`) are written once over values that are floats or numpy arrays
(:mod:`flm_core.backend`): :class:`FlexibleLinkPlant` steps one rig on floats, :class:`BatchPlant`
steps ``R`` rigs with different physical parameters as arrays (``flm sweep``), the same
expressions, so run ``i`` of a batch is the single rig bit for bit.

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

from flm_core.backend import ARRAY, SCALAR
from flm_core.model import PHYSICAL_SPECS, UNCERTAINTY_SPECS, FlexibleLinkParameters
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.stepper import (
    DISTURBANCE_SPECS,
    SinusoidalDisturbance,
    ZeroOrderHoldStepper,
    zoh_map,
    zoh_matrices,
)

__all__ = [
    'PRESETS',
    'plant_specs',
    'PlantSettings',
    'SensorReading',
    'amplifier_output',
    'sensor_readings',
    'interlock',
    'FlexibleLinkPlant',
    'BatchPlant',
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


def amplifier_output(xp, command, limit, latched):
    """``(applied, rejected, saturated)``: what the amplifier applies for ``command``.

    A non-finite command is rejected (0 V); a latched interlock gives 0 V; otherwise the command
    is clamped to ``+/- limit`` (``saturated`` where that changed it). ``xp`` is the backend of
    :mod:`flm_core.backend`: floats and bools, or arrays over runs.
    """
    rejected = xp.logical_not(xp.isfinite(command))
    held = rejected | latched
    clamped = xp.clip(command, -limit, limit)
    saturated = xp.logical_not(held) & (clamped != command)
    return xp.where(held, 0.0, clamped), rejected, saturated


def sensor_readings(xp, settings: PlantSettings, theta, alpha, rng: np.random.Generator):
    """``(encoder angle, gauge deflection)`` of the state: quantized angle, calibrated noisy gauge.

    The gauge noise is one draw of ``rng`` per reading, shared by the runs of a batch (they all
    have the seed ``noise_seed``, so each run gets the noise a single run would).
    """
    if settings.counts_per_rev > 0:
        quantum = 2.0 * math.pi / settings.counts_per_rev
        theta = xp.floor(theta / quantum + 0.5) * quantum
    alpha = settings.gauge_gain * alpha
    if settings.gauge_noise_std > 0.0:
        alpha = alpha + settings.gauge_noise_std * float(rng.standard_normal())
    return theta, alpha


def interlock(xp, alpha, limit, latched):
    """The interlock after a sample: latched, or tripped by ``|alpha| > limit``, until reset."""
    return latched | (xp.abs(alpha) > limit)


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
    values : tuple of float
        The same state as four floats (what :meth:`step` advances).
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

    @property
    def state(self) -> np.ndarray:
        """True state ``[theta, alpha, theta_dot, alpha_dot]`` (a new array; assign to set it)."""
        return np.array(self.values)

    @state.setter
    def state(self, value) -> None:
        self.values = tuple(np.asarray(value, dtype=float).tolist())

    def reset(self) -> None:
        """Return to the initial state at t = 0; clear the interlock and counters; re-seed noise."""
        self.k = 0
        self.values = tuple(float(v) for v in self.settings.initial_state)
        self.applied_voltage = 0.0
        self.rejected_commands = 0
        self.saturated_samples = 0
        self.interlock_latched = False
        self.interlock_trips = 0
        self._rng = np.random.default_rng(self.settings.noise_seed)

    def condition(self, command: float) -> float:
        """Voltage the amplifier applies for ``command``, updating the safety counters.

        Non-finite commands give 0 V and count as rejected; the interlock forces 0 V; otherwise
        the command is clamped to the voltage limit (:func:`amplifier_output`).
        """
        if type(command) is not float:
            try:
                command = float(command)
            except (TypeError, ValueError):
                command = math.nan
        applied, rejected, saturated = amplifier_output(
            SCALAR, command, self.settings.voltage_limit, self.interlock_latched)
        if rejected:
            self.rejected_commands += 1
        if saturated:
            self.saturated_samples += 1
        return applied

    def step(self, command: float, increment=None) -> float:
        """Apply ``command`` through the amplifier for one sample and advance; return the volts.

        ``increment`` is the disturbance's effect over this sample when the caller has computed
        it for a whole run at once (:meth:`ZeroOrderHoldStepper.disturbance_increment`), as
        4 floats or an array.
        """
        applied = self.condition(command)
        self.applied_voltage = applied
        if increment is None:
            increment = (self.stepper.disturbance_increment(self.t).tolist()
                         if self.stepper.disturbance is not None else (0.0, 0.0, 0.0, 0.0))
        elif type(increment) is np.ndarray:
            increment = increment.tolist()
        self.values = self.stepper.step_values(self.values, applied, increment)
        self.k += 1
        latched = interlock(SCALAR, self.values[1], self.settings.deflection_limit,
                            self.interlock_latched)
        if latched and not self.interlock_latched:
            self.interlock_latched = True
            self.interlock_trips += 1
        return applied

    def measure(self) -> SensorReading:
        """Read the encoder and the strain gauge at the current state."""
        return SensorReading(*sensor_readings(SCALAR, self.settings, self.values[0], self.values[1],
                                              self._rng))


class BatchPlant:
    """``R`` rigs stepped together: :class:`FlexibleLinkPlant`'s rules on arrays over runs.

    Parameters
    ----------
    settings : PlantSettings
        Initial state, disturbance, amplifier and interlock, shared by all runs (sensors are not
        simulated: the batch feeds the controller the true state).
    parameters : sequence of FlexibleLinkParameters
        The simulated plant of each run.
    dt : float
        Sample time (s).

    Attributes
    ----------
    phi : ndarray, shape (R, 4, 4)
    gamma : ndarray, shape (R, 4)
    psi : ndarray, shape (R, 4, 9)
        Per-run ZOH maps (:func:`~flm_core.stepper.zoh_matrices`); slice ``i`` equals
        ``ZeroOrderHoldStepper(parameters[i], dt, settings.disturbance)`` bit for bit.
    state : ndarray, shape (4, R)
        True states, one column per run (rows contiguous for the loop).
    latched : ndarray of bool, shape (R,)
        Interlock of each run.
    applied_voltage : ndarray, shape (R,)
        Voltage applied over the last sample.
    matvec : str
        ``'pairs'``: the summation order of :func:`~flm_core.stepper.zoh_map`.
    """

    matvec = 'pairs'

    def __init__(self, settings: PlantSettings, parameters, dt: float) -> None:
        runs = len(parameters)
        if runs < 1:
            raise ValueError('a batch needs at least one run')
        self.settings = settings
        self.runs = runs
        self.dt = float(dt)
        self.phi, self.gamma, self.psi = zoh_matrices(parameters, self.dt, settings.disturbance)
        # p_j of zoh_map: column j of every run's phi, shape (4, R)
        self._coefficients = tuple(np.ascontiguousarray(self.phi[:, :, j].T) for j in range(4))
        self._gamma = np.ascontiguousarray(self.gamma.T)
        self.reset()

    def reset(self) -> None:
        """Every run back to the initial state, interlocks cleared."""
        self.state = np.repeat(np.asarray(self.settings.initial_state, dtype=float)[:, None],
                               self.runs, axis=1)
        self.latched = np.zeros(self.runs, dtype=bool)
        self.applied_voltage = np.zeros(self.runs)
        self._rng = np.random.default_rng(self.settings.noise_seed)

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Encoder angles and gauge deflections of every run, shapes (R,) (:func:`sensor_readings`)."""
        return sensor_readings(ARRAY, self.settings, self.state[0], self.state[1], self._rng)

    def step(self, command: np.ndarray, increment: np.ndarray | None = None) -> np.ndarray:
        """Apply each run's command through its amplifier for one sample; return the volts."""
        s = self.settings
        applied, _, _ = amplifier_output(ARRAY, command, s.voltage_limit, self.latched)
        self.state = zoh_map(self._coefficients, self._gamma, self.state, applied,
                             0.0 if increment is None else increment)
        self.latched = interlock(ARRAY, self.state[1], s.deflection_limit, self.latched)
        self.applied_voltage = applied
        return applied
