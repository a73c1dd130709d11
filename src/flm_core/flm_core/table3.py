r"""The paper's Table 3 (RMS tracking error of its four cases): our numbers beside the printed ones.

A :class:`Table3` is plain data (one :class:`TableRow` per case, the horizon and the settings), so the
offline simulator and a ROS run (``flm table --ros``) fill the same object and share the renderers
:func:`render_text` and :func:`render_markdown`.

The paper does not state its simulation horizon ``T``. With the model law and the paper's gains the
tracking error of the no-disturbance cases decays to zero, so their RMS over ``[0, T)`` falls like
:math:`T^{-1/2}` and ``T`` decides the printed numbers. :func:`fit_horizon` finds the ``T`` that best
fits the four printed numbers (least sum of squared relative errors): about 35 s, which is
:data:`DEFAULT_HORIZON`. docs/table3.md discusses the fit and the alternatives.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from flm_core.laws import CONTROLLER_LABELS
from flm_core.simulation import PAPER_CASES, SIMULATION_SPECS, simulate

__all__ = [
    'DEFAULT_HORIZON',
    'CONTROLLER_LABELS',
    'TableRow',
    'Table3',
    'HorizonFit',
    'offline_table',
    'cumulative_rms',
    'fit_horizon',
    'render_text',
    'render_markdown',
    'render_fit_text',
]

#: Horizon (s) of ``flm table``: the single ``T`` that best fits the four printed RMS values
#: (fit minimum 35.4 s, rounded to a whole second; see :func:`fit_horizon` and docs/table3.md).
DEFAULT_HORIZON = 35.0



@dataclass(frozen=True)
class TableRow:
    """One case of the table.

    Attributes
    ----------
    controller : str
        ``'csmc'`` or ``'ismc'`` (any name :func:`flm_core.laws.make_controller` knows).
    disturbance : bool
        True for the eq 27 disturbance.
    rms_error : float
        Our RMS of ``theta - y_d`` over the horizon (rad).
    paper_rms : float or None
        The paper's Table 3 value (rad); ``None`` for a case the paper does not have.
    metrics : dict
        All metrics of the run (:data:`flm_core.metrics.METRIC_NAMES`).
    label : str
        Extra text shown after the controller name (e.g. a variant), empty for the paper's cases.
    """

    controller: str
    disturbance: bool
    rms_error: float
    paper_rms: float | None = None
    metrics: Mapping[str, float] = field(default_factory=dict)
    label: str = ''

    @property
    def ratio(self) -> float | None:
        """``rms_error / paper_rms``, or ``None`` without a paper value."""
        if self.paper_rms is None:
            return None
        return self.rms_error / self.paper_rms

    @property
    def name(self) -> str:
        """Controller as the paper names it, with the label if any."""
        base = CONTROLLER_LABELS.get(self.controller, self.controller)
        return f'{base} {self.label}' if self.label else base

    def as_dict(self) -> dict:
        """JSON-ready ``{field: value}`` including ``ratio``."""
        return {'controller': self.controller, 'label': self.label,
                'disturbance': self.disturbance, 'rms_error': self.rms_error,
                'paper_rms': self.paper_rms, 'ratio': self.ratio, 'metrics': dict(self.metrics)}


@dataclass(frozen=True)
class Table3:
    """Our Table 3: the rows, the horizon and how they were obtained.

    Attributes
    ----------
    rows : tuple of TableRow
        In the paper's order (C-SMC without, with; I-SMC without, with) followed by any extras.
    horizon : float
        Simulated time per case (s); the RMS is over ``[0, horizon)``.
    rate : float
        Control and plant sample rate (Hz).
    source : str
        ``'offline'`` (this module's simulator) or ``'ros'`` (the nodes, from recorded bags).
    settings : dict
        The settings common to all cases (law, gains, preset ...), for the record.
    """

    rows: tuple[TableRow, ...]
    horizon: float
    rate: float
    source: str = 'offline'
    settings: Mapping[str, object] = field(default_factory=dict)

    def row(self, controller: str, disturbance: bool) -> TableRow:
        """The first row for ``(controller, disturbance)``.

        Raises
        ------
        KeyError
            If the table has no such row.
        """
        for item in self.rows:
            if item.controller == controller and item.disturbance == disturbance:
                return item
        raise KeyError(f'no row for controller {controller!r} with disturbance={disturbance}')

    def as_dict(self) -> dict:
        """JSON-ready representation (``rows`` as a list of :meth:`TableRow.as_dict`)."""
        return {'source': self.source, 'horizon': self.horizon, 'rate': self.rate,
                'settings': dict(self.settings), 'rows': [r.as_dict() for r in self.rows]}


@dataclass(frozen=True)
class HorizonFit:
    """Result of :func:`fit_horizon`.

    Attributes
    ----------
    horizon : float
        The ``T`` (s) with the least sum of squared relative errors over the four cases.
    cost : float
        That sum at ``horizon``.
    rms : tuple of float
        Our four RMS values at ``horizon`` (paper order).
    paper : tuple of float
        The paper's four values.
    case_horizons : tuple of float
        For each case alone, the ``T`` at which our RMS equals the paper's (closest sample).
    pair_horizons : dict
        ``{'without': T, 'with': T}``: the best ``T`` for the two cases without, and the two with,
        the disturbance.
    grid : ndarray
        The horizons tried (s).
    costs : ndarray
        The cost at each horizon of ``grid``.
    """

    horizon: float
    cost: float
    rms: tuple[float, ...]
    paper: tuple[float, ...]
    case_horizons: tuple[float, ...]
    pair_horizons: Mapping[str, float]
    grid: np.ndarray = field(repr=False)
    costs: np.ndarray = field(repr=False)

    def as_dict(self) -> dict:
        """JSON-ready summary (without the grid)."""
        return {'horizon': self.horizon, 'cost': self.cost, 'rms': list(self.rms),
                'paper': list(self.paper), 'case_horizons': list(self.case_horizons),
                'pair_horizons': dict(self.pair_horizons)}


def _paper_settings(disturbance: bool, duration: float, settings: Mapping[str, object] | None) -> dict:
    """Settings of one paper case: the defaults are the paper's gains, x0, reference and eq 27."""
    values = dict(settings or {})
    values['disturbance.enabled'] = disturbance
    values['duration'] = duration
    return values


def offline_table(duration: float = DEFAULT_HORIZON,
                  settings: Mapping[str, object] | None = None) -> Table3:
    """Run the paper's four cases with the offline simulator.

    Parameters
    ----------
    duration : float
        Horizon per case (s).
    settings : mapping, optional
        Extra :func:`flm_core.simulation.all_specs` overrides applied to all four cases (e.g.
        ``{'law': 'paper'}``); ``disturbance.enabled`` and ``duration`` are set per case.

    Returns
    -------
    Table3

    Raises
    ------
    FlmParameterError
        For an invalid duration or setting.
    """
    duration = SIMULATION_SPECS['duration'].validate(duration)
    rows = []
    used: dict = {}
    for controller, disturbance, paper in PAPER_CASES:
        result = simulate(controller, _paper_settings(disturbance, duration, settings))
        rows.append(TableRow(controller, disturbance, result.metrics['rms_error'], paper,
                             dict(result.metrics)))
        used = result.settings
    common = {name: used[name] for name in ('law', 'switching_gain', 'lambda', 'exponent',
                                             'initial_state', 'preset', 'reference.type')
              if name in used}
    return Table3(tuple(rows), duration, float(used['rate']), 'offline', common)


def cumulative_rms(error) -> np.ndarray:
    """RMS of ``error[:n]`` for every ``n = 1 .. N``: entry ``n - 1`` is the RMS over ``n`` samples.

    With samples at ``t_k = k dt``, entry ``n - 1`` is the ``rms_error`` of a run of horizon
    ``n dt``, since the run over ``[0, n dt)`` has exactly those samples.
    """
    error = np.asarray(error, dtype=float)
    return np.sqrt(np.cumsum(error ** 2) / np.arange(1, error.size + 1))


def fit_horizon(max_duration: float = 80.0, min_duration: float = 1.0,
                settings: Mapping[str, object] | None = None) -> HorizonFit:
    r"""Find the single horizon that best fits the paper's four RMS values.

    Each case is simulated once over ``max_duration``; the RMS over every shorter horizon
    ``[0, T)`` then follows from :func:`cumulative_rms`, so the grid is every sample time in
    ``[min_duration, max_duration]``. The cost is

    .. math:: J(T) = \sum_{i=1}^{4} \left(\frac{r_i(T) - p_i}{p_i}\right)^2

    with our RMS :math:`r_i(T)` and the paper's :math:`p_i`.

    Parameters
    ----------
    max_duration, min_duration : float
        The horizons searched (s).
    settings : mapping, optional
        Extra overrides for all four cases (e.g. ``{'rate': 100.0}``).

    Returns
    -------
    HorizonFit

    Raises
    ------
    ValueError
        If ``min_duration`` is not below ``max_duration``.
    """
    max_duration = SIMULATION_SPECS['duration'].validate(max_duration)
    if not (math.isfinite(min_duration) and 0.0 < min_duration < max_duration):
        raise ValueError(f"'min_duration' = {min_duration!r} must be in (0, max_duration = "
                         f'{max_duration:g})')
    curves = []
    grid = None
    for controller, disturbance, _ in PAPER_CASES:
        result = simulate(controller, _paper_settings(disturbance, max_duration, settings))
        curves.append(cumulative_rms(result.error))
        dt = result.time[1] - result.time[0]
        grid = (np.arange(result.time.size) + 1) * dt
    rms = np.array(curves)
    paper = np.array([p for *_, p in PAPER_CASES])
    keep = grid >= min_duration - 1e-12
    grid, rms = grid[keep], rms[:, keep]
    relative = (rms - paper[:, None]) / paper[:, None]
    costs = (relative ** 2).sum(axis=0)
    best = int(np.argmin(costs))
    case_horizons = tuple(float(grid[np.argmin(np.abs(relative[i]))]) for i in range(len(paper)))
    pairs = {}
    for name, wanted in (('without', False), ('with', True)):
        index = [i for i, (_, d, _) in enumerate(PAPER_CASES) if d == wanted]
        pairs[name] = float(grid[np.argmin((relative[index] ** 2).sum(axis=0))])
    return HorizonFit(float(grid[best]), float(costs[best]), tuple(float(v) for v in rms[:, best]),
                      tuple(float(v) for v in paper), case_horizons, pairs, grid, costs)


def _fmt(value: float | None, spec: str) -> str:
    return '-' if value is None else format(value, spec)


def _header(table: Table3) -> str:
    law = table.settings.get('law', '?')
    preset = table.settings.get('preset', '?')
    return (f'Table 3, RMS of theta - y_d (rad): {table.source}, law={law}, preset={preset}, '
            f'horizon {table.horizon:g} s at {table.rate:g} Hz')


def render_text(table: Table3) -> str:
    """Plain-text table for a terminal: case, our RMS, the paper's, their ratio."""
    lines = [_header(table),
             f"{'controller':<14}{'disturbance':<13}{'ours':>10}{'paper':>10}{'ours/paper':>12}"]
    for row in table.rows:
        lines.append(f"{row.name:<14}{'with' if row.disturbance else 'without':<13}"
                     f'{row.rms_error:>10.4f}{_fmt(row.paper_rms, ".4f"):>10}'
                     f'{_fmt(row.ratio, ".3f"):>12}')
    return '\n'.join(lines)


def render_markdown(table: Table3) -> str:
    """The same table as GitHub markdown (for docs/table3.md and reports)."""
    lines = [f'*{_header(table)}*', '',
             '| controller | disturbance | ours (rad) | paper (rad) | ours / paper |',
             '|---|---|---:|---:|---:|']
    for row in table.rows:
        lines.append(f"| {row.name} | {'with' if row.disturbance else 'without'} | "
                     f'{row.rms_error:.4f} | {_fmt(row.paper_rms, ".4f")} | '
                     f'{_fmt(row.ratio, ".3f")} |')
    return '\n'.join(lines)


def render_fit_text(fit: HorizonFit, labels: Sequence[str] | None = None) -> str:
    """Plain-text summary of a :class:`HorizonFit`."""
    labels = labels or [f"{CONTROLLER_LABELS[c]} {'with' if d else 'without'}"
                        for c, d, _ in PAPER_CASES]
    lines = [f'best single horizon T = {fit.horizon:g} s '
             f'(sum of squared relative errors {fit.cost:.4f}, '
             f'searched {fit.grid[0]:g}..{fit.grid[-1]:g} s)',
             f"{'case':<22}{'ours(T)':>10}{'paper':>10}{'rel. err':>10}{'T alone':>10}"]
    for label, ours, paper, alone in zip(labels, fit.rms, fit.paper, fit.case_horizons):
        lines.append(f'{label:<22}{ours:>10.5f}{paper:>10.4f}{ours / paper - 1:>+10.3f}'
                     f'{alone:>9.2f}s')
    lines.append(f"pairs: without disturbance T = {fit.pair_horizons['without']:g} s, "
                 f"with disturbance T = {fit.pair_horizons['with']:g} s")
    return '\n'.join(lines)

