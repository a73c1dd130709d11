r"""Robustness sweeps: many plants with perturbed physical parameters, simulated at once.

:func:`sweep` draws ``N`` plants whose model parameters (every Table 1 parameter that enters
eqs 12-15) are uniform within :math:`\pm u` of nominal, keeps the controller on the nominal model,
and simulates all ``N`` closed loops together: the state is an array over runs, each run has its own
:math:`\Phi, \Gamma, \Psi` from one batched matrix exponential, and the sliding-mode laws are written
once more over arrays (:class:`BatchConventionalSmc`, :class:`BatchIntegralSmc`). The Python loop is
over samples only; every operation inside it works on all runs.

Bit for bit
-----------
Run ``i`` of a batch is *the same computation* as :func:`flm_core.simulation.simulate` with run
``i``'s parameters, to the last bit, and the tests check it. Nothing less would do: the power law
:math:`|s|^p` is not Lipschitz at :math:`s = 0`, so in the sliding regime the closed loop amplifies a
one-ulp difference in the state to about 1e-8 rad (1e-5 rad with the disturbance on); two
computations that differ only in rounding agree in their metrics to about 1e-10 but not in their
trajectories. Hence:

* every scalar expression of :mod:`flm_core.laws` is evaluated here elementwise in the same
  order (numpy's ``+ - * /``, ``abs``, ``min``/``max`` and ``sqrt`` round exactly like Python's);
* :math:`|s|^p` uses the C library's ``pow`` as Python's ``**`` does (numpy's ``power`` is a SIMD
  approximation that differs in the last bit for a few per cent of inputs);
* :math:`\Phi x` is summed in the grouping numpy's own ``phi @ x`` uses on this machine (found and
  checked on probe vectors when a :class:`BatchPlant` is built; an exact but slower stacked
  ``matmul`` is the fallback), because :class:`~flm_core.plant.FlexibleLinkPlant` steps with
  ``phi @ x``;
* the disturbance increments :math:`\Psi w(t_k)` come from :func:`disturbance_increments`, a fixed
  summation order that does not depend on how many samples are computed at once (BLAS's ``gemm``
  does: its kernel changes with the matrix size), used by ``simulate`` as well.

:func:`fast_closed_loop` is ``simulate``'s inner loop for C-SMC and I-SMC: the same computation as
``law.update`` + ``plant.step`` (tests check it bit for bit against that loop), with the law
inlined on Python floats.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import repeat
from types import SimpleNamespace

import numpy as np
from scipy.linalg import expm

from flm_core.errors import FlmParameterError
from flm_core.laws import (
    GAIN_SPECS,
    ConventionalSmc,
    IntegralSmc,
    SlidingModeController,
    make_controller,
)
from flm_core.metrics import METRIC_NAMES
from flm_core.model import PHYSICAL_SPECS, UNCERTAINTY_SPECS, FlexibleLinkParameters, state_space
from flm_core.plant import FlexibleLinkPlant, PlantSettings

__all__ = [
    'MODEL_PARAMETERS',
    'MAX_UNCERTAINTY',
    'PER_RUN_GAINS',
    'per_run_gains',
    'factor_bounds',
    'draw_factors',
    'disturbance_increments',
    'supports_fast_loop',
    'fast_closed_loop',
    'BatchPlant',
    'BatchSlidingModeController',
    'BatchConventionalSmc',
    'BatchIntegralSmc',
    'make_batch_controller',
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

_BATCH_KINDS = {'csmc': ConventionalSmc, 'ismc': IntegralSmc}

#: Controller parameters that :func:`simulate_batch` accepts per run (``gains=``), with the
#: attribute of :class:`~flm_core.laws.SmcGains` each sets.
PER_RUN_GAINS = {
    'switching_gain': 'switching_gain',
    'lambda': 'lambda_',
    'exponent': 'exponent',
    'boundary_layer': 'boundary_layer',
    'super_twisting_gain': 'super_twisting_gain',
    'voltage_limit': 'voltage_limit',
}


def per_run_gains(gains: Mapping[str, object] | None, runs: int) -> dict[str, np.ndarray]:
    """Validate per-run controller parameters: ``{name: ndarray shape (runs,)}``.

    Parameters
    ----------
    gains : mapping of str to array_like, shape (runs,), or None
        Values of :data:`PER_RUN_GAINS` parameters, one per run.
    runs : int
        Number of runs ``R``.

    Returns
    -------
    dict of str to ndarray
        Float arrays of shape ``(runs,)``, each value checked against its spec.

    Raises
    ------
    FlmParameterError
        For a name that cannot be set per run, a wrong shape, or a value outside its range (the
        message names the parameter, the run and the allowed range).
    """
    out = {}
    for name, values in (gains or {}).items():
        if name not in PER_RUN_GAINS:
            raise FlmParameterError(
                f"parameter {name!r} cannot be set per run; per-run gains are "
                f"{', '.join(PER_RUN_GAINS)}")
        spec = GAIN_SPECS[name]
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
                checked[i] = spec.validate(float(value))
            except FlmParameterError as error:
                raise FlmParameterError(f'run {i}: {error}') from None
        out[name] = checked
    return out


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


# ------------------------------------------------------------------------- disturbance increments
def disturbance_increments(psi: np.ndarray, exogenous: np.ndarray) -> np.ndarray:
    r"""State increments :math:`\Psi w(t_k)` in a fixed summation order.

    ``inc[k, i] = psi[i, j0] w[k, j0] + psi[i, j1] w[k, j1] + ...`` summed left to right over the
    exosystem states ``j`` in ascending order, skipping those whose column of ``psi`` is zero
    (adding an exact zero changes nothing). The result for a sample does not depend on how many
    samples are computed in one call, unlike ``w @ psi.T``.

    Parameters
    ----------
    psi : ndarray, shape (4, 9), or (R, 4, 9) for R runs
        Response to the exosystem state (:attr:`ZeroOrderHoldStepper.psi`).
    exogenous : ndarray, shape (K, 9)
        Exosystem states ``w(t_k)`` (:meth:`SinusoidalDisturbance.exogenous`).

    Returns
    -------
    ndarray, shape (K, 4), or (K, 4, R) for R runs (runs last, like :class:`BatchPlant`'s state)
    """
    psi = np.asarray(psi, dtype=float)
    w = np.asarray(exogenous, dtype=float)
    if psi.ndim == 2:
        columns = psi.T[:, None, :]                 # (9, 1, 4)
        weights = w.T[:, :, None]                   # (9, K, 1)
    else:
        columns = np.transpose(psi, (2, 1, 0))[:, None, :, :]   # (9, 1, 4, R)
        weights = w.T[:, :, None, None]                          # (9, K, 1, 1)
    used = [j for j in range(psi.shape[-1]) if np.any(psi[..., j] != 0.0)]
    shape = (w.shape[0],) + columns.shape[2:]
    if not used:
        return np.zeros(shape)
    out = weights[used[0]] * columns[used[0]]
    for j in used[1:]:
        out += weights[j] * columns[j]
    return out


# ------------------------------------------------------------------------ single-run fast loop
def supports_fast_loop(law) -> bool:
    """True if :func:`fast_closed_loop` computes exactly what ``law.update`` does."""
    return type(law) in (ConventionalSmc, IntegralSmc)


def fast_closed_loop(law: SlidingModeController, plant: FlexibleLinkPlant, time: np.ndarray,
                     increments: np.ndarray) -> tuple[np.ndarray, ...]:
    """Run ``law`` against ``plant`` over the sample times; the loop of ``simulate``, faster.

    The same computation, bit for bit, as calling ``law.update(t_k, plant.state)`` and
    ``plant.step(voltage, increments[k])`` for each sample: the law is written out on Python
    floats (the expressions and their order are those of :mod:`flm_core.laws`), the
    amplifier and interlock rules are those of :meth:`FlexibleLinkPlant.condition` and
    :meth:`FlexibleLinkPlant.step`. ``law`` and ``plant`` are left as that loop leaves them.

    Parameters
    ----------
    law : ConventionalSmc or IntegralSmc
        The controller (see :func:`supports_fast_loop`).
    plant : FlexibleLinkPlant
        The plant, at its current state.
    time : ndarray, shape (N,)
        Sample times (s).
    increments : ndarray, shape (N, 4)
        Disturbance increment of each sample.

    Returns
    -------
    states, command, voltage, reference, sliding : ndarray
        Shapes (N, 4), (N,), (N,), (N, 3), (N,), as in :class:`SimulationResult`.

    Raises
    ------
    ValueError
        If ``law`` is not supported, or the state becomes non-finite (as ``law.update`` raises).
    """
    if not supports_fast_loop(law):
        raise ValueError(f'fast_closed_loop supports ConventionalSmc and IntegralSmc, '
                         f'not {type(law).__name__}')
    g = law.gains
    a, b, c, _ = law.coefficients
    lam = g.lambda_
    integral_law = type(law) is IntegralSmc
    model_law = g.law == 'model'
    switching = g.switching
    gain, exponent = g.switching_gain, g.exponent
    layer, twist_gain = g.boundary_layer, g.super_twisting_gain
    limit, anti_windup = g.voltage_limit, g.anti_windup
    reference = law.reference
    integral, last_time, last_error = law._integral, law._last_time, law._last_error
    twist, last_saturation = law._twist, law._last_saturation

    settings = plant.settings
    amplifier, deflection_limit = settings.voltage_limit, settings.deflection_limit
    latched, trips = plant.interlock_latched, plant.interlock_trips
    rejected, saturated = plant.rejected_commands, plant.saturated_samples
    phi, gamma = plant.stepper.phi, plant.stepper.gamma
    if _float_grouping(phi) != 'pairs':
        return _numpy_closed_loop(law, plant, time, increments)
    (p00, p01, p02, p03), (p10, p11, p12, p13), (p20, p21, p22, p23), (p30, p31, p32, p33) = \
        phi.tolist()
    g0, g1, g2, g3 = gamma.tolist()
    steps_increments = increments.tolist()
    x = plant.state
    x0, x1, x2, x3 = x.tolist()
    isfinite, copysign, sqrt = math.isfinite, math.copysign, math.sqrt

    rows = []
    append = rows.append
    applied = plant.applied_voltage
    for k, t in enumerate(time.tolist()):
        # ---- law.update(t, x): SlidingModeController.update and its subclass hooks
        if not (isfinite(x0) and isfinite(x1) and isfinite(x2)):
            law.update(t, (x0, x1, x2, x3))  # raises the law's own error
        dt = 0.0 if last_time is None else t - last_time
        y_d, dy_d, ddy_d = reference(t)
        error = x0 - y_d
        error_rate = x2 - dy_d
        if integral_law:
            if last_time is not None and not t <= last_time and not (
                    anti_windup and last_saturation and (last_saturation > 0) == (error < 0)):
                integral += 0.5 * (t - last_time) * (error + last_error)
            s = error_rate + 2.0 * lam * error + lam * lam * integral
            feedback = -2.0 * lam * error_rate - lam * lam * error
        else:
            s = error_rate + lam * error
            feedback = -lam * error_rate
        damping = b * x2 if model_law else -b * x2
        u_eq = (-a * x1 + damping + ddy_d + feedback) / c
        if switching == 'power':
            term = -gain * abs(s) ** exponent * copysign(1.0, s) if s else 0.0
        elif switching == 'boundary_layer':
            term = -gain * max(-1.0, min(1.0, s / layer))
        else:
            sign = copysign(1.0, s) if s else 0.0
            if dt > 0.0:
                twist -= twist_gain * sign * dt
            term = -gain * sqrt(abs(s)) * sign + twist
        u_sw = term / c
        raw = u_eq + u_sw
        voltage = min(limit, max(-limit, raw))
        last_saturation = (raw > limit) - (raw < -limit)
        last_time = t
        last_error = error
        # ---- plant.step(voltage, increments[k]): FlexibleLinkPlant.condition, then the ZOH map
        if not isfinite(voltage):
            rejected += 1
            applied = 0.0
        elif latched:
            applied = 0.0
        elif voltage > amplifier or voltage < -amplifier:
            saturated += 1
            applied = amplifier if voltage > 0 else -amplifier
        else:
            applied = voltage
        append((x0, x1, x2, x3, voltage, applied, y_d, dy_d, ddy_d, s))
        # phi @ x + gamma * applied + increments[k], in numpy's grouping (checked above)
        i0, i1, i2, i3 = steps_increments[k]
        x0, x1, x2, x3 = ((p00 * x0 + p02 * x2) + (p01 * x1 + p03 * x3) + g0 * applied + i0,
                          (p10 * x0 + p12 * x2) + (p11 * x1 + p13 * x3) + g1 * applied + i1,
                          (p20 * x0 + p22 * x2) + (p21 * x1 + p23 * x3) + g2 * applied + i2,
                          (p30 * x0 + p32 * x2) + (p31 * x1 + p33 * x3) + g3 * applied + i3)
        if abs(x1) > deflection_limit and not latched:
            latched = True
            trips += 1

    law._integral, law._last_time, law._last_error = integral, last_time, last_error
    law._twist, law._last_saturation = twist, last_saturation
    plant.state = np.array([x0, x1, x2, x3])
    plant.k, plant.applied_voltage = plant.k + len(rows), applied
    plant.interlock_latched, plant.interlock_trips = latched, trips
    plant.rejected_commands, plant.saturated_samples = rejected, saturated
    table = np.array(rows, dtype=float).reshape(len(rows), 10)
    return (np.ascontiguousarray(table[:, 0:4]), table[:, 4].copy(), table[:, 5].copy(),
            np.ascontiguousarray(table[:, 6:9]), table[:, 9].copy())


def _probe_vectors() -> np.ndarray:
    rng = np.random.default_rng(12345)
    return rng.standard_normal((8, 4)) * 10.0 ** rng.uniform(-4, 1, (8, 4))


def _float_grouping(phi: np.ndarray) -> str | None:
    """``'pairs'`` if ``(p0 x0 + p2 x2) + (p1 x1 + p3 x3)`` on floats is numpy's ``phi @ x``."""
    rows = phi.tolist()
    for v in _probe_vectors():
        x0, x1, x2, x3 = v.tolist()
        got = [(p0 * x0 + p2 * x2) + (p1 * x1 + p3 * x3) for p0, p1, p2, p3 in rows]
        if got != (phi @ v).tolist():
            return None
    return 'pairs'


def _numpy_closed_loop(law, plant, time, increments) -> tuple[np.ndarray, ...]:
    """The plain loop: ``law.update`` and ``plant.step`` (where numpy's grouping is unknown)."""
    steps = time.shape[0]
    states, reference = np.empty((steps, 4)), np.empty((steps, 3))
    command, voltage, sliding = np.empty(steps), np.empty(steps), np.empty(steps)
    for k in range(steps):
        states[k] = plant.state
        out = law.update(time[k], plant.state)
        command[k], reference[k], sliding[k] = out.voltage, out.reference, out.sliding
        voltage[k] = plant.step(out.voltage, increments[k])
    return states, command, voltage, reference, sliding


def libm_power(base: np.ndarray, exponent) -> np.ndarray:
    """``base ** exponent`` elementwise, equal to Python's float ``**`` (the C library's ``pow``).

    ``numpy.power`` is a different approximation (SIMD, or ``sqrt`` for 0.5) that differs in the last
    bit for some inputs. For ``exponent = 0.5`` the correctly rounded ``sqrt`` is used where the
    exact root is not within 0.05 ulp of a rounding midpoint, since only there can a ``pow`` with
    an error below 0.55 ulp round the other way (glibc's is below 0.52); ``pow`` itself is called
    for the remaining ~10 % of elements. Other exponents call ``pow`` for every element.

    Parameters
    ----------
    base : ndarray of float
        Non-negative values.
    exponent : float or ndarray of float
        The power, one for all elements or one per element (same shape as ``base``).

    Returns
    -------
    ndarray
        Same shape as ``base``.
    """
    base = np.asarray(base, dtype=float)
    if np.ndim(exponent) == 0:
        if exponent == 0.5:
            return _libm_sqrt(base)
        flat = base.ravel().tolist()
        return np.fromiter(map(pow, flat, repeat(float(exponent))), float,
                           count=len(flat)).reshape(base.shape)
    exponent = np.broadcast_to(np.asarray(exponent, dtype=float), base.shape)
    half = exponent == 0.5
    out = np.empty(base.shape)
    out[half] = _libm_sqrt(base[half])
    other = ~half
    if other.any():
        values = base[other].tolist()
        out[other] = np.fromiter(map(pow, values, exponent[other].tolist()), float, count=len(values))
    return out


def _libm_sqrt(base: np.ndarray) -> np.ndarray:
    """``base ** 0.5`` as the C library's ``pow`` rounds it (see :func:`libm_power`)."""
    root = np.sqrt(base)
    # exact residual base - root**2 (Veltkamp split, every step exact), then compare it with
    # 0.45 of the distance to the midpoint, 0.5 * 2 root ulp(root)
    high = root * 134217729.0
    high -= root
    np.subtract(root * 134217729.0, high, out=high)
    low = root - high
    residual = base - high * high
    residual -= (2.0 * high) * low
    residual -= low * low
    np.abs(residual, out=residual)
    scale = np.spacing(root)
    scale *= root
    scale *= 0.9
    near = np.flatnonzero(residual > scale)
    if near.size:
        root[near] = [value ** 0.5 for value in base[near].tolist()]
    return root


# --------------------------------------------------------------------------------- batch plant
class BatchPlant:
    """``R`` flexible-link plants stepped together (the rig of :class:`FlexibleLinkPlant`, vectorized).

    Parameters
    ----------
    settings : PlantSettings
        Initial state, disturbance, amplifier and interlock, shared by all runs (sensors are not
        simulated: the batch feeds the controller the true state, like ``simulate``).
    parameters : sequence of FlexibleLinkParameters
        The simulated plant of each run.
    dt : float
        Sample time (s).

    Attributes
    ----------
    phi : ndarray, shape (R, 4, 4)
    gamma : ndarray, shape (R, 4)
    psi : ndarray, shape (R, 4, 9)
        Per-run ZOH maps from one batched matrix exponential; slice ``i`` equals
        ``ZeroOrderHoldStepper(parameters[i], dt, settings.disturbance)`` bit for bit.
    state : ndarray, shape (4, R)
        True states, one column per run (rows contiguous for the loop).
    matvec : str
        How ``phi @ x`` is summed: ``'pairs'``, ``'sequential'`` or ``'matmul'`` (exact fallback).
    """

    def __init__(self, settings: PlantSettings, parameters: Sequence[FlexibleLinkParameters],
                 dt: float) -> None:
        runs = len(parameters)
        if runs < 1:
            raise ValueError('a batch needs at least one run')
        self.settings = settings
        self.runs = runs
        self.dt = float(dt)
        disturbance = settings.disturbance
        big = np.zeros((runs, 14, 14))
        for i, params in enumerate(parameters):
            amat, bvec = state_space(params)
            big[i, :4, :4] = amat
            big[i, :4, 4] = bvec
        if disturbance is not None:
            emat, smat = disturbance.exosystem()
            big[:, :4, 5:] = emat
            big[:, 5:, 5:] = smat
        transfer = expm(big * self.dt)
        self.phi = transfer[:, :4, :4].copy()
        self.gamma = transfer[:, :4, 4].copy()
        self.psi = transfer[:, :4, 5:].copy()
        # (4, R) blocks: column j of every run's phi, gamma
        self._columns = [np.ascontiguousarray(self.phi[:, :, j].T) for j in range(4)]
        self._gamma = np.ascontiguousarray(self.gamma.T)
        self._first_is_unit = bool(np.all(self._columns[0][0] == 1.0)
                                   and np.all(self._columns[0][1:] == 0.0))
        self.matvec = self._choose_matvec()
        self.reset()

    def reset(self) -> None:
        """Every run back to the initial state, interlocks cleared."""
        self.state = np.repeat(np.asarray(self.settings.initial_state, dtype=float)[:, None],
                               self.runs, axis=1)
        self.latched = np.zeros(self.runs, dtype=bool)
        self.any_latched = False

    def condition(self, command: np.ndarray) -> np.ndarray:
        """Applied voltage of each run: :meth:`FlexibleLinkPlant.condition`, vectorized.

        The command is clamped to the amplifier limit and latched interlocks give 0 V. (A
        non-finite command cannot reach here: the batch stops when a state becomes non-finite.)
        """
        limit = self.settings.voltage_limit
        applied = np.maximum(command, -limit)
        np.minimum(applied, limit, out=applied)
        if self.any_latched:
            applied[self.latched] = 0.0
        return applied

    def advance(self, applied: np.ndarray, increment: np.ndarray | None) -> None:
        """One sample with ``applied`` held: ``phi @ x + gamma * u + increment`` for every run."""
        new = self._phi_times(self.state)
        new += self._gamma * applied
        if increment is not None:
            new += increment
        self.state = new
        deflection = new[1]
        limit = self.settings.deflection_limit
        if deflection.max() > limit or deflection.min() < -limit:
            self.latched |= np.abs(deflection) > limit
            self.any_latched = True

    def _phi_times(self, x: np.ndarray, method: str | None = None) -> np.ndarray:
        """``phi @ x`` of every run, shape (4, R), summed in the grouping ``method``."""
        method = method or self.matvec
        if method == 'matmul':
            return np.matmul(self.phi, np.ascontiguousarray(x.T)[:, :, None])[:, :, 0].T.copy()
        cols = self._columns
        if method == 'pairs':       # (p0 x0 + p2 x2) + (p1 x1 + p3 x3)
            out = cols[2] * x[2]
            self._add_first(out, x[0])
            other = cols[1] * x[1]
            other += cols[3] * x[3]
            out += other
        else:                       # ((p0 x0 + p1 x1) + p2 x2) + p3 x3
            out = cols[1] * x[1]
            self._add_first(out, x[0])
            out += cols[2] * x[2]
            out += cols[3] * x[3]
        return out

    def _add_first(self, out: np.ndarray, x0: np.ndarray) -> None:
        if self._first_is_unit:
            out[0] += x0        # column 0 is e0 in every run: 1 * x0 is x0, 0 * x0 adds nothing
        else:
            out += self._columns[0] * x0

    def _choose_matvec(self) -> str:
        """The grouping that reproduces numpy's ``phi @ x`` bit for bit on probe vectors."""
        probes = _probe_vectors()
        sample = sorted(set(np.linspace(0, self.runs - 1, min(self.runs, 16)).astype(int).tolist()))
        for method in ('pairs', 'sequential'):
            if all(self._reproduces(method, v, sample) for v in probes):
                return method
        return 'matmul'

    def _reproduces(self, method: str, v: np.ndarray, sample: list[int]) -> bool:
        got = self._phi_times(np.repeat(v[:, None], self.runs, axis=1), method).T
        expected = np.stack([self.phi[i] @ v for i in sample])
        return bool(np.array_equal(got[sample], expected)
                    and np.array_equal(got, np.matmul(self.phi, v)))


# ---------------------------------------------------------------------------- batch controllers
class BatchSlidingModeController:
    """The sampled-data law of :class:`flm_core.laws.SlidingModeController` over ``R`` runs.

    Built from a scalar law (gains, nominal model and reference are shared by all runs); the
    per-run states (integral, last error, super-twisting term, saturation) are arrays. Each
    expression is that of the scalar law, evaluated elementwise in the same order.

    Parameters
    ----------
    law : ConventionalSmc or IntegralSmc
        The scalar law to twin (its current gains and nominal model).
    runs : int
        Number of runs ``R``.
    """

    integral = False

    def __init__(self, law: SlidingModeController, runs: int,
                 gains: Mapping[str, np.ndarray] | None = None) -> None:
        shared = {name: getattr(law.gains, name) for name, _ in law.gains._names()}
        for name, values in (gains or {}).items():
            shared[PER_RUN_GAINS[name]] = values
        self.gains = SimpleNamespace(**shared)
        self.coefficients = law.coefficients
        self.reference = law.reference
        self.runs = int(runs)
        self.reset()

    def reset(self) -> None:
        """Clear the integral and switching states of every run."""
        n = self.runs
        self.error_integral = np.zeros(n)
        self.last_error = None
        self.last_time = None
        self.twist = np.zeros(n)
        self.saturated = False
        self.saturation = np.zeros(n, dtype=np.int8)

    def update(self, t: float, theta: np.ndarray, alpha: np.ndarray, theta_dot: np.ndarray,
               error_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, tuple]:
        """Voltage of every run for its state at time ``t``.

        Parameters
        ----------
        t : float
            Sample time (s), common to all runs.
        theta, alpha, theta_dot : ndarray, shape (R,)
            Hub angle, deflection and hub rate of each run.
        error_out : ndarray, shape (R,), optional
            Where to write the tracking error ``theta - y_d`` (saves a copy).

        Returns
        -------
        voltage, sliding : ndarray, shape (R,)
        reference : tuple of float
            ``(y_d, y_d_dot, y_d_ddot)``.
        """
        g = self.gains
        a, b, c, _ = self.coefficients
        lam = g.lambda_
        last_time = self.last_time
        dt = 0.0 if last_time is None else t - last_time
        y_d, dy_d, ddy_d = self.reference(t)
        # Each line is the scalar law's expression, elementwise; x * y == y * x and x + y == y + x
        # exactly, so only the grouping has to match.
        error = np.subtract(theta, y_d, out=error_out)
        error_rate = theta_dot - dy_d
        s, feedback = self._surface_and_feedback(t, error, error_rate, lam)
        raw = alpha * -a                                       # -a * alpha
        raw += theta_dot * (b if g.law == 'model' else -b)     # + damping
        raw += ddy_d
        raw += feedback
        raw /= c                                               # u_eq
        term = self._switching(s, dt)
        term /= c                                              # u_sw
        raw += term                                            # u_eq + u_sw
        limit = g.voltage_limit
        voltage = np.maximum(raw, -limit)
        np.minimum(voltage, limit, out=voltage)                # min(limit, max(-limit, raw))
        if self.integral and g.anti_windup:
            if np.any(raw > limit) or np.any(raw < -limit):
                self.saturation = (raw > limit).astype(np.int8) - (raw < -limit)
                self.saturated = True
            elif self.saturated:
                self.saturation[:] = 0
                self.saturated = False
        self.last_time = t
        self.last_error = error.copy()
        return voltage, s, (y_d, dy_d, ddy_d)

    def _surface_and_feedback(self, t, error, error_rate, lam):
        raise NotImplementedError

    def _switching(self, s: np.ndarray, dt: float) -> np.ndarray:
        g = self.gains
        if g.switching == 'power':
            # -K * |s|**p * copysign(1, s) (0 at s = 0): |s|**p >= 0, so this is -copysign(K |s|**p, s)
            term = libm_power(np.abs(s), g.exponent)
            term *= g.switching_gain
            np.copysign(term, s, out=term)
            np.negative(term, out=term)
            return term
        if g.switching == 'boundary_layer':
            ratio = s / g.boundary_layer
            np.maximum(ratio, -1.0, out=ratio)
            np.minimum(ratio, 1.0, out=ratio)
            ratio *= -g.switching_gain
            return ratio
        sign = np.sign(s)
        if dt > 0.0:
            self.twist = self.twist - g.super_twisting_gain * sign * dt
        term = np.sqrt(np.abs(s))
        term *= -g.switching_gain
        term *= sign
        term += self.twist
        return term


class BatchConventionalSmc(BatchSlidingModeController):
    """C-SMC (eq 23) over ``R`` runs: :class:`flm_core.laws.ConventionalSmc` vectorized."""

    def _surface_and_feedback(self, t, error, error_rate, lam):
        s = error * lam
        s += error_rate                  # error_rate + lam * error
        return s, error_rate * -lam      # -lam * error_rate


class BatchIntegralSmc(BatchSlidingModeController):
    """I-SMC (eq 26) over ``R`` runs: :class:`flm_core.laws.IntegralSmc` vectorized."""

    integral = True

    def _surface_and_feedback(self, t, error, error_rate, lam):
        last_time = self.last_time
        if last_time is not None and not t <= last_time:
            step = error + self.last_error
            step *= 0.5 * (t - last_time)       # 0.5 * (t - t_last) * (e + e_last)
            if self.gains.anti_windup and self.saturated:
                sat = self.saturation
                skip = (sat != 0) & ((sat > 0) == (error < 0))
                step[skip] = 0.0                # integral + 0.0 is the integral: the skipped update
            self.error_integral += step
        s = error * (2.0 * lam)
        s += error_rate                         # error_rate + 2 lam e
        s += self.error_integral * (lam * lam)  # + lam^2 int e
        feedback = error_rate * (-2.0 * lam)
        feedback -= error * (lam * lam)         # -2 lam e_dot - lam^2 e
        return s, feedback


def make_batch_controller(kind: str, values: Mapping[str, object] | None, runs: int,
                          gains: Mapping[str, np.ndarray] | None = None,
                          ) -> BatchSlidingModeController:
    """Build the batch twin of ``make_controller(kind, values)`` for ``runs`` runs.

    ``gains`` are validated per-run values (:func:`per_run_gains`) replacing shared ones.

    Raises
    ------
    FlmParameterError
        If ``kind`` is not ``'csmc'`` or ``'ismc'``, or a value is invalid.
    """
    if kind not in _BATCH_KINDS:
        raise FlmParameterError(f"batch controller {kind!r} is not one of {', '.join(_BATCH_KINDS)}")
    law = make_controller(kind, values)
    twin = BatchIntegralSmc if kind == 'ismc' else BatchConventionalSmc
    return twin(law, runs, gains)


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
        States at ``t_N``.
    settings : dict
        The resolved settings shared by all runs.
    matvec : str
        The ``phi @ x`` grouping used (see :class:`BatchPlant`).
    time : ndarray, shape (N,) or None
    states : ndarray, shape (R, N, 4) or None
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
                   gains: Mapping[str, object] | None = None) -> BatchResult:
    """Simulate one closed loop per row of ``factors``, all runs at once.

    Run ``i`` is ``simulate(controller, {**settings, 'uncertainty.<name>': factors[i, j], ...})``
    bit for bit (module docstring); its metrics agree to rounding of the sums (~1e-15).

    Parameters
    ----------
    controller : {'csmc', 'ismc'}
        The law, on the nominal model.
    factors : array_like, shape (R, P)
        Scale factor of each of ``names`` for each run.
    settings : mapping, optional
        Settings shared by all runs (as for ``simulate``); ``feedback`` must be ``true_state``.
    names : sequence of str
        Physical parameters the factors scale.
    record : bool
        Keep the trajectories (``R x N`` values per signal).
    gains : mapping of str to array_like, shape (R,), optional
        Controller parameters that differ per run (:data:`PER_RUN_GAINS`), overriding
        ``settings``: run ``i`` is ``simulate`` with ``settings[name] = gains[name][i]``.

    Returns
    -------
    BatchResult

    Raises
    ------
    FlmParameterError
        For an invalid setting or factor, an unsupported controller or ``feedback='observer'``.
    ValueError
        If a run's state becomes non-finite.
    """
    from flm_core.simulation import all_specs, split_settings

    if controller not in _BATCH_KINDS:
        raise FlmParameterError(
            f"controller {controller!r} cannot be swept; use one of {', '.join(_BATCH_KINDS)}")
    factors = np.asarray(factors, dtype=float)
    names = tuple(names)
    if factors.ndim != 2 or factors.shape[1] != len(names) or factors.shape[0] < 1:
        raise FlmParameterError(f'factors have shape {factors.shape}, expected (runs >= 1, {len(names)})')
    settings = dict(settings or {})
    values = all_specs(settings.get('preset', 'paper')).resolve(settings)
    plant_values, controller_values, sim_values = split_settings(values)
    if sim_values.get('feedback', 'true_state') != 'true_state':
        raise FlmParameterError("parameter 'feedback' must be 'true_state' for a batch simulation")
    rate = sim_values['rate']
    steps = int(round(sim_values['duration'] * rate))
    if steps < 1:
        raise FlmParameterError(
            f"parameter 'duration' = {sim_values['duration']!r} is shorter than one sample at "
            f'{rate:g} Hz')
    # the sample grid of simulate(): integer nanoseconds
    period_ns = round(1e9 / rate)
    dt = period_ns * 1e-9
    time = (np.arange(steps, dtype=np.int64) * period_ns) * 1e-9

    base = PlantSettings.from_mapping(plant_values)
    base_factors = {name: plant_values[name] for name in UNCERTAINTY_SPECS.defaults()
                    if plant_values[name] != 1.0}
    parameters = []
    for row in factors.tolist():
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
    run_gains = per_run_gains(gains, runs)
    law = make_batch_controller(controller, controller_values, runs, run_gains)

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
        _run_blocks(plant, law, times, steps, block, exogenous, (err_buf, volt_buf, alpha_buf),
                    sums, peaks, recorded)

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
                         np.ascontiguousarray(plant.state.T), settings=values, matvec=plant.matvec,
                         gains=run_gains)
    if recorded is not None:
        recorded.finish(result, time)
    return result


