"""Baseline of figure 1: the four Table 3 cases as a plain scipy ``solve_ivp`` script would do them.

The same sampled-data loop as ``flm_core.simulation.simulate``: at each 1 ms sample the
controller (written out here from the paper's eqs 23 and 26 with the model's sign of B, as a user
would) computes a voltage from the state; ``solve_ivp`` then integrates
``flm_core.model.dynamics`` over the sample with that voltage held, to tight tolerances. No
matrix exponential, no precomputation: the straightforward script.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from flm_core.model import FlexibleLinkParameters, coefficients, dynamics
from flm_core.stepper import PAPER_DISTURBANCE

#: RK45 tolerances: tight enough that the RMS errors agree with the exact ZOH to ~1e-10.
RTOL = 1e-9
ATOL = 1e-12


def simulate_case(controller: str, disturbance: bool, duration: float = 30.0, rate: float = 1000.0,
                  gain: float = 5.0, lam: float = 2.0, exponent: float = 0.5) -> float:
    """RMS of theta - y_d over [0, duration) for one Table 3 case (rad)."""
    params = FlexibleLinkParameters()
    dist = PAPER_DISTURBANCE if disturbance else None
    a, b, c, _ = coefficients(params)
    dt = 1.0 / rate
    steps = int(round(duration * rate))
    x = np.array([0.1, 0.0, 0.0, 0.0])
    integral, last_error, squares = 0.0, None, 0.0
    for k in range(steps):
        t = k * dt
        y_d = 0.3 * math.sin(0.5 * t) + 0.2 * math.cos(0.5 * t)
        dy_d = 0.5 * (0.3 * math.cos(0.5 * t) - 0.2 * math.sin(0.5 * t))
        ddy_d = -0.25 * y_d
        theta, alpha, theta_dot = x[0], x[1], x[2]
        e = theta - y_d
        e_dot = theta_dot - dy_d
        if controller == 'ismc':
            if last_error is not None:
                integral += 0.5 * dt * (e + last_error)
            s = e_dot + 2.0 * lam * e + lam * lam * integral
            feedback = -2.0 * lam * e_dot - lam * lam * e
        else:
            s = e_dot + lam * e
            feedback = -lam * e_dot
        switching = -gain * abs(s) ** exponent * math.copysign(1.0, s) if s else 0.0
        u = (-a * alpha + b * theta_dot + ddy_d + feedback + switching) / c
        last_error = e
        squares += e * e
        sol = solve_ivp(dynamics, (t, t + dt), x, args=(u, params, dist), rtol=RTOL, atol=ATOL)
        x = sol.y[:, -1]
    return math.sqrt(squares / steps)
