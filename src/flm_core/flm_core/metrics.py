"""Run metrics with one definition shared by the offline simulator and the bag analysis.

This module has no rclpy import.
"""

from __future__ import annotations

import numpy as np

__all__ = ['METRIC_NAMES', 'compute_metrics']

#: Names and meaning of every metric; ``flm sim --json`` and ``flm analyze --json`` use these keys.
METRIC_NAMES = {
    'rms_error': 'RMS of theta - y_d over the whole horizon (rad)',
    'max_abs_error': 'largest |theta - y_d| (rad)',
    'peak_voltage': 'largest |applied voltage| (V)',
    'peak_deflection': 'largest |alpha| (rad)',
    'rms_voltage': 'RMS of the applied voltage (V)',
    'chattering': 'mean |delta u| per second: sum |u[k+1] - u[k]| / horizon (V/s)',
}


def compute_metrics(time, error, voltage, deflection) -> dict[str, float]:
    """Compute :data:`METRIC_NAMES` from sampled signals.

    Parameters
    ----------
    time : array_like, shape (N,)
        Sample times (s), increasing, uniformly spaced.
    error : array_like, shape (N,)
        ``theta - y_d`` at each sample (rad).
    voltage : array_like, shape (N,)
        Voltage applied over the sample that starts at each time (V).
    deflection : array_like, shape (N,)
        Link deflection ``alpha`` at each sample (rad).

    Returns
    -------
    dict
        ``{name: value}`` for every name in :data:`METRIC_NAMES`.

    Raises
    ------
    ValueError
        If the arrays are empty or of different lengths.
    """
    time = np.asarray(time, dtype=float)
    error = np.asarray(error, dtype=float)
    voltage = np.asarray(voltage, dtype=float)
    deflection = np.asarray(deflection, dtype=float)
    n = time.shape[0]
    if n == 0:
        raise ValueError('no samples to compute metrics from')
    for name, values in (('error', error), ('voltage', voltage), ('deflection', deflection)):
        if values.shape != (n,):
            raise ValueError(f'{name} has shape {values.shape}, expected ({n},) like time')
    horizon = (time[-1] - time[0]) + (time[1] - time[0] if n > 1 else 0.0)
    chattering = float(np.abs(np.diff(voltage)).sum() / horizon) if n > 1 else 0.0
    return {
        'rms_error': float(np.sqrt(np.mean(error ** 2))),
        'max_abs_error': float(np.max(np.abs(error))),
        'peak_voltage': float(np.max(np.abs(voltage))),
        'peak_deflection': float(np.max(np.abs(deflection))),
        'rms_voltage': float(np.sqrt(np.mean(voltage ** 2))),
        'chattering': chattering,
    }
