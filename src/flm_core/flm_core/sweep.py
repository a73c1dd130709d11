r"""Robustness sweeps: many plants with perturbed physical parameters, simulated at once.

:func:`sweep` draws ``N`` plants whose model parameters (every Table 1 parameter that enters
eqs 12-15) are uniform within :math:`\pm u` of nominal, keeps the controller on the nominal model,
and simulates all ``N`` closed loops together (:func:`simulate_batch`): the state is an array over
runs, each run has its own :math:`\Phi, \Gamma, \Psi` from one batched matrix exponential
(:class:`~flm_core.plant.BatchPlant`), and the controller is the one of ``flm sim`` and the nodes,
:mod:`flm_core.laws` built with ``runs=R``, its gains shared or per run (``gains=``, what
``flm tune`` searches over). The Python loop is over samples only; every operation inside it
works on all runs.

Bit for bit
-----------
Run ``i`` of a batch is *the same computation* as :func:`flm_core.simulation.simulate` with run
``i``'s parameters and gains, to the last bit, and the tests check it. Nothing less would do: the
power law :math:`|s|^p` is not Lipschitz at :math:`s = 0`, so in the sliding regime the closed loop
amplifies a one-ulp difference in the state to about 1e-8 rad (1e-5 rad with the disturbance on);
two computations that differ only in rounding agree in their metrics to about 1e-10 but not in
their trajectories. That holds by construction: the law, the amplifier and the ZOH map are one
set of expressions evaluated on floats or on arrays (:mod:`flm_core.backend`), and the
disturbance increments come from :func:`~flm_core.stepper.disturbance_increments`, whose order
does not depend on how many samples are computed at once.

This module has no rclpy import.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from flm_core.errors import FlmParameterError
from flm_core.laws import CONTROLLER_KINDS, PER_RUN_GAINS, make_controller, per_run_gains
from flm_core.metrics import METRIC_NAMES
from flm_core.model import PHYSICAL_SPECS, UNCERTAINTY_SPECS, FlexibleLinkParameters
from flm_core.observers import make_observer
from flm_core.plant import BatchPlant, PlantSettings
from flm_core.simulation import resolve_run
from flm_core.stepper import disturbance_increments

__all__ = [
    'MODEL_PARAMETERS',
    'MAX_UNCERTAINTY',
    'PER_RUN_GAINS',
    'per_run_gains',
    'factor_bounds',
    'draw_factors',
    'BatchResult',
    'simulate_batch',
    'SweepResult',
    'distribution',
    'sweep',
]

#: Table 1 parameters that enter the model (link mass and length do not).
MODEL_PARAMETERS = ('j_eq', 'j_link', 'b_eq', 'eta_g', 'eta_m', 'k_g', 'k_t', 'k_m', 'r_m', 'k_stiff')

#: Largest relative uncertainty :func:`draw_factors` accepts (0.9: every parameter stays > 0).
MAX_UNCERTAINTY = 0.9

#: Samples per block of the batch loop: buffers of BLOCK_ELEMENTS / runs samples over all runs.
_BLOCK_ELEMENTS = 262_144

# --------------------------------------------------------------------------------------- draws
def factor_bounds(uncertainty: float, names: Sequence[str] = MODEL_PARAMETERS,
                  nominal: FlexibleLinkParameters | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-parameter range of the scale factors, ``[1 - u, 1 + u]`` within the physical range.

    A factor is also kept inside the parameter's allowed range (an efficiency cannot exceed 1, so
    ``eta_g = 0.9`` with ``u = 0.2`` is drawn within ``[0.72, 1.0]``, not up to 1.08).

    Parameters
    ----------
    uncertainty : float
        Relative half-width ``u``, in ``[0, MAX_UNCERTAINTY]``.
    names : sequence of str
        Physical parameter names (see :data:`flm_core.model.PHYSICAL_SPECS`).
    nominal : FlexibleLinkParameters, optional
        Nominal values; Table 1 by default.

    Returns
    -------
    low, high : ndarray, shape (len(names),)

    Raises
    ------
    FlmParameterError
        If ``uncertainty`` is out of range or a name is unknown.
    """
    u = _check_uncertainty(uncertainty)
    nominal = nominal or FlexibleLinkParameters()
    low, high = [], []
    for name in names:
        spec = PHYSICAL_SPECS[name]
        factor_spec = UNCERTAINTY_SPECS[f'uncertainty.{name}']
        value = getattr(nominal, name)
        lo = max(1.0 - u, factor_spec.low)
        hi = min(1.0 + u, factor_spec.high)
        if spec.high is not None:
            # a hair below the limit so that value * factor cannot round above it
            hi = min(hi, spec.high / value * (1.0 - 1e-12))
        if spec.low is not None:
            lo = max(lo, spec.low / value * (1.0 + 1e-12))
        low.append(lo)
        high.append(max(lo, hi))
    return np.array(low), np.array(high)


