"""The simulated rig: flexible-link model, amplifier, encoder, strain gauge and safety interlocks.

:class:`FlexibleLinkPlant` (built by :func:`make_plant`) is what the plant node and the offline
simulator step. It keeps time as ``k * dt`` on an integer-nanosecond grid (no accumulated rounding)
and applies, in this order, the rules a real amplifier and interlock apply to a command: a
non-finite command is rejected (0 V, counted), the voltage is clamped to
``amplifier.voltage_limit``, and once ``|alpha|`` passes ``deflection_limit`` the output is held at
0 V until :meth:`FlexibleLinkPlant.reset`.

The plant steps a :class:`~flm_core.link_model.LinkModel` of ``n`` states, whichever link it
describes (:data:`LINK_MODELS`: today the paper's lumped link, ``n = 4``); what the rig reports
(``joints``: hub angle, link angle and their rates) and what the strain gauge reads are the model's
maps of that state. Nothing outside this module and :mod:`flm_core.stepper` knows ``n``.

Those rules (:func:`amplifier_output`, :func:`interlock`), the exact ZOH map
(:func:`flm_core.stepper.zoh_map`, :func:`~flm_core.stepper.zoh_map_n`) and the output maps
(:func:`flm_core.backend.ordered_matvec`) are written once over values that are floats or numpy
arrays (:mod:`flm_core.backend`): :class:`FlexibleLinkPlant` steps one rig, :class:`BatchPlant`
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

import functools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from flm_core.backend import ARRAY, SCALAR, ordered_dot, ordered_matvec, ordered_rows
from flm_core.beam import BEAM_SPECS, beam_link_model
from flm_core.link_model import LinkModel, lumped_link_model
from flm_core.model import PHYSICAL_SPECS, UNCERTAINTY_SPECS, FlexibleLinkParameters
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.stepper import (
    DISTURBANCE_SPECS,
    SinusoidalDisturbance,
    ZeroOrderHoldStepper,
    zoh_map,
    zoh_map_n,
    zoh_matrices,
)

__all__ = [
    'PRESETS',
    'LINK_MODELS',
    'LINK_SPECS',
    'plant_specs',
    'PlantSettings',
    'make_plant',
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


#: A builder of the model of a link from its physical parameters (the simulated plant's, or a
#: sweep run's).
LinkModelBuilder = Callable[[FlexibleLinkParameters], LinkModel]


def _lumped(values: Mapping) -> LinkModelBuilder:
    return lumped_link_model


def _beam(values: Mapping) -> LinkModelBuilder:
    return functools.partial(_beam_of, n_modes=values['link_modes'], modal_damping=values['modal_damping'],
                             gauge_position=values['gauge_position'])


def _beam_of(params: FlexibleLinkParameters, *, n_modes: int, modal_damping: float,
             gauge_position: float) -> LinkModel:
    return beam_link_model(params, n_modes, modal_damping, gauge_position)


#: The link models, by the name the ``link_model`` setting gives: each entry maps the resolved plant
#: settings (the model's own, such as a number of modes, among them) to the builder of the model
#: from physical parameters. A plant model is one entry here plus its settings in
#: :data:`LINK_SPECS`.
LINK_MODELS: dict[str, Callable[[Mapping], LinkModelBuilder]] = {
    'lumped': _lumped,
    'beam': _beam,
}

#: Which link the plant simulates, and the beam's own settings (:data:`flm_core.beam.BEAM_SPECS`;
#: they do nothing for the lumped link). Controllers and observers keep designing on the lumped
#: nominal model whatever the plant's link, as on a real bench.
LINK_SPECS = SpecTable([
    ParameterSpec('link_model', 'lumped',
                  "the simulated link: lumped (the paper's eqs 7-15, 4 states) or beam (an "
                  'Euler-Bernoulli beam with link_modes bending modes, 2 N + 2 states, docs/beam.md)',
                  choices=tuple(LINK_MODELS)),
]) + BEAM_SPECS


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
                      'strain-gauge calibration: reading = gain * (alpha, or for a beam its curvature at '
                      'gauge_position calibrated to alpha on a static tip load) + noise (1 = calibrated)',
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
    return rig + LINK_SPECS + PHYSICAL_SPECS + UNCERTAINTY_SPECS + DISTURBANCE_SPECS


#: Samples of disturbance increments a plant computes at once
#: (:meth:`FlexibleLinkPlant._own_increment`).
_INCREMENT_BLOCK = 1024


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
    link_model: LinkModelBuilder = lumped_link_model
    """Builds the plant's :class:`~flm_core.link_model.LinkModel` from physical parameters
    (an entry of :data:`LINK_MODELS` applied to the settings)."""

    def simulated_model(self) -> LinkModel:
        """The model of the simulated plant (``simulated`` parameters)."""
        return self.link_model(self.simulated)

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
        settings = cls(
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
            link_model=LINK_MODELS[values['link_model']](values),
        )
        if values['link_model'] != 'lumped':
            # A setting whose range depends on another one (gauge_position < link_length) is
            # refused here, not when the plant is first stepped.
            settings.simulated_model()
        return settings


def make_plant(settings, dt: float) -> FlexibleLinkPlant:
    """The simulated rig of ``settings``, stepped every ``dt`` seconds, whatever its link model.

    Parameters
    ----------
    settings : PlantSettings or mapping
        Validated settings, or plant settings by name (:meth:`PlantSettings.from_mapping`).
    dt : float
        Sample time (s).

    Raises
    ------
    FlmParameterError
        For an unknown setting or an invalid value.
    """
    if not isinstance(settings, PlantSettings):
        settings = PlantSettings.from_mapping(settings)
    return FlexibleLinkPlant(settings, dt)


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

    ``alpha`` is the gauge's raw reading (``gauge_row . x``, the link angle itself for the lumped
    model). The gauge noise is one draw of ``rng`` per reading, shared by the runs of a batch (they
    all have the seed ``noise_seed``, so each run gets the noise a single run would).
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
    model : LinkModel
        The simulated plant's model (``settings.simulated_model()``), ``n`` states.
    k : int
        Sample index; time is ``k * dt``.
    state : ndarray, shape (n,)
        True state of the model (for the lumped link ``[theta, alpha, theta_dot, alpha_dot]``).
    values : tuple of float
        The same state as ``n`` floats (what :meth:`step` advances).
    joints : tuple of float
        ``[theta, alpha, theta_dot, alpha_dot]`` of the state (``joint_map @ x``): what the rig
        reports on ``flm/joint_states`` and the interlock watches. The lumped model's ``values``.
    rejected_commands : int
        Non-finite commands refused (0 V applied instead).
    saturated_samples : int
        Samples in which the amplifier clamped the command.
    interlock_latched : bool
        True once ``|alpha|`` passed ``deflection_limit``; cleared by :meth:`reset`.
    """

    def __init__(self, settings: PlantSettings, dt: float) -> None:
        self.settings = settings
        self.model = model = settings.simulated_model()
        self.stepper = ZeroOrderHoldStepper(model, dt, settings.disturbance)
        self.dt = self.stepper.dt
        self._period_ns = round(self.dt * 1e9)
        self._no_increment = (0.0,) * model.n_states
        self._block: list = []
        self._block_start = 0
        self._joints_are_states = model.states_are_joints
        self._gauge_reads_alpha = model.gauge_reads_alpha
        # the output maps on floats, summed as BatchPlant sums them on arrays (ordered_dot)
        self._dot = ordered_dot(model.n_states)
        self._joints_of = ordered_rows(4, model.n_states, nonzero=tuple(
            tuple(int(j) for j in np.flatnonzero(row)) for row in model.joint_map))
        self._joint_entries = tuple(model.joint_map.ravel().tolist())
        self._gauge_row = tuple(model.gauge_row.tolist())
        self.reset()

    @property
    def t(self) -> float:
        """Simulated time of the current state (s), on the node's integer-nanosecond grid."""
        return (self.k * self._period_ns) * 1e-9

    @property
    def state(self) -> np.ndarray:
        """True state of the model, shape (n,) (a new array; assign to set it)."""
        return np.array(self.values)

    @state.setter
    def state(self, value) -> None:
        self._set_values(tuple(np.asarray(value, dtype=float).tolist()))

    def _set_values(self, values: tuple) -> None:
        self.values = values
        self.joints = values if self._joints_are_states else self._read_joints(values)

    def _read_joints(self, values: tuple) -> tuple:
        return self._joints_of(self._joint_entries, values)

    def reset(self) -> None:
        """Return to the initial state at t = 0; clear the interlock and counters; re-seed noise."""
        self.k = 0
        if self._joints_are_states:
            self._set_values(tuple(float(v) for v in self.settings.initial_state))
        else:
            self._set_values(tuple(self.model.initial_state(self.settings.initial_state).tolist()))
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
        ``n`` floats or an array.
        """
        applied = self.condition(command)
        self.applied_voltage = applied
        if increment is None:
            increment = self._own_increment()
        elif type(increment) is np.ndarray:
            increment = increment.tolist()
        self.values = values = self.stepper.step_values(self.values, applied, increment)
        self.joints = joints = values if self._joints_are_states else self._read_joints(values)
        self.k += 1
        latched = interlock(SCALAR, joints[1], self.settings.deflection_limit,
                            self.interlock_latched)
        if latched and not self.interlock_latched:
            self.interlock_latched = True
            self.interlock_trips += 1
        return applied

    def _own_increment(self) -> tuple:
        """The disturbance's increment over sample ``k``, from increments computed a block at a time.

        One sample's :meth:`ZeroOrderHoldStepper.disturbance_increment` took 84 us, against 1.1 us
        for the step itself (2026-12-23; the disturbance cases of ``make run`` looped 25 % slower);
        a block of :data:`_INCREMENT_BLOCK` takes 0.39 ms, 0.4 us a sample. The rows are the same
        numbers as one sample's (the times are the same products ``k * period_ns * 1e-9``, and a
        row of :func:`~flm_core.stepper.disturbance_increments` does not depend on the others).
        """
        if self.stepper.disturbance is None:
            return self._no_increment
        k = self.k
        offset = k - self._block_start
        if not 0 <= offset < len(self._block):
            samples = np.arange(k, k + _INCREMENT_BLOCK, dtype=np.int64)
            self._block = self.stepper.disturbance_increment((samples * self._period_ns) * 1e-9).tolist()
            self._block_start, offset = k, 0
        return self._block[offset]

    def gauge_raw(self) -> float:
        """The strain gauge's reading of the current state before gain, quantisation and noise
        (``gauge_row . x``).
        """
        if self._gauge_reads_alpha:
            return self.joints[1]
        return self._dot(self._gauge_row, self.values)

    def measure(self) -> SensorReading:
        """Read the encoder and the strain gauge at the current state."""
        return SensorReading(*sensor_readings(SCALAR, self.settings, self.joints[0],
                                              self.gauge_raw(), self._rng))


def _stacked(matrices) -> np.ndarray:
    """Per-run matrices (R, rows, cols) as ``(rows, cols, R)``, the runs last and contiguous."""
    return np.ascontiguousarray(np.transpose(np.asarray(matrices, dtype=float), (1, 2, 0)))


class BatchPlant:
    """``R`` rigs stepped together: :class:`FlexibleLinkPlant`'s rules on arrays over runs.

    Parameters
    ----------
    settings : PlantSettings
        Initial state, disturbance, amplifier, interlock and link model, shared by all runs
        (sensors are not simulated unless :meth:`measure` is called).
    parameters : sequence of FlexibleLinkParameters or LinkModel
        The simulated plant of each run: physical parameters (their model is
        ``settings.link_model`` of them) or models, all with the same number of states.
    dt : float
        Sample time (s).

    Attributes
    ----------
    models : list of LinkModel
    phi : ndarray, shape (R, n, n)
    gamma : ndarray, shape (R, n)
    psi : ndarray, shape (R, n, 9)
        Per-run ZOH maps (:func:`~flm_core.stepper.zoh_matrices`); slice ``i`` equals
        ``ZeroOrderHoldStepper(models[i], dt, settings.disturbance)`` bit for bit.
    state : ndarray, shape (n, R)
        True states, one column per run (rows contiguous for the loop).
    joints : ndarray, shape (4, R)
        ``[theta, alpha, theta_dot, alpha_dot]`` of each run (``state`` itself for the lumped
        model).
    latched : ndarray of bool, shape (R,)
        Interlock of each run.
    applied_voltage : ndarray, shape (R,)
        Voltage applied over the last sample.
    matvec : str
        ``'pairs'``: the summation order of :func:`~flm_core.stepper.zoh_map` (four states), or
        ``'halving'``: that of :func:`~flm_core.stepper.zoh_map_n`.
    """

    matvec = 'pairs'

    def __init__(self, settings: PlantSettings, parameters, dt: float) -> None:
        runs = len(parameters)
        if runs < 1:
            raise ValueError('a batch needs at least one run')
        self.settings = settings
        self.runs = runs
        self.dt = float(dt)
        self.models = [p if isinstance(p, LinkModel) else settings.link_model(p) for p in parameters]
        self.phi, self.gamma, self.psi = zoh_matrices(self.models, self.dt, settings.disturbance)
        n = self.phi.shape[1]
        self._gamma = np.ascontiguousarray(self.gamma.T)
        # p_j of zoh_map / zoh_map_n: column j of every run's phi, shape (n, R)
        self._coefficients = tuple(np.ascontiguousarray(self.phi[:, :, j].T) for j in range(n))
        self._map = zoh_map
        if n != 4:
            self.matvec, self._map = 'halving', zoh_map_n
        self._joints_are_states = all(m.states_are_joints for m in self.models)
        self._gauge_reads_alpha = all(m.gauge_reads_alpha for m in self.models)
        self._joint_matrix = _stacked([m.joint_map for m in self.models])          # (4, n, R)
        self._gauge_matrix = _stacked([m.gauge_row[None, :] for m in self.models])  # (1, n, R)
        self._lift = _stacked([m.lift for m in self.models])                       # (n, 4, R)
        self.reset()

    def _read_joints(self) -> None:
        self.joints = (self.state if self._joints_are_states
                       else ordered_matvec(self._joint_matrix, self.state))

    def reset(self) -> None:
        """Every run back to the initial state, interlocks cleared."""
        initial = np.asarray(self.settings.initial_state, dtype=float)
        if self._joints_are_states:
            self.state = np.repeat(initial[:, None], self.runs, axis=1)
        else:
            self.state = np.ascontiguousarray(ordered_matvec(self._lift, initial[:, None]))
        self._read_joints()
        self.latched = np.zeros(self.runs, dtype=bool)
        self.applied_voltage = np.zeros(self.runs)
        self._rng = np.random.default_rng(self.settings.noise_seed)

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Encoder angles and gauge deflections of every run, shapes (R,) (:func:`sensor_readings`)."""
        gauge = (self.joints[1] if self._gauge_reads_alpha
                 else ordered_matvec(self._gauge_matrix, self.state)[0])
        return sensor_readings(ARRAY, self.settings, self.joints[0], gauge, self._rng)

    def step(self, command: np.ndarray, increment: np.ndarray | None = None) -> np.ndarray:
        """Apply each run's command through its amplifier for one sample; return the volts."""
        s = self.settings
        applied, _, _ = amplifier_output(ARRAY, command, s.voltage_limit, self.latched)
        self.state = self._map(self._coefficients, self._gamma, self.state, applied,
                               0.0 if increment is None else increment)
        self._read_joints()
        self.latched = interlock(ARRAY, self.joints[1], s.deflection_limit, self.latched)
        self.applied_voltage = applied
        return applied
