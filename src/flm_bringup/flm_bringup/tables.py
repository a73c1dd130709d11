"""Batches of runs through the ROS graph, and the tables made from their bags.

``flm table --ros`` (:func:`ros_table`: the paper's four cases), ``flm table --extended --ros``
(:func:`ros_extended_table`: issue 8's extended comparison) and issue 26's spillover study
(:func:`ros_spillover_table`). Each row runs as processes on a ROS domain of its own, in lockstep
(:func:`flm_bringup.runner.run_system`); the batch machinery (output directory, bag checks, one
retry, interrupts) is shared by the three.

Spillover: each row of :func:`flm_core.spillover.spillover_cases` runs as recorder, plant_node,
observer_node for the Kalman rows and the law's controller node, every node given every parameter
of the row by :func:`flm_core.simulation.node_parameters`, so a run is the offline row sample for
sample.

rclpy is imported only when a run starts (by the runner).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from flm_bringup import system as _system
from flm_bringup.errors import RunError
from flm_bringup.params import check_params_file, config_file, load_params_file
from flm_bringup.processes import say
from flm_bringup.runner import (
    ProgressBar,
    RunOutcome,
    RunSpec,
    analyze_outcome,
    run_system,
    sample_problems,
)
from flm_core.errors import ReportedInterrupt
from flm_core.extended import ExtendedVariant, check_feedbacks, row_settings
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
from flm_ros_common.interface import TOPIC_SPECS, TOPICS
from flm_tools import plots
from flm_tools.report import RunEntry, write_report

__all__ = [
    'TABLE_COMMAND_TIMEOUT',
    'prepare_out_dir',
    'OBSERVER_TROUBLE',
    'observer_problems',
    'RosTable',
    'ros_table',
    'RosExtendedTable',
    'node_parameters',
    'ros_extended_table',
    'RosSpilloverTable',
    'spillover_node_parameters',
    'ros_spillover_table',
]


#: The plant's watchdog (wall s) in ``flm table --ros``: a batch run must not depend on the
#: machine's load, and a controller that died is seen as a process exit anyway.
TABLE_COMMAND_TIMEOUT = 10.0


def _layout(compose: bool, loop: str) -> str:
    """How a batch's rig ran, for its report: ``loop`` names the nodes after the plant."""
    if compose:
        return (f'two processes, the recorder and composed_loop (plant_node and {loop} in one '
                'process on one executor: the same nodes, topics and bag as separate processes)')
    return f'separate processes: recorder, plant_node and {loop}'


def _watchdog_used(records) -> str:
    """The plant's ``command_timeout`` as the bags recorded it (``'10 s'``), for the report."""
    values = sorted({float(record.parameters.get('/plant_node', {}).get('command_timeout',
                                                                          TABLE_COMMAND_TIMEOUT))
                     for record in records})
    return ' / '.join(f'{value:g} s' for value in values) or f'{TABLE_COMMAND_TIMEOUT:g} s'


def _configured_watchdog() -> str:
    """``command_timeout`` of the installed config/plant_node.yaml (``'2 s'``), for the report."""
    try:
        value = load_params_file(config_file('plant_node.yaml'))['plant_node']['command_timeout']
    except (RunError, KeyError):
        return "the node's default"
    return f'{float(value):g} s'


def prepare_out_dir(out: str | os.PathLike[str]) -> Path | None:
    """Make ``out`` an empty directory; a non-empty one is moved aside, never deleted.

    Returns
    -------
    Path or None
        Where the previous contents went (``<out>-<its time>``), or ``None``.

    Raises
    ------
    RunError
        If ``out`` is a file or cannot be created.
    """
    from datetime import datetime

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunError(f'--out {out} exists and is not a directory')
    moved = None
    try:
        if out.is_dir() and any(out.iterdir()):
            stamp = datetime.fromtimestamp(out.stat().st_mtime).strftime('%Y%m%d-%H%M%S')
            moved = out.with_name(f'{out.name}-{stamp}')
            n = 1
            while moved.exists():
                n += 1
                moved = out.with_name(f'{out.name}-{stamp}-{n}')
            out.rename(moved)
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RunError(f'--out {out}: {error.strerror or error}') from None
    return moved


@dataclass
class _Case:
    """One run of a batch: bag stem, progress label, ``bag -> RunSpec``, and an extra bag check."""

    stem: str
    label: str
    spec: Callable[[Path], RunSpec]
    check: Callable[[Path], str] | None = None