def draw_factors(runs: int, uncertainty: float, seed: int = 0,
                 names: Sequence[str] = MODEL_PARAMETERS,
                 nominal: FlexibleLinkParameters | None = None) -> np.ndarray:
    """Draw scale factors, uniform within :func:`factor_bounds`, one row per run.

    Row ``i`` depends only on ``seed`` and ``i``: the first rows of a larger draw are a smaller
    draw, so run 17 of ``--runs 1000`` is run 17 of ``--runs 20``.

    Returns
    -------
    ndarray, shape (runs, len(names))

    Raises
    ------
    FlmParameterError
        If ``runs < 1``, ``seed < 0`` or ``uncertainty`` is out of range.
    """
    if isinstance(runs, bool) or not isinstance(runs, (int, np.integer)) or runs < 1:
        raise FlmParameterError(f'runs = {runs!r} must be an integer >= 1')
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise FlmParameterError(f'seed = {seed!r} must be an integer >= 0')
    low, high = factor_bounds(uncertainty, names, nominal)
    unit = np.random.default_rng(int(seed)).random((int(runs), len(names)))
    return low + (high - low) * unit


def _check_uncertainty(uncertainty) -> float:
    if (isinstance(uncertainty, bool) or not isinstance(uncertainty, (int, float, np.floating))
            or not 0.0 <= float(uncertainty) <= MAX_UNCERTAINTY):
        raise FlmParameterError(
            f'uncertainty = {uncertainty!r} must be a number in [0, {MAX_UNCERTAINTY:g}]')
    return float(uncertainty)


# ------------------------------------------------------------------------------ batch simulation
@dataclass
class BatchResult:
    """Outcome of :func:`simulate_batch`: metrics per run, and trajectories if recorded.

    Attributes
    ----------
    controller : str
    names : tuple of str
        The perturbed parameters, the columns of ``factors`` and ``parameters``.
    factors : ndarray, shape (R, P)
        Scale factors of each run.
    parameters : ndarray, shape (R, P)
        The simulated plant's parameter values of each run.
    metrics : dict of str to ndarray, shape (R,)
        :data:`flm_core.metrics.METRIC_NAMES` per run.
    final_state : ndarray, shape (R, 4)
        Joint coordinates ``[theta, alpha, theta_dot, alpha_dot]`` at ``t_N``.
    settings : dict
        The resolved settings shared by all runs.
    matvec : str
        The ``phi @ x`` grouping used (see :class:`BatchPlant`).
    time : ndarray, shape (N,) or None
    states : ndarray, shape (R, N, 4) or None
        Joint coordinates of each run at ``t_k`` (as :attr:`SimulationResult.states`).
    voltage, command, error, sliding : ndarray, shape (R, N) or None
        Recorded only with ``record=True`` (memory grows with runs x samples).
    """

    controller: str
    names: tuple
    factors: np.ndarray
    parameters: np.ndarray
    metrics: dict
    final_state: np.ndarray
    settings: dict = field(default_factory=dict)
    matvec: str = ''
    time: np.ndarray | None = None
    states: np.ndarray | None = None
    voltage: np.ndarray | None = None
    command: np.ndarray | None = None
    error: np.ndarray | None = None
    sliding: np.ndarray | None = None
    gains: dict = field(default_factory=dict)