def _run_blocks(plant, law, times, steps, block, exogenous, buffers, sums, peaks, recorded) -> None:
    """The sample loop of :func:`simulate_batch`, block by block, accumulating the metrics."""
    err_buf, volt_buf, alpha_buf = buffers
    disturbance = exogenous is not None
    last_voltage = None
    for start in range(0, steps, block):
        stop = min(steps, start + block)
        increments = (disturbance_increments(plant.psi, exogenous[start:stop])
                      if disturbance else None)
        for j in range(stop - start):
            x = plant.state
            np.copyto(alpha_buf[j], x[1])
            voltage, s, ref = law.update(times[start + j], x[0], x[1], x[2], error_out=err_buf[j])
            applied = plant.condition(voltage)
            volt_buf[j] = applied
            if recorded is not None:
                recorded.add(start + j, x, voltage, applied, err_buf[j], s)
            plant.advance(applied, increments[j] if increments is not None else None)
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
        if not np.all(np.isfinite(plant.state)):
            bad = np.flatnonzero(~np.all(np.isfinite(plant.state), axis=0))
            raise ValueError(f'the state of run(s) {bad[:10].tolist()} became non-finite')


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
          names: Sequence[str] = MODEL_PARAMETERS) -> SweepResult:
    """Draw ``runs`` plants within ``+/- uncertainty`` of nominal and simulate them at once.

    Parameters
    ----------
    controller : {'csmc', 'ismc'}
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
    batch = simulate_batch(controller, factors, settings, names)
    summary = {name: distribution(values) for name, values in batch.metrics.items()}
    worst = int(np.argmax(batch.metrics['rms_error']))
    return SweepResult(batch, float(uncertainty), int(seed), summary, worst)