def _bag_problems(record, bag: Path, duration: float, check: Callable[[Path], str] | None) -> str:
    problems = sample_problems(record, duration)
    if not problems and record.counters.get('watchdog_trips'):
        problems = (f"shows {record.counters['watchdog_trips']} watchdog trip(s): the "
                    'plant stepped without waiting for its controller')
    if not problems and check is not None:
        problems = check(bag)
    return problems


def _run_cases(cases: Sequence[_Case], out: Path, duration: float, bar: ProgressBar,
               ) -> tuple[list[RunOutcome], list]:
    """Run a batch in order: ``<out>/<stem>.mcap`` each, logs in ``<out>/logs/<stem>``.

    A bag that misses samples, shows a watchdog trip or fails the case's own check is kept as
    ``logs/<stem>/<stem>.rejected.mcap`` and the case is run once more; a second failure is a
    :class:`RunError`. On Ctrl-C or SIGTERM the finished bags are kept and the running case's is
    renamed ``*.interrupted.mcap``, then :class:`KeyboardInterrupt` propagates.

    Returns
    -------
    tuple
        The :class:`RunOutcome` and the :class:`~flm_tools.analysis.RunRecord` of each case.
    """
    outcomes: list[RunOutcome] = []
    records = []
    current: Path | None = None
    try:
        for case in cases:
            for attempt in (1, 2):
                current = out / f'{case.stem}.mcap'
                logs = out / 'logs' / (case.stem if attempt == 1 else f'{case.stem}-{attempt}')
                outcome = run_system(
                    case.spec(current),
                    progress=lambda sim, wall, label=case.label: bar.update(label, sim, duration, wall),
                    log_dir=logs, label='flm table')
                record = analyze_outcome(outcome)
                problems = _bag_problems(record, outcome.bag, duration, case.check)
                if not problems:
                    break
                rejected = logs / f'{case.stem}.rejected.mcap'
                current.rename(rejected)
                if attempt == 2:
                    raise RunError(f'{case.label}: the bag {problems} twice (kept as {rejected})')
                bar.done(f'{case.label}: the bag {problems}; running the case again '
                         f'(that bag is kept as {rejected})')
            outcomes.append(outcome)
            records.append(record)
            current = None
            bar.done(f'{case.label}: {duration:g} s of sim in {outcome.wall_time:.1f} s wall '
                     f'-> {outcome.bag}')
    except KeyboardInterrupt:
        kept = [o.bag for o in outcomes]
        text = (f'flm table: interrupted; every node stopped; {len(kept)} complete bag(s) kept'
                + (': ' + ', '.join(map(str, kept)) if kept else ''))
        if current is not None and current.exists():
            partial = current.with_suffix('.interrupted.mcap')
            current.rename(partial)
            text += f'; the interrupted case is in {partial}'
        bar.done(text)
        raise ReportedInterrupt from None
    return outcomes, records


#: Counters of observer_node's ``/diagnostics`` that mean its run is not the offline one.
OBSERVER_TROUBLE = ('missing_voltages', 'bad_measurements', 'irregular_samples', 'resets')


def observer_problems(bag: str | os.PathLike[str]) -> str:
    """What observer_node reported wrong during a recorded run, or ``''``.

    Its last ``/diagnostics`` report in the bag gives the counters of :data:`OBSERVER_TROUBLE`
    (counted since it started): a missed applied voltage, a malformed or irregular measurement or
    a restart make the estimate differ from the offline observer's.

    Raises
    ------
    RunError
        If the bag holds no report of observer_node.
    """
    from flm_core.errors import BagError
    from flm_tools.bag import BagReader, decode

    last: dict[str, str] | None = None
    try:
        for message in BagReader(bag).messages(lambda topic: topic == TOPIC_SPECS['diagnostics'].name):
            for status in decode(message).status:
                if str(status.name).endswith('observer_node: observer'):
                    last = {str(kv.key): str(kv.value) for kv in status.values}
    except BagError as error:
        raise RunError(f'cannot read {bag}: {error}') from None
    if last is None:
        return 'holds no /diagnostics report of observer_node'
    trouble = {name: last.get(name, '0') for name in OBSERVER_TROUBLE if last.get(name, '0') != '0'}
    if not trouble:
        return ''
    return 'shows observer_node ' + ', '.join(f'{name} = {value}' for name, value in trouble.items())


@dataclass
class RosTable:
    """What :func:`ros_table` produced."""

    table: object
    records: list
    outcomes: list
    figures: dict
    report: Path
    moved: Path | None = None


