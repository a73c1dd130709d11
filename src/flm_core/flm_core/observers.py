r"""State observers for the flexible link from the encoder and the strain gauge only.

On the bench only ``y = [theta_m, alpha_m]`` is measured: the hub angle quantized by the encoder and
the link deflection from the strain gauge, with noise. Both observers estimate the full state
``x = [theta, alpha, theta_dot, alpha_dot]`` from ``y`` and the voltage the amplifier applied, on the
nominal model (the controller's model, not the simulated plant's). See docs/observers.md.

``kalman``
    Steady-state discrete Kalman filter on the exact zero-order-hold model
    :math:`x_{k+1} = \Phi x_k + \Gamma u_k`, optionally augmented with a lumped input disturbance
    :math:`d` (volts, a random walk) that enters like the voltage:

    .. math::

        z = \begin{bmatrix} x \\ d \end{bmatrix},\quad
        z_{k+1} = \begin{bmatrix} \Phi & \Gamma \\ 0 & 1 \end{bmatrix} z_k
                + \begin{bmatrix} \Gamma \\ 0 \end{bmatrix} u_k + w_k,\quad
        y_k = H z_k + v_k.

    The gain :math:`L = P H^T (H P H^T + R)^{-1}` comes from the a-priori covariance :math:`P` of
    the discrete algebraic Riccati equation; the filter runs in "current estimator" form, so the
    estimate at :math:`t_k` already uses :math:`y_k`.
``super_twisting``
    Second-order sliding-mode (super-twisting) observer per measured channel
    :math:`i \in \{\theta, \alpha\}` (Davila, Fridman and Levant 2005), with
    :math:`e_i = y_i - \hat q_i`:

    .. math::

        \dot{\hat q}_i = \hat v_i + \lambda_1 L_i^{1/2} |e_i|^{1/2}\operatorname{sgn} e_i,\qquad
        \dot{\hat v}_i = f_i(\hat q, \hat v, u) + \lambda_0 L_i \operatorname{sgn} e_i

    where :math:`f` is the nominal model's acceleration (``st_model`` true) or zero (``st_model``
    false: Levant's robust exact differentiator of each channel), and :math:`L_i` bounds the
    acceleration the drift does not explain. The drift is integrated exactly (ZOH), the
    injections by one explicit Euler step.

Both are written once over one estimate (shape (n,), the node and ``flm sim``) or a batch of
estimates (shape (R, n), ``flm sweep`` with ``feedback='observer'``): ``runs=R`` picks the array
backend of :mod:`flm_core.backend`, whose matrix-vector product is numpy's own per run.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_discrete_are

from flm_core.backend import ARRAY, SCALAR
from flm_core.errors import FlmParameterError
from flm_core.model import FlexibleLinkParameters, state_space
from flm_core.parameters import ParameterSpec, SpecTable
from flm_core.stepper import ZeroOrderHoldStepper

__all__ = [
    'OBSERVER_SPECS',
    'OBSERVER_TYPES',
    'ENCODER_QUANTIZATION_STD',
    'ObserverSettings',
    'ObserverEstimate',
    'StateObserver',
    'KalmanObserver',
    'SuperTwistingObserver',
    'make_observer',
]

OBSERVER_TYPES = ('kalman', 'super_twisting')

#: Standard deviation of the rounding error of a 4096 counts/rev encoder, q / sqrt(12) (rad).
ENCODER_QUANTIZATION_STD = 2.0 * math.pi / 4096 / math.sqrt(12.0)

OBSERVER_SPECS = SpecTable([
    ParameterSpec('observer.type', 'kalman',
                  'observer design: kalman (steady-state, ZOH model) or super_twisting',
                  choices=OBSERVER_TYPES),
    ParameterSpec('observer.encoder_noise_std', ENCODER_QUANTIZATION_STD,
                  'kalman: encoder noise std (rad); default q/sqrt(12) of 4096 counts/rev',
                  1e-9, 1.0),
    ParameterSpec('observer.gauge_noise_std', 5e-4,
                  'kalman: strain-gauge noise std (rad); default the bench preset', 1e-9, 1.0),
    ParameterSpec('observer.process_noise', [1e-3, 1e-3],
                  'kalman: white acceleration noise density on [theta_ddot, alpha_ddot] '
                  '(rad/s^2/sqrt(Hz))', 1e-9, 1.0e4, length=2),
    ParameterSpec('observer.disturbance_state', True,
                  'kalman: augment a lumped input disturbance d (V) modelled as a random walk'),
    ParameterSpec('observer.disturbance_noise', 1e-3,
                  'kalman: random-walk density of the lumped disturbance (V/sqrt(s))',
                  1e-9, 1.0e4),
    ParameterSpec('observer.st_lipschitz', [0.3, 0.3],
                  'super_twisting: bound L on the unexplained acceleration of [theta, alpha] '
                  '(rad/s^2)', 1e-6, 1.0e6, length=2),
    ParameterSpec('observer.st_lambda1', 1.5,
                  'super_twisting: gain on |e|^(1/2) sgn(e) is st_lambda1 * sqrt(L)', 1e-3, 100.0),
    ParameterSpec('observer.st_lambda0', 1.1,
                  'super_twisting: gain on sgn(e) is st_lambda0 * L', 1e-3, 100.0),
    ParameterSpec('observer.st_model', True,
                  'super_twisting: use the nominal model as drift (false: model-free differentiator)'),
])


@dataclass(frozen=True)
class ObserverSettings:
    """Validated observer settings (see :data:`OBSERVER_SPECS`; names without ``observer.``)."""

    type: str = 'kalman'
    encoder_noise_std: float = ENCODER_QUANTIZATION_STD
    gauge_noise_std: float = 5e-4
    process_noise: tuple = (1e-3, 1e-3)
    disturbance_state: bool = True
    disturbance_noise: float = 1e-3
    st_lipschitz: tuple = (0.3, 0.3)
    st_lambda1: float = 1.5
    st_lambda0: float = 1.1
    st_model: bool = True

    def __post_init__(self) -> None:
        for spec in OBSERVER_SPECS:
            name = spec.name.removeprefix('observer.')
            value = spec.validate(getattr(self, name))
            object.__setattr__(self, name, tuple(value) if isinstance(value, list) else value)

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> ObserverSettings:
        """Build from ``observer.*`` names; other names are ignored."""
        return cls(**{spec.name.removeprefix('observer.'): values[spec.name]
                      for spec in OBSERVER_SPECS if spec.name in values})


@dataclass(frozen=True)
class ObserverEstimate:
    """One observer output.

    Attributes
    ----------
    state : ndarray, shape (4,)
        Estimate of ``[theta, alpha, theta_dot, alpha_dot]`` at the measurement time.
    disturbance : float
        Lumped input disturbance estimate (V); NaN when the design does not estimate one.
    innovation : ndarray, shape (2,)
        Measurement minus its prediction before the correction (rad).
    """

    state: np.ndarray
    disturbance: float
    innovation: np.ndarray


class StateObserver:
    """Common interface: :meth:`update` once per sample with the measurement and the last voltage.

    Parameters
    ----------
    nominal : FlexibleLinkParameters
        The model the observer is designed on.
    dt : float
        Sample time (s), > 0; the observer assumes uniform sampling.
    initial_estimate : sequence of float, length 4, optional
        Estimate before the first measurement. ``None``: start from the first measurement
        (positions measured, rates zero).
    runs : int, optional
        ``None``: one estimate. ``R``: a batch, :meth:`step` takes measurements of shape (R, 2)
        and voltages of shape (R,).
    """

    name = 'observer'

    def __init__(self, nominal: FlexibleLinkParameters, dt: float,
                 initial_estimate: Sequence[float] | None = None, runs: int | None = None) -> None:
        self.math = SCALAR if runs is None else ARRAY
        self.runs = runs
        self.nominal = nominal
        self.stepper = ZeroOrderHoldStepper(nominal, dt)
        self.dt = self.stepper.dt
        self.reset(initial_estimate)

    def reset(self, initial_estimate: Sequence[float] | None = None) -> None:
        """Forget the estimate; the next :meth:`update` starts from ``initial_estimate``."""
        self._initial = None if initial_estimate is None else _state_vector(initial_estimate)
        self._started = False
        self.samples = 0

    def snapshot(self) -> np.ndarray | None:
        """The internal estimate after the last update (``None`` before the first one).

        Feed it to :meth:`resume` of this or another observer of the same model to continue
        from it (a retuned observer, or a measurement re-sent with the same stamp).
        """
        return None if not self._started else self._vector().copy()

    def resume(self, snapshot: Sequence[float] | None) -> None:
        """Continue from ``snapshot``: the next :meth:`update` predicts from it.

        ``None`` restarts as after :meth:`reset` (keeping the initial estimate). A snapshot of a
        Kalman filter with the disturbance state carries the disturbance estimate too.
        """
        if snapshot is None:
            self._started = False
            return
        vector = np.asarray(snapshot, dtype=float)
        self._start(_state_vector(vector[:4]))
        self._resume_extra(vector[4:])
        self._started = True

    def update(self, measurement: Sequence[float], voltage: float) -> ObserverEstimate:
        """Advance over the last sample and correct with the new measurement.

        Parameters
        ----------
        measurement : sequence of float, length 2
            ``[encoder angle, strain-gauge deflection]`` at the current sample (rad).
        voltage : float
            Voltage applied over the sample that just ended (V); ignored on the first call.

        Returns
        -------
        ObserverEstimate

        Raises
        ------
        ValueError
            If the measurement is not two finite numbers or the voltage is not finite.
        """
        y = np.asarray(measurement, dtype=float)
        if y.shape != (2,) or not np.all(np.isfinite(y)):
            raise ValueError(f'measurement {list(np.ravel(y))!r} must be two finite numbers '
                             '[encoder angle, gauge deflection]')
        if self._started:
            voltage = float(voltage)
            if not math.isfinite(voltage):
                raise ValueError(f'applied voltage {voltage!r} must be finite')
        return self.step(y, voltage)

    def step(self, measurement: np.ndarray, voltage) -> ObserverEstimate:
        """:meth:`update` unchecked, for one run (shape (2,)) or a batch (shapes (R, 2), (R,))."""
        if not self._started:
            if self._initial is not None:
                start = np.broadcast_to(self._initial, measurement.shape[:-1] + (4,)).copy()
            else:
                start = np.zeros(measurement.shape[:-1] + (4,))
                start[..., :2] = measurement
            self._start(start)
            self._started = True
        else:
            self._predict(voltage if np.ndim(voltage) == 0 else voltage[:, None])
        self.samples += 1
        return self._correct(measurement)

    def _start(self, state: np.ndarray) -> None:
        raise NotImplementedError

    def _resume_extra(self, extra: np.ndarray) -> None:
        """Take the entries of a snapshot beyond the four states (none by default)."""

    def _vector(self) -> np.ndarray:
        raise NotImplementedError

    def _predict(self, voltage: float) -> None:
        raise NotImplementedError

    def _correct(self, y: np.ndarray) -> ObserverEstimate:
        raise NotImplementedError


class KalmanObserver(StateObserver):
    """Steady-state discrete Kalman filter, optionally with a lumped input disturbance state.

    Parameters
    ----------
    nominal, dt, initial_estimate
        See :class:`StateObserver`.
    settings : ObserverSettings, optional
        Noise levels and the disturbance option.

    Attributes
    ----------
    phi, gamma : ndarray
        Augmented transition (n x n) and input (n,) matrices, n = 5 with the disturbance state.
    h : ndarray, shape (2, n)
        Output matrix.
    covariance : ndarray, shape (n, n)
        Steady-state a-priori error covariance (DARE solution).
    gain : ndarray, shape (n, 2)
        Kalman gain.
    """

    name = 'kalman'

    def __init__(self, nominal: FlexibleLinkParameters, dt: float,
                 initial_estimate: Sequence[float] | None = None,
                 settings: ObserverSettings | None = None, runs: int | None = None) -> None:
        self.settings = settings or ObserverSettings()
        super().__init__(nominal, dt, initial_estimate, runs)
        self._design()

    def _design(self) -> None:
        s = self.settings
        amat, bvec = state_space(self.nominal)
        n = 5 if s.disturbance_state else 4
        a_aug = np.zeros((n, n))
        a_aug[:4, :4] = amat
        noise_in = np.zeros((n, n))
        noise_in[2, 2] = s.process_noise[0] ** 2
        noise_in[3, 3] = s.process_noise[1] ** 2
        if s.disturbance_state:
            a_aug[:4, 4] = bvec
            noise_in[4, 4] = s.disturbance_noise ** 2
        # Van Loan: exact discrete process-noise covariance of the continuous white noise.
        van_loan = np.zeros((2 * n, 2 * n))
        van_loan[:n, :n] = -a_aug
        van_loan[:n, n:] = noise_in
        van_loan[n:, n:] = a_aug.T
        block = expm(van_loan * self.dt)
        phi = block[n:, n:].T
        qd = phi @ block[:n, n:]
        qd = 0.5 * (qd + qd.T)
        gamma = np.zeros(n)
        gamma[:4] = self.stepper.gamma
        h = np.zeros((2, n))
        h[0, 0] = 1.0
        h[1, 1] = 1.0
        r = np.diag([s.encoder_noise_std ** 2, s.gauge_noise_std ** 2])
        p = solve_discrete_are(phi.T, h.T, qd, r)
        self.phi, self.gamma, self.h = phi, gamma, h
        self.process_covariance = qd
        self.covariance = p
        self.gain = p @ h.T @ np.linalg.inv(h @ p @ h.T + r)

    def error_dynamics(self) -> np.ndarray:
        """Matrix of the estimation error from one corrected estimate to the next, ``(I - L H) Phi``."""
        n = self.phi.shape[0]
        return (np.eye(n) - self.gain @ self.h) @ self.phi

    def _start(self, state: np.ndarray) -> None:
        self._z = np.zeros(state.shape[:-1] + self.phi.shape[:1])
        self._z[..., :4] = state

    def _resume_extra(self, extra: np.ndarray) -> None:
        if self._z.shape[0] == 5 and extra.shape[0] >= 1 and math.isfinite(extra[0]):
            self._z[4] = extra[0]

    def _vector(self) -> np.ndarray:
        return self._z

    def _predict(self, voltage) -> None:
        self._z = self.math.matvec(self.phi, self._z) + self.gamma * voltage

    def _correct(self, y: np.ndarray) -> ObserverEstimate:
        innovation = y - self.math.matvec(self.h, self._z)
        self._z = self._z + self.math.matvec(self.gain, innovation)
        if self._z.shape[-1] == 5:
            disturbance = self._z[..., 4].copy() if self.runs is not None else float(self._z[4])
        else:
            disturbance = math.nan
        return ObserverEstimate(self._z[..., :4].copy(), disturbance, innovation)


class SuperTwistingObserver(StateObserver):
    """Super-twisting observer (or robust exact differentiator) on each measured channel.

    Parameters
    ----------
    nominal, dt, initial_estimate
        See :class:`StateObserver`.
    settings : ObserverSettings, optional
        ``st_lipschitz``, ``st_lambda1``, ``st_lambda0`` and ``st_model``.
    """

    name = 'super_twisting'

    def __init__(self, nominal: FlexibleLinkParameters, dt: float,
                 initial_estimate: Sequence[float] | None = None,
                 settings: ObserverSettings | None = None, runs: int | None = None) -> None:
        self.settings = settings or ObserverSettings()
        super().__init__(nominal, dt, initial_estimate, runs)
        s = self.settings
        lipschitz = np.asarray(s.st_lipschitz, dtype=float)
        self.root_gain = s.st_lambda1 * np.sqrt(lipschitz)
        self.sign_gain = s.st_lambda0 * lipschitz
        if s.st_model:
            self.phi, self.gamma = self.stepper.phi, self.stepper.gamma
        else:
            self.phi = np.eye(4)
            self.phi[0, 2] = self.phi[1, 3] = self.dt
            self.gamma = np.zeros(4)

    def _start(self, state: np.ndarray) -> None:
        self._x = state.copy()

    def _vector(self) -> np.ndarray:
        return self._x

    def _predict(self, voltage) -> None:
        self._x = self.math.matvec(self.phi, self._x) + self.gamma * voltage

    def _correct(self, y: np.ndarray) -> ObserverEstimate:
        error = y - self._x[..., :2]
        sign = np.sign(error)
        self._x[..., :2] += self.dt * self.root_gain * np.sqrt(np.abs(error)) * sign
        self._x[..., 2:] += self.dt * self.sign_gain * sign
        return ObserverEstimate(self._x.copy(), math.nan, error)


_OBSERVERS = {'kalman': KalmanObserver, 'super_twisting': SuperTwistingObserver}


def make_observer(values: Mapping[str, object] | None, nominal: FlexibleLinkParameters, dt: float,
                  initial_estimate: Sequence[float] | None = None,
                  runs: int | None = None) -> StateObserver:
    """Build the observer that the ``observer.*`` settings describe (``runs=R``: a batch).

    Raises
    ------
    FlmParameterError
        For an unknown ``observer.*`` name or an invalid value.
    """
    observer_values = {k: v for k, v in (values or {}).items() if k.startswith('observer.')}
    resolved = OBSERVER_SPECS.resolve(observer_values)
    settings = ObserverSettings.from_mapping(resolved)
    return _OBSERVERS[settings.type](nominal, dt, initial_estimate, settings, runs)


def _state_vector(values: Sequence[float]) -> np.ndarray:
    state = np.asarray(values, dtype=float)
    if state.shape != (4,) or not np.all(np.isfinite(state)):
        raise FlmParameterError(f'initial estimate {list(np.ravel(state))!r} must be four finite '
                                'numbers [theta, alpha, theta_dot, alpha_dot]')
    return state