def simulate_batch(controller: str, factors, settings: Mapping[str, object] | None = None,
                   names: Sequence[str] = MODEL_PARAMETERS, record: bool = False,
                   gains: Mapping[str, object] | None = None,
                   progress: Callable[[str, int, int], None] | None = None) -> BatchResult:
    """Simulate one closed loop per row of ``factors``, all runs at once.

    Run ``i`` is ``simulate(controller, {**settings, 'uncertainty.<name>': factors[i, j], ...})``
    bit for bit (module docstring); its metrics agree to rounding of the sums (~1e-15).

    Parameters
    ----------
    controller : {'csmc', 'ismc', 'dcsmc', 'dismc'}
        The law, on the nominal model (any ``switching``).
    factors : array_like, shape (R, P)
        Scale factor of each of ``names`` for each run.
    settings : mapping, optional
        Settings shared by all runs (as for ``simulate``), ``feedback='observer'`` included: the
        sensors and the observer (:mod:`flm_core.observers`, on the nominal model) are batched too.
    names : sequence of str
        Physical parameters the factors scale.
    record : bool
        Keep the trajectories (``R x N`` values per signal).
    gains : mapping of str to array_like, shape (R,), optional
        Controller parameters that differ per run (:data:`~flm_core.laws.PER_RUN_GAINS`:
        switching_gain, lambda, exponent, boundary_layer, super_twisting_gain, voltage_limit, and
        damping.link_frequency, damping.link_damping for dcsmc/dismc, whose surface is then
        designed per run), overriding ``settings``: run ``i`` is ``simulate`` with
        ``settings[name] = gains[name][i]``.
    progress : callable, optional
        ``progress(stage, done, total)`` for the two stages whose cost grows with the runs:
        ``'plants'`` (each run's parameters checked and its plant discretised; ``done`` of
        ``total`` runs, at 0, every 1 % and once the batch plant is built) and ``'samples'`` (all
        runs advance together: at 0, then after each block of samples). What it does has no
        effect on the result.

    Returns
    -------
    BatchResult

    Raises
    ------
    FlmParameterError
        For an invalid setting, factor or per-run gain (naming the run) or an unknown controller.
    ValueError
        If a run's state becomes non-finite.
    """
    if controller not in CONTROLLER_KINDS:
        raise FlmParameterError(
            f"controller {controller!r} cannot be swept; use one of {', '.join(CONTROLLER_KINDS)}")
    factors = np.asarray(factors, dtype=float)
    names = tuple(names)
    if factors.ndim != 2 or factors.shape[1] != len(names) or factors.shape[0] < 1:
        raise FlmParameterError(f'factors have shape {factors.shape}, expected (runs >= 1, {len(names)})')
    values, plant_values, controller_values, sim_values, time = resolve_run(settings)
    rate = sim_values['rate']
    steps = time.shape[0]
    dt = round(1e9 / rate) * 1e-9  # the sample grid of simulate(): integer nanoseconds

    base = PlantSettings.from_mapping(plant_values)
    base_factors = {name: plant_values[name] for name in UNCERTAINTY_SPECS.defaults()
                    if plant_values[name] != 1.0}
    parameters = []
    every = max(1, factors.shape[0] // 100)
    if progress is not None:
        progress('plants', 0, factors.shape[0])
    for index, row in enumerate(factors.tolist()):
        if progress is not None and index and index % every == 0:
            progress('plants', index, factors.shape[0])
        run_factors = dict(base_factors)
        for name, factor in zip(names, row):
            key = f'uncertainty.{name}'
            if key not in UNCERTAINTY_SPECS:
                raise FlmParameterError(f"'{name}' is not a physical parameter")
            if factor != 1.0:
                run_factors[key] = factor
            else:
                run_factors.pop(key, None)
        parameters.append(base.nominal.scaled(run_factors))
    runs = len(parameters)
    plant = BatchPlant(base, parameters, dt)
    if progress is not None:
        progress('plants', runs, runs)
    run_gains = per_run_gains(gains, runs, controller)
    law = make_controller(controller, controller_values, runs=runs, gains=run_gains)
    observer = (make_observer(controller_values, law.nominal, dt, runs=runs)
                if sim_values['feedback'] == 'observer' else None)

    disturbance = base.disturbance
    exogenous = disturbance.exogenous(time) if disturbance is not None else None
    block = max(1, min(steps, _BLOCK_ELEMENTS // runs))
    err_buf = np.empty((block, runs))
    volt_buf = np.empty((block, runs))
    alpha_buf = np.empty((block, runs))
    sums = {'e2': np.zeros(runs), 'v2': np.zeros(runs), 'dv': np.zeros(runs)}
    peaks = {'e': np.zeros(runs), 'v': np.zeros(runs), 'alpha': np.zeros(runs)}
    recorded = _Recorder(steps, runs) if record else None
    times = time.tolist()
    # A run that diverges to inf/NaN is reported once, at the end of its block, not warned per sample.
    with np.errstate(invalid='ignore', over='ignore'):
        _run_blocks(plant, law, observer, times, steps, block, exogenous,
                    (err_buf, volt_buf, alpha_buf), sums, peaks, recorded, progress)

    horizon = (time[-1] - time[0]) + (time[1] - time[0] if steps > 1 else 0.0)
    metrics = {
        'rms_error': np.sqrt(sums['e2'] / steps),
        'max_abs_error': peaks['e'],
        'peak_voltage': peaks['v'],
        'peak_deflection': peaks['alpha'],
        'rms_voltage': np.sqrt(sums['v2'] / steps),
        'chattering': sums['dv'] / horizon if steps > 1 else np.zeros(runs),
    }
    assert set(metrics) == set(METRIC_NAMES)
    values_array = np.array([[getattr(p, name) for name in names] for p in parameters])
    result = BatchResult(controller, names, factors, values_array, metrics,
                         np.ascontiguousarray(plant.joints.T), settings=values, matvec=plant.matvec,
                         gains=run_gains)
    if recorded is not None:
        recorded.finish(result, time)
    return result


def _run_blocks(plant, law, observer, times, steps, block, exogenous, buffers, sums, peaks,
                recorded, progress=None) -> None:
    """The sample loop of :func:`simulate_batch`, block by block, accumulating the metrics."""
    err_buf, volt_buf, alpha_buf = buffers
    disturbance = exogenous is not None
    last_voltage = None
    if progress is not None:
        progress('samples', 0, steps)
    for start in range(0, steps, block):
        stop = min(steps, start + block)
        increments = (disturbance_increments(plant.psi, exogenous[start:stop])
                      if disturbance else None)
        for j in range(stop - start):
            x = plant.joints
            alpha_buf[j] = x[1]
            if observer is None:
                seen = x
            else:   # what simulate() does with feedback='observer', on every run at once
                seen = observer.step(np.stack(plant.measure(), axis=-1),
                                     plant.applied_voltage).state.T
            voltage, _, _, s, _, _, ref = law.step(times[start + j], seen[0], seen[1], seen[2],
                                                   seen[3])
            error = x[0] - ref[0]
            err_buf[j] = error
            applied = plant.step(voltage, increments[j] if increments is not None else None)
            volt_buf[j] = applied
            if recorded is not None:
                recorded.add(start + j, x, voltage, applied, error, s)
        n = stop - start
        e, v, al = err_buf[:n], volt_buf[:n], alpha_buf[:n]
        sums['e2'] += np.einsum('kr,kr->r', e, e)
        sums['v2'] += np.einsum('kr,kr->r', v, v)
        sums['dv'] += np.abs(np.diff(v, axis=0)).sum(axis=0)
        if last_voltage is not None:
            sums['dv'] += np.abs(v[0] - last_voltage)
        last_voltage = v[n - 1].copy()
        np.maximum(peaks['e'], np.abs(e).max(axis=0), out=peaks['e'])
        np.maximum(peaks['v'], np.abs(v).max(axis=0), out=peaks['v'])
        np.maximum(peaks['alpha'], np.abs(al).max(axis=0), out=peaks['alpha'])
        finite = np.all(np.isfinite(plant.state), axis=0)
        if observer is not None:
            finite &= np.all(np.isfinite(observer.snapshot()), axis=-1)
        if not np.all(finite):
            bad = np.flatnonzero(~finite)
            raise ValueError(f'the state of run(s) {bad[:10].tolist()} became non-finite')
        if progress is not None:
            progress('samples', stop, steps)


class _Recorder:
    """Trajectory storage for ``record=True``."""

    def __init__(self, steps: int, runs: int) -> None:
        self.states = np.empty((steps, 4, runs))
        self.command = np.empty((steps, runs))
        self.voltage = np.empty((steps, runs))
        self.error = np.empty((steps, runs))
        self.sliding = np.empty((steps, runs))

    def add(self, k, x, command, applied, error, sliding) -> None:
        self.states[k] = x
        self.command[k] = command
        self.voltage[k] = applied
        self.error[k] = error
        self.sliding[k] = sliding

    def finish(self, result: BatchResult, time: np.ndarray) -> None:
        result.time = time
        result.states = np.ascontiguousarray(np.transpose(self.states, (2, 0, 1)))
        result.command = np.ascontiguousarray(self.command.T)
        result.voltage = np.ascontiguousarray(self.voltage.T)
        result.error = np.ascontiguousarray(self.error.T)
        result.sliding = np.ascontiguousarray(self.sliding.T)


# ----------------------------------------------------------------------------------- the sweep
def distribution(values) -> dict[str, float]:
    """``mean``, ``p50``, ``p95`` and ``max`` of a sample (percentiles linearly interpolated)."""
    values = np.asarray(values, dtype=float)
    return {'mean': float(values.mean()), 'p50': float(np.percentile(values, 50)),
            'p95': float(np.percentile(values, 95)), 'max': float(values.max())}


@dataclass
class SweepResult:
    """Outcome of :func:`sweep`.

    Attributes
    ----------
    batch : BatchResult
        Every run's factors, parameters and metrics.
    uncertainty : float
    seed : int
    summary : dict of str to dict
        :func:`distribution` of each metric over the runs.
    worst : int
        Index of the run with the largest ``rms_error``.
    """

    batch: BatchResult
    uncertainty: float
    seed: int
    summary: dict
    worst: int

    def worst_parameters(self) -> dict[str, dict[str, float]]:
        """``{name: {'value': v, 'factor': f}}`` of the worst run."""
        b = self.batch
        return {name: {'value': float(b.parameters[self.worst, j]),
                       'factor': float(b.factors[self.worst, j])}
                for j, name in enumerate(b.names)}


def sweep(controller: str = 'ismc', runs: int = 100, uncertainty: float = 0.2, seed: int = 0,
          settings: Mapping[str, object] | None = None,
          names: Sequence[str] = MODEL_PARAMETERS,
          progress: Callable[[str, int, int], None] | None = None) -> SweepResult:
    """Draw ``runs`` plants within ``+/- uncertainty`` of nominal and simulate them at once.

    Parameters
    ----------
    controller : {'csmc', 'ismc', 'dcsmc', 'dismc'}
        The law, designed on the nominal model.
    runs : int
        Number of plants, >= 1.
    uncertainty : float
        Relative half-width of the uniform draws, in ``[0, 0.9]``.
    seed : int
        Seed of the draws (same seed, same plants).
    settings : mapping, optional
        Shared settings (gains, disturbance, duration, ...); ``uncertainty.*`` is drawn here and
        cannot be given.
    names : sequence of str
        Parameters to perturb, :data:`MODEL_PARAMETERS` by default.
    progress : callable, optional
        ``progress(stage, done, total)`` as for :func:`simulate_batch` (``flm sweep``'s estimates
        and bar).

    Returns
    -------
    SweepResult

    Raises
    ------
    FlmParameterError
        For invalid arguments or settings.
    """
    settings = dict(settings or {})
    drawn = [key for key in settings if key.startswith('uncertainty.')]
    if drawn:
        raise FlmParameterError(f'{drawn[0]} is drawn by the sweep; set the spread with uncertainty')
    factors = draw_factors(runs, uncertainty, seed, names)
    batch = simulate_batch(controller, factors, settings, names, progress=progress)
    summary = {name: distribution(values) for name, values in batch.metrics.items()}
    worst = int(np.argmax(batch.metrics['rms_error']))
    return SweepResult(batch, float(uncertainty), int(seed), summary, worst)