def ros_table(out: str | os.PathLike[str], duration: float, *, params_file: Path | None = None,
              command: str | None = None, offline_check: bool = True,
              progress_stream=None, compose: bool = True) -> RosTable:
    """Run the paper's four cases through the ROS graph and write bags, figures and report.md.

    One :func:`run_system` per case, in the paper's order, each on a fresh domain, in lockstep:
    ``<out>/<controller>_<nominal|disturbance>.mcap``, the processes' logs in ``<out>/logs``.
    Then every bag is analysed (:func:`flm_tools.analysis.analyze_bag`), the figures go to
    ``<out>/figures`` and ``<out>/report.md`` embeds the Table 3 comparison and the figures.

    Parameters
    ----------
    out : path
        Output directory; an existing non-empty one is first moved aside (:func:`prepare_out_dir`).
    duration : float
        Sim seconds per case (the table's horizon).
    params_file : Path, optional
        Extra parameter YAML for every node (as ``flm run --params``).
    command : str, optional
        The command line, for the report.
    offline_check : bool
        Also simulate the four cases offline and note the largest RMS difference in the report.
    progress_stream : file, optional
        Where the progress bar goes (stderr).
    compose : bool
        Run each rig's loop nodes in one process beside the recorder's
        (:func:`flm_bringup.system.rig_processes`; a batch's runs are bit for bit the same either
        way, composed they take about half the wall time); ``False``: a process per node.

    Returns
    -------
    RosTable

    Raises
    ------
    RunError
        If a case fails (the bags of the cases before it are kept).
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, after the nodes of the running case were stopped; the bags of the
        finished cases are kept, the running case's bag is renamed ``*.interrupted.mcap``.
    """
    from flm_core.simulation import PAPER_CASES
    from flm_core.table3 import Table3, TableRow, render_markdown
    from flm_tools.plots import write_figures
    from flm_tools.report import CONTROLLER_LABELS

    if not (math.isfinite(duration) and duration > 0.0):
        raise RunError(f'--duration must be a positive number of seconds, not {duration!r}')
    if params_file is not None:
        rigs = [_system.rig(controller) for controller, _, _ in PAPER_CASES]
        check_params_file(params_file, tuple(dict.fromkeys(n.executable for r in rigs for n in r)))
    out = Path(out)
    moved = prepare_out_dir(out)
    if moved is not None:
        say(f'flm table: moved the previous contents of {out} to {moved}')
    cases = list(PAPER_CASES)
    batch = []
    for index, (controller, disturbance, _) in enumerate(cases, start=1):
        label = (f"[{index}/{len(cases)}] {CONTROLLER_LABELS[controller]} "
                 f"{'with' if disturbance else 'without'} disturbance")
        batch.append(_Case(
            f"{controller}_{'disturbance' if disturbance else 'nominal'}", label,
            lambda bag, c=controller, d=disturbance: RunSpec(
                c, duration, bag, disturbance=d, mode='lockstep', params_file=params_file,
                plant_parameters={'command_timeout': TABLE_COMMAND_TIMEOUT}, compose=compose)))
    outcomes, records = _run_cases(batch, out, duration, ProgressBar(progress_stream))
    rows = tuple(TableRow(c, d, r.metrics['rms_error'], paper, dict(r.metrics))
                 for (c, d, paper), r in zip(cases, records))
    used = records[-1].settings
    common = {name: used[name] for name in ('law', 'switching_gain', 'lambda', 'exponent',
                                             'initial_state', 'preset', 'reference.type', 'mode')
              if name in used}
    table = Table3(rows, float(duration), float(used.get('rate', 0.0)), 'ros', common)
    figures = write_figures(records, out / 'figures')
    notes = [
        f'Each case ran on a ROS domain of its own as {_layout(compose, "csmc_node or ismc_node")}, '
        'the plant in lockstep: it steps from t_k only once the controller '
        'has answered the state stamped t_k, so the run does not depend on the machine\'s load '
        f'(its watchdog, command_timeout, was {_watchdog_used(records)} for this batch run; '
        f'config/plant_node.yaml sets {_configured_watchdog()}).',
        'Numbers and figures come from the bags alone (flm analyze gives the same): one sample '
        'per header stamp of flm/joint_states, t_k < duration.',
    ]
    for record in records:
        faults = {k: v for k, v in record.counters.items()
                  if k in ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                           'recorder_lost_events', 'recorder_stamp_gaps') and v}
        if record.missing_samples or faults:
            notes.append(f'{record.label}: {record.missing_samples} samples missing from the bag, '
                         f'counters {faults}')
    if offline_check and params_file is None:
        from flm_core.simulation import simulate

        differences = [abs(simulate(c, {'duration': float(duration), 'disturbance.enabled': d})
                           .metrics['rms_error'] - r.metrics['rms_error'])
                       for (c, d, _), r in zip(cases, records)]
        notes.append(f'The offline simulator (flm table --offline --duration {duration:g}) gives the '
                     f'same RMS errors: largest difference {max(differences):.3g} rad.')
    runs = [RunEntry(f"{CONTROLLER_LABELS[c]} {'with' if d else 'without'} disturbance", o.bag,
                     o.wall_time, f'{len(r.time)} samples, ROS_DOMAIN_ID {o.domain_id}')
            for (c, d, _), o, r in zip(cases, outcomes, records)]
    report = write_report(
        out, title="Kumar & Ohri's Table 3 through the ROS graph",
        source=(f'The paper\'s four cases (C-SMC and I-SMC, without and with the eq 27 disturbance; '
                f'K = 5, lambda = 2, exponent 0.5, x(0) = [0.1, 0, 0, 0], y_d of eq 28) run through '
                f'the ROS 2 nodes for {duration:g} s of sim time each and recorded as MCAP bags.'),
        table_markdown=render_markdown(table), results=records, figures=figures, runs=runs,
        command=command, notes=notes)
    return RosTable(table, records, outcomes, figures, report, moved)


