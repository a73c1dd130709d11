"""Studies run through the ROS graph, row by row: issue 26's spillover study.

Each row of :func:`flm_core.spillover.spillover_cases` runs as processes on a ROS domain of its own,
in lockstep (recorder, plant_node, observer_node for the Kalman rows, the law's controller node),
every node given every parameter of the row by :func:`flm_core.simulation.node_parameters`, so a
run is the offline row sample for sample; the batch machinery (bag checks, one retry, interrupts)
is :mod:`flm_bringup.launcher`'s, shared with ``flm table --ros`` and ``--extended --ros``.

rclpy is imported only when a run starts (by the launcher).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from flm_bringup.launcher import (
    TABLE_COMMAND_TIMEOUT,
    ProgressBar,
    RunError,
    RunSpec,
    _Case,
    _run_cases,
    _say,
    observer_problems,
    prepare_out_dir,
)
from flm_core.simulation import all_specs
from flm_core.simulation import node_parameters as simulation_node_parameters
from flm_core.spillover import (
    SPILLOVER_CONDITIONS,
    SpilloverCase,
    SpilloverRow,
    SpilloverStudy,
    classify,
    render_spillover_markdown,
    spillover_cases,
    spillover_metrics,
    spillover_study,
    study_from_rows,
)
from flm_ros_common.interface import TOPICS
from flm_tools import plots
from flm_tools.report import RunEntry, write_report

__all__ = ['RosSpilloverTable', 'spillover_node_parameters', 'ros_spillover_table']


@dataclass
class RosSpilloverTable:
    """What :func:`ros_spillover_table` produced.

    Attributes
    ----------
    study : flm_core.spillover.SpilloverStudy
        Rows from the bags (``source = 'ros'``), the same rows simulated offline in ``offline``.
    records : list of flm_tools.analysis.RunRecord
        The analysed bags, in row order.
    outcomes : list of flm_bringup.launcher.RunOutcome
    figures : dict
        ``{name: png}`` of :func:`flm_tools.plots.plot_spillover`.
    report : Path
        ``<out>/report.md``.
    moved : Path or None
        Where earlier contents of ``out`` went.
    """

    study: SpilloverStudy
    records: list
    outcomes: list
    figures: dict
    report: Path
    moved: Path | None = None


def spillover_node_parameters(case: SpilloverCase, conditions=None) -> dict[str, dict]:
    """Every parameter of the nodes of one spillover row, as the offline row uses them.

    :func:`flm_core.simulation.node_parameters` of the row's settings, plus the controller's
    ``state_topic`` (the observer's estimate or the true state).

    Raises
    ------
    FlmParameterError
        For an invalid setting.
    """
    nodes = simulation_node_parameters(case.variant.controller, case.settings(1.0, conditions))
    nodes[f'{case.variant.controller}_node']['state_topic'] = (
        TOPICS['observer_state'] if 'observer_node' in nodes else TOPICS['joint_states'])
    return nodes


def ros_spillover_table(out: str | os.PathLike[str], duration: float, *,
                        cases: Sequence[SpilloverCase] | None = None, conditions=None,
                        command: str | None = None, progress_stream=None) -> RosSpilloverTable:
    """Run the spillover study's rows through the ROS graph: bags, figures and report.md.

    Parameters
    ----------
    out : path
        Output directory; an existing non-empty one is first moved aside.
    duration : float
        Sim seconds per row.
    cases : sequence of SpilloverCase, optional
        Default every case of :func:`~flm_core.spillover.spillover_cases`.
    conditions : mapping, optional
        Replaces :data:`~flm_core.spillover.SPILLOVER_CONDITIONS`.
    command : str, optional
        The command line, for the report.
    progress_stream : file, optional
        Where the progress bar goes (stderr).

    Returns
    -------
    RosSpilloverTable

    Raises
    ------
    RunError
        If a row fails (the bags of the rows before it are kept).
    FlmParameterError
        For an invalid setting (before anything starts).
    KeyboardInterrupt
        On Ctrl-C or SIGTERM.
    """
    cases = tuple(spillover_cases() if cases is None else cases)
    conditions = dict(SPILLOVER_CONDITIONS if conditions is None else conditions)
    if not cases:
        raise RunError('the spillover table needs at least one row')
    # Every row's parameters first: a bad setting fails before any process starts.
    parameters = [spillover_node_parameters(case, conditions) for case in cases]
    out = Path(out)
    moved = prepare_out_dir(out)
    if moved is not None:
        _say(f'flm table: moved the previous contents of {out} to {moved}')
    batch = []
    for index, (case, nodes) in enumerate(zip(cases, parameters), start=1):
        observed = 'observer_node' in nodes
        label = (f"[{index}/{len(cases)}] {case.variant.label} {case.feedback} {case.plant.label} "
                 f"{'dist' if case.disturbance else 'nodist'}")
        batch.append(_Case(
            case.key, label,
            lambda bag, c=case, o=observed, p=nodes: RunSpec(
                c.variant.controller, duration, bag, mode='lockstep', observer=o, node_parameters=p,
                plant_parameters={'command_timeout': TABLE_COMMAND_TIMEOUT}),
            observer_problems if observed else None))
    outcomes, records = _run_cases(batch, out, duration, ProgressBar(progress_stream))
    rows = []
    for case, record in zip(cases, records):
        settings = case.settings(duration, conditions)
        limit = all_specs(str(settings['preset'])).resolve(settings)['deflection_limit']
        rows.append(SpilloverRow(case, spillover_metrics(record), classify(record, limit)))
    offline = spillover_study(duration, cases, conditions)
    study = study_from_rows(rows, duration, conditions, source='ros', offline=offline)
    figures = plots.plot_spillover(study, out / 'figures')
    notes = [
        'Each row ran as processes on a ROS domain of its own: recorder, plant_node (lumped or '
        'beam, as the row says), observer_node for the Kalman rows, and the controller node, the '
        'plant in lockstep (watchdog command_timeout '
        f'{TABLE_COMMAND_TIMEOUT:g} s for this batch run).',
        'The controllers and the observer design on the lumped nominal model (Table 1); the '
        'plant node simulates the row\'s link.',
        f'The offline simulator gives the same rows: largest difference over every run and metric '
        f'{study.largest_difference():.3g}.',
    ]
    runs = [RunEntry(case.key, outcome.bag, outcome.wall_time,
                     f'{len(record.time)} samples, ROS_DOMAIN_ID {outcome.domain_id}')
            for case, outcome, record in zip(cases, outcomes, records)]
    conditions_text = ', '.join(f'{k} = {v}' for k, v in conditions.items())
    report = write_report(
        out, title='Spillover: the paper\'s laws on a beam (issue 26) through the ROS graph',
        source=(f'Every law with the true state and with the Kalman observer, on the lumped link and '
                f'on the assumed-modes beam, run through the ROS 2 nodes for {duration:g} s of sim '
                f'time each ({conditions_text}) and recorded as MCAP bags.'),
        table_markdown=render_spillover_markdown(study), table_heading='Spillover study',
        results=records, figures=figures, runs=runs, command=command, notes=notes)
    return RosSpilloverTable(study, records, outcomes, figures, report, moved)
