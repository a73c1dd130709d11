"""Offline closed-loop simulation: plant, controller and reference, no ROS and no wall clock.

The loop is the same sampled-data loop the ROS nodes run in lockstep: at sample ``k`` the
controller sees the state at ``t_k = k / rate`` and returns ``u_k``; the plant integrates exactly
over ``[t_k, t_k+1)`` with ``u_k`` held. The result holds samples ``k = 0 .. N-1`` with
``N = round(duration * rate)``, i.e. the horizon ``[0, duration)``, and the final state at
``t_N = duration`` separately.

The loop runs the law's :meth:`~flm_core.laws.SlidingModeController.step` and the rig's
:meth:`~flm_core.plant.FlexibleLinkPlant.step` on Python floats: the same definitions the nodes run
(through ``update``) and, on arrays, ``flm sweep``. No copy of either is kept here.

This module has no rclpy import.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from flm_core.damping import DAMPING_SPECS
from flm_core.errors import FlmParameterError
from flm_core.laws import CONTROLLER_SPECS, DAMPED_KINDS, make_controller
from flm_core.metrics import compute_metrics
from flm_core.model import PHYSICAL_SPECS
from flm_core.observers import OBSERVER_SPECS, make_observer
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.plant import FlexibleLinkPlant, make_plant, plant_specs
from flm_core.references import REFERENCE_SPECS
from flm_core.stepper import disturbance_increments

__all__ = [
    'ResolvedRun',
    'resolve_run',
    'node_parameters',
    'SIMULATION_SPECS',
    'PAPER_CASES',
    'SimulationResult',
    'all_specs',
    'split_settings',
    'simulate',
]

SIMULATION_SPECS = SpecTable([
    ParameterSpec('rate', 1000.0, 'control and plant sample rate (Hz)', 1.0, 1.0e5),
    ParameterSpec('duration', 30.0, 'simulated horizon (s)', 1e-3, 1.0e5),
    ParameterSpec('feedback', 'true_state',
                  'state the controller sees: true_state, or observer (fed by the sensors and the '
                  'applied voltage each sample, observer.* settings)', choices=('true_state', 'observer')),
])

#: The paper's four cases of Table 3 with the printed RMS errors (rad).
PAPER_CASES = (
    ('csmc', False, 0.0099),
    ('csmc', True, 0.0129),
    ('ismc', False, 0.0082),
    ('ismc', True, 0.0098),
)

#: Settings that belong to the plant but share a name with the controller's nominal model.
_PLANT_ONLY_PREFIXES = ('uncertainty.', 'disturbance.', 'encoder.', 'strain_gauge.', 'amplifier.')


def all_specs(preset: str = 'paper') -> SpecTable:
    """Every name ``flm sim --set`` accepts: plant, controller, reference and simulation.

    The physical parameters (``j_eq``, ...) are shared: they set the nominal model of the
    controller and the plant alike; ``uncertainty.*`` makes the simulated plant differ.
    """
    plant = plant_specs(preset)
    extra = [s for s in CONTROLLER_SPECS if s.name not in plant]
    return plant + SpecTable(extra) + DAMPING_SPECS + OBSERVER_SPECS + REFERENCE_SPECS + SIMULATION_SPECS


def split_settings(values: Mapping[str, object]) -> tuple[dict, dict, dict]:
    """Split resolved settings into ``(plant, controller, simulation)`` mappings.

    ``damping.*`` and ``observer.*`` settings go with the controller.
    """
    plant_names = set(plant_specs(values.get('preset', 'paper')).defaults())
    controller_names = (set(CONTROLLER_SPECS.defaults()) | set(REFERENCE_SPECS.defaults())
                        | set(DAMPING_SPECS.defaults()) | set(OBSERVER_SPECS.defaults()))
    sim_names = set(SIMULATION_SPECS.defaults())
    plant = {k: v for k, v in values.items() if k in plant_names}
    controller = {k: v for k, v in values.items() if k in controller_names}
    sim = {k: v for k, v in values.items() if k in sim_names}
    return plant, controller, sim


@dataclass
class SimulationResult:
    """Samples of one closed-loop run over ``[0, duration)``.

    Attributes
    ----------
    time : ndarray, shape (N,)
        ``t_k`` (s).
    states : ndarray, shape (N, 4)
        True joint coordinates ``[theta, alpha, theta_dot, alpha_dot]`` at ``t_k``
        (:attr:`~flm_core.plant.FlexibleLinkPlant.joints`).
    voltage : ndarray, shape (N,)
        Voltage applied over ``[t_k, t_k+1)`` (after the amplifier).
    command : ndarray, shape (N,)
        Voltage the controller commanded.
    reference : ndarray, shape (N, 3)
        ``y_d, y_d_dot, y_d_ddot``.
    error : ndarray, shape (N,)
        ``theta - y_d``.
    sliding : ndarray, shape (N,)
        Sliding variable.
    final_state : ndarray, shape (4,)
        Joint coordinates at ``t_N``.
    metrics : dict
        See :data:`flm_core.metrics.METRIC_NAMES`.
    settings : dict
        Every setting used.
    estimates : ndarray, shape (N, 4), or None
        The observer's estimate the controller saw at ``t_k`` (``feedback='observer'`` only).
    model_states : ndarray, shape (N, n), or None
        The plant model's own state at ``t_k``; ``states`` itself when the model's state is the
        joint coordinates (the lumped link).
    """

    controller: str
    time: np.ndarray
    states: np.ndarray
    voltage: np.ndarray
    command: np.ndarray
    reference: np.ndarray
    error: np.ndarray
    sliding: np.ndarray
    final_state: np.ndarray
    settings: dict = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    estimates: np.ndarray | None = None
    model_states: np.ndarray | None = None


class ResolvedRun(NamedTuple):
    """What :func:`resolve_run` returns."""

    values: dict
    plant_values: dict
    controller_values: dict
    sim_values: dict
    time: np.ndarray


def resolve_run(settings: Mapping[str, object] | None) -> ResolvedRun:
    """Settings of one run resolved against the preset's defaults, split by owner, and its times.

    Returns
    -------
    ResolvedRun
        ``values`` every setting resolved; ``plant_values``, ``controller_values``,
        ``sim_values`` as :func:`split_settings` splits them; ``time``, shape (N,):
        ``t_k = k * period`` for ``k < N = round(duration * rate)``, on the integer-nanosecond
        grid of the plant node's stamps, so that a lockstep run over ROS computes bit-for-bit the
        same samples (the power law ``|s|^p`` is not Lipschitz at ``s = 0`` and would amplify a
        1e-16 difference in ``t``).

    Raises
    ------
    FlmParameterError
        For an invalid setting, or a duration shorter than one sample.
    """
    settings = dict(settings or {})
    values = all_specs(settings.get('preset', 'paper')).resolve(settings)
    plant_values, controller_values, sim_values = split_settings(values)
    rate = sim_values['rate']
    steps = int(round(sim_values['duration'] * rate))
    if steps < 1:
        raise FlmParameterError(
            f"parameter 'duration' = {sim_values['duration']!r} is shorter than one sample at "
            f'{rate:g} Hz')
    period_ns = round(1e9 / rate)
    time = (np.arange(steps, dtype=np.int64) * period_ns) * 1e-9
    return ResolvedRun(values, plant_values, controller_values, sim_values, time)


def simulate(controller: str = 'ismc', settings: Mapping[str, object] | None = None,
             ) -> SimulationResult:
    """Simulate one closed-loop run.

    Parameters
    ----------
    controller : {'csmc', 'ismc', 'dcsmc', 'dismc'}
        The law.
    settings : mapping, optional
        Overrides of :func:`all_specs` names, e.g. ``{'disturbance.enabled': True,
        'switching_gain': 8.0, 'duration': 10.0}``.

    Returns
    -------
    SimulationResult

    Raises
    ------
    FlmParameterError
        For an unknown name or an invalid value.
    """
    values, plant_values, controller_values, sim_values, time = resolve_run(settings)
    steps = time.shape[0]
    period_ns = round(1e9 / sim_values['rate'])
    plant = make_plant(plant_values, period_ns * 1e-9)
    law = make_controller(controller, controller_values)
    observer = None
    estimates = None
    if sim_values['feedback'] == 'observer':
        observer = make_observer(controller_values, law.nominal, plant.dt)
        estimates = np.empty((steps, 4))

    # Disturbance increments for every sample at once: the loop then only does the state product.
    # Summed in a fixed order (flm sweep's batch must reproduce them; BLAS's order depends on N).
    disturbance = plant.settings.disturbance
    increments = ([(0.0,) * plant.model.n_states] * steps if disturbance is None else
                  disturbance_increments(plant.stepper.psi, disturbance.exogenous(time)).tolist())
    rows = []
    append = rows.append
    step_law, step_plant = law.step, plant.step
    model_rows = None
    if not plant.model.states_are_joints:
        # the model's own state is recorded by the step, so that the lumped loop carries no cost
        model_rows = []

        def step_plant(voltage, increment, _step=plant.step, _keep=model_rows.append):
            _keep(plant.values)
            return _step(voltage, increment)
    if observer is None:
        for t, increment in zip(time.tolist(), increments):
            x = plant.joints
            voltage, _, _, s, _, _, ref = step_law(t, *x)
            append((*x, voltage, step_plant(voltage, increment), *ref, s))
    else:
        for k, (t, increment) in enumerate(zip(time.tolist(), increments)):
            x = plant.joints
            reading = plant.measure()
            seen = observer.update((reading.encoder_angle, reading.gauge_deflection),
                                   plant.applied_voltage).state
            estimates[k] = seen
            out = law.update(t, seen)
            append((*x, out.voltage, step_plant(out.voltage, increment), *out.reference, out.sliding))
    table = np.array(rows, dtype=float).reshape(steps, 10)
    states = np.ascontiguousarray(table[:, 0:4])
    model_states = (states if model_rows is None
                    else np.array(model_rows, dtype=float).reshape(steps, plant.model.n_states))
    _check_finite(states, plant)
    command, voltage = table[:, 4].copy(), table[:, 5].copy()
    reference = np.ascontiguousarray(table[:, 6:9])
    sliding = table[:, 9].copy()
    error = states[:, 0] - reference[:, 0]
    result = SimulationResult(controller, time, states, voltage, command, reference, error,
                              sliding, np.array(plant.joints), settings=values, estimates=estimates,
                              model_states=model_states)
    result.metrics = compute_metrics(time, error, voltage, states[:, 1])
    return result


def _check_finite(states: np.ndarray, plant: FlexibleLinkPlant) -> None:
    """Raise as the law does (``ValueError``) if the simulated state became NaN or infinite.

    ``states`` are the joint coordinates; a non-finite model state reaches them all (a zero of
    the joint map times inf is NaN), so they are what is checked, whatever the model.
    """
    bad = ~np.isfinite(states[:, :3])
    if bad.any():
        first = states[int(np.argmax(bad.any(axis=1)))]
        raise ValueError(f'state {first.tolist()!r} has a non-finite entry')
    if not all(np.isfinite(plant.joints[:3])):
        raise ValueError(f'state {list(plant.joints)!r} has a non-finite entry')


def node_parameters(controller: str, settings: Mapping[str, object] | None = None) -> dict[str, dict]:
    """Every parameter of the nodes that run ``simulate(controller, settings)`` over ROS.

    The settings are resolved against the preset's defaults as :func:`simulate` does and handed
    out by node, so the nodes compute the offline run whatever their own defaults or config files
    say:

    ``plant_node``
        every :func:`~flm_core.plant.plant_specs` setting (preset, sensors, amplifier, the
        physical parameters, ``uncertainty.*``, ``disturbance.*``, ``noise_seed``) and ``rate``;
    ``observer_node`` (``feedback: observer`` only)
        ``observer.*``, the nominal physical parameters (the controller's) and ``rate``;
    ``<controller>_node``
        gains, switching, ``voltage_limit``, nominal model, ``reference.*`` and, for the
        link-damping laws, ``damping.*``.

    Run control (``stop_time``, ``mode``, ``start_paused``, ``command_timeout``) and the topic the
    controller feeds back (``state_topic``, a ROS name) are left to the caller.

    Returns
    -------
    dict
        ``{executable: {parameter: value}}``.

    Raises
    ------
    FlmParameterError
        For an invalid setting.
    """
    settings = dict(settings or {})
    values = all_specs(str(settings.get('preset', 'paper'))).resolve(settings)
    plant_values, controller_values, sim_values = split_settings(values)
    rate = float(sim_values['rate'])
    law = set(CONTROLLER_SPECS.defaults()) | set(REFERENCE_SPECS.defaults())
    if controller in DAMPED_KINDS:
        law |= set(DAMPING_SPECS.defaults())
    plant_names = set(plant_specs(plant_values['preset']).defaults())
    nodes = {'plant_node': {**{k: v for k, v in plant_values.items() if k in plant_names},
                            'rate': rate}}
    if sim_values['feedback'] == 'observer':
        observer = set(OBSERVER_SPECS.defaults()) | set(PHYSICAL_SPECS.defaults())
        nodes['observer_node'] = {**{k: v for k, v in controller_values.items() if k in observer},
                                  'rate': rate}
    nodes[f'{controller}_node'] = {k: v for k, v in controller_values.items() if k in law}
    return nodes