# --------------------------------------------------------------------------------------------------
# Issue 8's extended comparison through the ROS graph
# --------------------------------------------------------------------------------------------------

@dataclass
class RosExtendedTable:
    """What :func:`ros_extended_table` produced.

    Attributes
    ----------
    comparison : flm_core.extended.ExtendedComparison
        Rows from the bags (``source = 'ros'``), the same rows simulated offline in ``offline``.
    records : list of flm_tools.analysis.RunRecord
        The analysed bags, in row order.
    outcomes : list of RunOutcome
    figures : dict
        ``{name: png}`` of :func:`flm_tools.plots.plot_extended`.
    report : Path
        ``<out>/report.md``.
    moved : Path or None
        Where earlier contents of ``out`` went.
    """

    comparison: object
    records: list
    outcomes: list
    figures: dict
    report: Path
    moved: Path | None = None


def node_parameters(variant: ExtendedVariant, feedback: str,
                    conditions: Mapping[str, object] | None = None) -> dict[str, dict]:
    """Every parameter of the nodes that run one extended-table row over ROS, as the offline row
    uses them: :func:`flm_core.simulation.node_parameters` of the row's settings
    (:func:`flm_core.extended.row_settings`), plus the controller's ``state_topic`` (the
    observer's estimate or the true state).

    Parameters
    ----------
    variant : ExtendedVariant
        The law.
    feedback : str
        A name of :data:`flm_core.extended.FEEDBACKS`.
    conditions : mapping, optional
        Replaces :data:`flm_core.extended.EXTENDED_CONDITIONS`.

    Returns
    -------
    dict
        ``{executable: {parameter: value}}``.

    Raises
    ------
    FlmParameterError
        For an unknown feedback or an invalid setting.
    """
    check_feedbacks([feedback])
    return _row_node_parameters(variant.controller, row_settings(variant, feedback, 1.0, conditions))


def _row_node_parameters(controller: str, settings) -> dict[str, dict]:
    """:func:`flm_core.simulation.node_parameters` of one row's settings, and the controller's
    ``state_topic``: the observer's estimate when the row has an observer, else the true state.
    """
    nodes = simulation_node_parameters(controller, settings)
    nodes[f'{controller}_node']['state_topic'] = (
        TOPICS['observer_state'] if 'observer_node' in nodes else TOPICS['joint_states'])
    return nodes


def ros_extended_table(out: str | os.PathLike[str], duration: float, *,
                       variants: Sequence | None = None, feedbacks: Sequence[str] | None = None,
                       conditions: Mapping[str, object] | None = None, command: str | None = None,
                       progress_stream=None, compose: bool = True) -> RosExtendedTable:
    """Run issue 8's extended comparison through the ROS graph: bags, figures and report.md.

    Every row of :func:`flm_core.extended.extended_comparison` (a law with the true state or
    an observer) runs on a domain of its own, in lockstep (composed unless ``compose`` is false):
    recorder, plant_node, observer_node for the observer rows, and the law's controller node
    (``csmc_node``/``ismc_node``/``dcsmc_node``/``dismc_node``), every node given every parameter of
    the row by :func:`node_parameters` (bench preset, eq 27 disturbance, the
    fixed uncertainty draw, the same noise seed), so a run is the offline row sample for sample.
    Bags are ``<out>/<controller>_<feedback>.mcap``. Each bag is analysed
    (:func:`flm_tools.analysis.analyze_bag`) and checked as :func:`ros_table` checks its bags,
    plus observer_node's counters (:func:`observer_problems`); the metrics are
    :func:`flm_core.extended.tail_metrics` of the recorded samples, and the same rows are also
    simulated offline and shown beside them.

    Parameters
    ----------
    out : path
        Output directory; an existing non-empty one is first moved aside (:func:`prepare_out_dir`).
    duration : float
        Sim seconds per row.
    variants : sequence of ExtendedVariant, optional
        The laws (default :data:`flm_core.extended.VARIANTS`).
    feedbacks : sequence of str, optional
        Names of :data:`flm_core.extended.FEEDBACKS` (default all).
    conditions : mapping, optional
        Replaces :data:`flm_core.extended.EXTENDED_CONDITIONS` for every row.
    command : str, optional
        The command line, for the report.
    progress_stream : file, optional
        Where the progress bar goes (stderr).
    compose : bool
        Run each rig's loop nodes in one process beside the recorder's
        (:func:`flm_bringup.system.rig_processes`; a batch's runs are bit for bit the same either
        way, composed they take about half the wall time); ``False``: a process per node.

    Returns
    -------
    RosExtendedTable

    Raises
    ------
    RunError
        If a row fails (the bags of the rows before it are kept).
    FlmParameterError
        For an invalid setting in ``conditions`` (before anything starts).
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, as :func:`ros_table`.
    """
    from flm_core.extended import (
        EXTENDED_CONDITIONS,
        FEEDBACKS,
        TAIL_SECONDS,
        VARIANTS,
        ExtendedRow,
        check_feedbacks,
        comparison_from_rows,
        extended_comparison,
        render_extended_markdown,
        tail_metrics,
    )

    if not (math.isfinite(duration) and duration > 0.0):
        raise RunError(f'--duration must be a positive number of seconds, not {duration!r}')
    variants = tuple(VARIANTS if variants is None else variants)
    feedbacks = check_feedbacks(tuple(FEEDBACKS) if feedbacks is None else feedbacks)
    conditions = dict(EXTENDED_CONDITIONS if conditions is None else conditions)
    if not variants or not feedbacks:
        raise RunError('the extended table needs at least one controller and one feedback')
    rows = [(variant, feedback) for variant in variants for feedback in feedbacks]
    # Every row's parameters first: a bad setting fails before any process starts.
    parameters = {(v.label, f): node_parameters(v, f, conditions) for v, f in rows}
    out = Path(out)
    moved = prepare_out_dir(out)
    if moved is not None:
        say(f'flm table: moved the previous contents of {out} to {moved}')
    batch = []
    for index, (variant, feedback) in enumerate(rows, start=1):
        observed = 'observer_node' in parameters[variant.label, feedback]
        batch.append(_Case(
            f'{variant.controller}_{feedback}', f'[{index}/{len(rows)}] {variant.label} {feedback}',
            lambda bag, v=variant, o=observed, p=parameters[variant.label, feedback]: RunSpec(
                v.controller, duration, bag, mode='lockstep', observer=o, node_parameters=p,
                plant_parameters={'command_timeout': TABLE_COMMAND_TIMEOUT}, compose=compose),
            observer_problems if observed else None))
    outcomes, records = _run_cases(batch, out, duration, ProgressBar(progress_stream))

    table_rows = []
    for (variant, feedback), record in zip(rows, records):
        # What the analysis cannot tell from the controller's parameters: what it fed back.
        record.settings['feedback'] = FEEDBACKS[feedback]['feedback']
        observer = record.parameters.get('/observer_node')
        if observer is not None:
            record.settings['observer.type'] = observer.get('observer.type')
        table_rows.append(ExtendedRow(variant.label, variant.controller, feedback,
                                      tail_metrics(record), record))
    offline = extended_comparison(duration, feedbacks, variants, conditions)
    comparison = comparison_from_rows(table_rows, duration, conditions, variants, feedbacks,
                                      source='ros', offline=offline)
    figures = plots.plot_extended(comparison, out / 'figures')
    headings = {f'extended_{row.controller}_{row.feedback}': f'{row.label}, {row.feedback}'
                for row in comparison.rows}
    notes = [
        'Each row ran on a ROS domain of its own as '
        f'{_layout(compose, "observer_node (observer rows) and the controller node")} (an '
        'observer estimates the state from the encoder, the strain gauge and the applied voltage, '
        'and the controller feeds back flm/observer/joint_states), the plant in lockstep: it '
        'steps from t_k only once the controller has answered the state stamped t_k (watchdog '
        f'command_timeout {TABLE_COMMAND_TIMEOUT:g} s for this batch run).',
        'Every node got every parameter of its row (flm_bringup.tables.node_parameters): the bench '
        'preset, the eq 27 disturbance, the fixed uncertainty draw and noise seed of the offline '
        'table.',
        f'Metrics come from the bags alone: one sample per header stamp of flm/joint_states, '
        f't_k < duration; the deflection metrics over the last {TAIL_SECONDS:g} s.',
        f'The offline simulator (flm table --extended --duration {duration:g}) gives the same rows: '
        f'largest difference over every run and metric {comparison.largest_difference():.3g}.',
    ]
    for record in records:
        faults = {k: v for k, v in record.counters.items()
                  if k in ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                           'recorder_lost_events', 'recorder_stamp_gaps') and v}
        if record.missing_samples or faults:
            notes.append(f'{record.path.name}: {record.missing_samples} samples missing from the '
                         f'bag, counters {faults}')
    runs = [RunEntry(f'{v.label}, {f}', o.bag, o.wall_time,
                     f'{len(r.time)} samples, ROS_DOMAIN_ID {o.domain_id}')
            for (v, f), o, r in zip(rows, outcomes, records)]
    conditions_text = ', '.join(f'{k} = {v}' for k, v in conditions.items())
    report = write_report(
        out, title='Beyond the paper (issue 8) through the ROS graph',
        source=(f"The paper's C-SMC and I-SMC against the link-damping D-CSMC and D-ISMC, each with "
                f'the true state and with an observer, run through the ROS 2 nodes for {duration:g} s '
                f'of sim time each ({conditions_text}) and recorded as MCAP bags.'),
        table_markdown=render_extended_markdown(comparison), table_heading='Extended comparison',
        results=records, figures=figures, runs=runs, command=command, notes=notes,
        headings=headings)
    return RosExtendedTable(comparison, records, outcomes, figures, report, moved)


# --------------------------------------------------------------------------------------------------
# Issue 26's spillover study through the ROS graph
# --------------------------------------------------------------------------------------------------

@dataclass
class RosSpilloverTable:
    """What :func:`ros_spillover_table` produced.

    Attributes
    ----------
    study : flm_core.spillover.SpilloverStudy
        Rows from the bags (``source = 'ros'``), the same rows simulated offline in ``offline``.
    records : list of flm_tools.analysis.RunRecord
        The analysed bags, in row order.
    outcomes : list of flm_bringup.runner.RunOutcome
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
    return _row_node_parameters(case.variant.controller, case.settings(1.0, conditions))


def ros_spillover_table(out: str | os.PathLike[str], duration: float, *,
                        cases: Sequence[SpilloverCase] | None = None, conditions=None,
                        command: str | None = None, progress_stream=None,
                        compose: bool = True) -> RosSpilloverTable:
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
    compose : bool
        Run each rig's loop nodes in one process beside the recorder's
        (:func:`flm_bringup.system.rig_processes`; a batch's runs are bit for bit the same either
        way, composed they take about half the wall time); ``False``: a process per node.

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
        say(f'flm table: moved the previous contents of {out} to {moved}')
    batch = []
    for index, (case, nodes) in enumerate(zip(cases, parameters), start=1):
        observed = 'observer_node' in nodes
        label = (f"[{index}/{len(cases)}] {case.variant.label} {case.feedback} {case.plant.label} "
                 f"{'dist' if case.disturbance else 'nodist'}")
        batch.append(_Case(
            case.key, label,
            lambda bag, c=case, o=observed, p=nodes: RunSpec(
                c.variant.controller, duration, bag, mode='lockstep', observer=o, node_parameters=p,
                plant_parameters={'command_timeout': TABLE_COMMAND_TIMEOUT}, compose=compose),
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
        'Each row ran on a ROS domain of its own as '
        f'{_layout(compose, "observer_node (Kalman rows) and the controller node")}, plant_node '
        'simulating the link the row says, the plant in lockstep (watchdog command_timeout '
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
