"""Offline analysis of recorded runs: a bag in, the samples, settings and metrics of ``flm sim`` out.

:func:`analyze_bag` reads one recording (a bag, a rosbag2-style folder or the files of a split
recording, :func:`flm_tools.bag.open_bag`) and returns a :class:`RunRecord`, a
:class:`~flm_core.simulation.SimulationResult` with extra fields, so the plots and tables take
a recorded run and an offline simulation alike.

Samples
    One sample per header stamp ``t_k`` of ``flm/joint_states`` (the true state), with the
    applied voltage (the next state's ``effort[0]``, or ``flm/applied_voltage`` in bags of the
    earlier contract), ``flm/voltage_command``, the reference and the controller's seven
    internals aligned by stamp (:mod:`flm_tools.alignment`). A sample needs the state, the
    applied voltage and ``y_d`` (or the controller's ``error``); stamps missing one are counted,
    not guessed. When the plant's ``stop_time`` is positive only ``t_k < stop_time`` are samples
    and the state at ``stop_time`` is :attr:`final_state`, exactly the horizon of ``flm sim``. A
    stamp that goes back (the plant was reset) starts a new run; the last run in the bag is
    analysed, or the one asked for (``run``): on every topic its own run of stamps (the k-th
    time they start over, as the states'), the reports logged before the next run's first state,
    the parameters logged up to its last state (those sent between two runs are the next run's).
    Time that goes back and then returns to where it was (two plants publishing on one topic) is
    refused. Nothing here needs ``/clock`` (the plant sends it every ``clock_decimation`` samples
    only).

Reference and internals
    As recorded on ``flm/reference`` and ``flm/controller_state`` when the bag has them. A
    controller without ``publish_internals`` does not publish them: they are recomputed by
    replaying its law (:func:`flm_core.law_replay.replay_law`) over the states it answered (the
    stamps of ``flm/voltage_command``, the states of its ``state_topic``) with its parameter
    snapshots, each replayed voltage checked bit for bit against the recorded command.
    :attr:`RunRecord.internals_source` says which; where the replay cannot match the commands
    (an unknown law, a renamed node, missing parameters, a change not in the bag) the internals
    are NaN from there and :attr:`RunRecord.warning` says so in one line.

Configuration
    The parameters of every node come from ``flm/node_parameters`` (each node's full set,
    latched, re-published after every change); the snapshot in force when the analysed run
    starts gives :attr:`~flm_core.simulation.SimulationResult.settings`, and later snapshots
    give :attr:`RunRecord.parameter_changes`. The controller is the node with controller gains
    (``csmc_node`` -> ``csmc``), the disturbance the plant's ``disturbance.enabled``.

Health
    The plant's and the recorder's counters from ``/diagnostics`` (:mod:`flm_tools.health`).

Metrics are :func:`flm_core.metrics.compute_metrics` of the samples (from ``t0`` on), the
definition ``flm sim`` uses, so a lockstep run's bag reproduces the offline simulator.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_core.errors import BagError
from flm_core.law_replay import INTERNAL_NAMES, ReplayReport, replay_law
from flm_core.metrics import compute_metrics
from flm_core.simulation import SimulationResult
from flm_ros_common.interface import JOINT_NAMES, NAMESPACE, REFERENCE_NAMES, TOPIC_SPECS
from flm_tools.alignment import (
    AlignedTopic,
    ControllerState,
    NamedValues,
    StateRun,
    align,
    first_effort,
    joint_state_decoder,
    joint_values,
    rate_from_stamps,
)
from flm_tools.bag import BagMessage, decode, open_bag
from flm_tools.health import (
    CONTROLLER_MARKERS,
    PLANT_COUNTERS,
    RealtimeAccounting,
    collect_counters,
    own_plant_status,
    realtime_accounting,
    rig_integrity,
)

__all__ = [
    'PLANT_COUNTERS',
    'ParameterChange',
    'RealtimeAccounting',
    'RunRecord',
    'analyze_bag',
    'analyze_runs',
    'analyze_bags',
    'own_plant_status',
    'parameter_value',
    'realtime_accounting',
    'rig_integrity',
]

#: The topics read, by role: ``<prefix>/flm/<suffix>``. ``applied_voltage`` is in bags of the
#: earlier contract only (the states' effort carries it now); ``observer_state`` is what an
#: observer rig's controller feeds back.
_ROLES = {
    'joint_states': 'joint_states',
    'applied_voltage': 'applied_voltage',
    'voltage_command': 'voltage_command',
    'reference': 'reference',
    'controller_state': 'controller_state',
    'observer_state': 'observer/joint_states',
    'node_parameters': 'node_parameters',
}
_PARAMETER_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                     5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                     8: 'double_array_value', 9: 'string_array_value'}


@dataclass(frozen=True)
class ParameterChange:
    """One parameter of one node changed during the recording."""

    log_time: int
    """Receive time of the snapshot that shows the change (ns, the bag's clock)."""
    stamp: int
    """The snapshot's stamp on the node's clock (ns; sim time for a sim-time node)."""
    node: str
    name: str
    old: object
    new: object


@dataclass
class RunRecord(SimulationResult):
    """A run read back from a bag: :class:`SimulationResult`'s fields and what only a bag has.

    Attributes
    ----------
    path : Path
        The bag.
    label : str
        ``'ismc, disturbance'`` / ``'csmc, no disturbance'``.
    disturbance : bool
        The plant's ``disturbance.enabled`` when the run started.
    controller_node : str
        Fully qualified name of the controller node (``''`` if none recorded).
    parameters : dict
        ``{node: {name: value}}`` in force when the run started.
    parameter_changes : list of ParameterChange
        Changes during the run, in order.
    counters : dict
        Plant and recorder counters (see the module docstring); absent ones are missing.
    duplicate_samples : int
        Messages dropped as re-sends of a stamp already seen (all aligned topics).
    incomplete_samples : int
        State stamps without an applied voltage or a reference (not samples).
    unanswered_samples : int
        Of those, the states the controller did not answer (no reference, no controller state):
        a realtime controller that falls behind answers the newest state it holds and skips the
        others; the plant counts them as late or missing commands.
    missing_samples : int
        Stamps missing from the run's grid ``t_0 + k / rate``: lost messages.
    leading_missing_samples : int
        Samples ``k = 0, 1, ...`` before the run's first state (sample 0 is at t = 0, also after
        a reset): the bag starts late (see :attr:`warning`).
    runs_in_bag : int
        Runs (separated by plant resets) in the bag.
    run_index : int
        Which of them this record is (0 for the first).
    run_window : tuple of (int, int or None)
        Log times (ns) of the run's first state and of the next run's (None: the bag's last run).
    complete : bool
        False if the bag was truncated (see :attr:`warning`).
    warning : str or None
        The reader's note on a truncated bag.
    t0 : float
        Metrics are over ``time >= t0``.
    internals : ndarray, shape (N, 7)
        The controller's internals at each sample, columns
        :data:`~flm_core.law_replay.INTERNAL_NAMES` (``error`` .. ``voltage``; NaN where unknown).
    internals_source : str
        ``'recorded'`` (``flm/controller_state``) or ``'recomputed'`` (the law replayed).
    replay : ReplayReport or None
        What the replay reproduced (recomputed internals only).
    applied_source : str
        ``'effort'`` (the states carry the applied voltage) or ``'topic'``
        (``flm/applied_voltage``, bags of the earlier contract).
    """

    path: Path = Path()
    label: str = ''
    disturbance: bool = False
    controller_node: str = ''
    parameters: dict = field(default_factory=dict)
    parameter_changes: list = field(default_factory=list)
    counters: dict = field(default_factory=dict)
    duplicate_samples: int = 0
    incomplete_samples: int = 0
    unanswered_samples: int = 0
    missing_samples: int = 0
    leading_missing_samples: int = 0
    runs_in_bag: int = 1
    run_index: int = 0
    run_window: tuple = (0, None)
    complete: bool = True
    warning: str | None = None
    t0: float = 0.0
    internals: np.ndarray | None = None
    internals_source: str = ''
    replay: ReplayReport | None = None
    applied_source: str = ''


def parameter_value(value) -> object:
    """The Python value of a decoded ``rcl_interfaces/ParameterValue`` (None if not set)."""
    name = _PARAMETER_FIELDS.get(int(getattr(value, 'type', 0)))
    if name is None:
        return None
    result = getattr(value, name)
    if isinstance(result, (bytes, bytearray)):
        return bytes(result)
    if isinstance(result, (list, tuple)) or hasattr(result, 'tolist'):
        return list(result.tolist() if hasattr(result, 'tolist') else result)
    return result


def analyze_bag(path, t0: float = 0.0, run: int | None = None) -> RunRecord:
    """Analyse one recorded run: the bag's last, or its run ``run``.

    The bag is read once, each message decoded to its few numbers as it comes, so the memory
    needed is that of the samples (a few times the arrays returned), not of the bag.

    Parameters
    ----------
    path : str, Path or list of them
        The bag: one MCAP file, a rosbag2-style folder (``metadata.yaml`` and its ``.mcap``
        files), the name a split recording was asked for (``run.mcap`` for ``run_0.mcap``,
        ``run_1.mcap``, ...), or a list of the files of one recording. The files of a folder
        or a split recording are read in order as one recording (see
        :func:`flm_tools.bag.bag_files`).
    t0 : float
        Compute the metrics over samples with ``time >= t0`` (s), e.g. to skip the transient.
    run : int, optional
        Which run of a bag with plant resets (0 for the first, :attr:`RunRecord.runs_in_bag`
        of them); by default the last.

    Returns
    -------
    RunRecord

    Raises
    ------
    BagError
        If the bag cannot be read, holds none of the flm topics, names its joints otherwise
        than the flm plant (a foreign bag on our topic names), holds no complete sample, has no
        run ``run``, or ``t0`` leaves no sample.
    ValueError
        If ``run`` is negative.
    """
    if run is not None and (isinstance(run, bool) or not isinstance(run, (int, np.integer))
                            or run < 0):
        raise ValueError(f'run must be a run index >= 0 (0 for the first), not {run!r}')
    scan = _scan(path, StateRun(joint_state_decoder(), keep=run))
    states = scan.states
    if run is not None and run >= states.runs:
        runs = f'{states.runs} runs (plant resets)' if states.runs > 1 else '1 run'
        raise BagError(f'{scan.reader.path} holds {runs}, no run {run} (0 is the first)')
    return _record(scan, states, t0, run, release=True)


def analyze_runs(path, t0: float = 0.0) -> list[RunRecord | BagError]:
    """Analyse every run of a bag with plant resets, from one read of it.

    Each item is what :func:`analyze_bag` with ``run=k`` gives (the last: with the default), or
    the :class:`~flm_core.errors.BagError` it raises for that run alone.

    Raises
    ------
    BagError
        For what refuses the whole bag (as :func:`analyze_bag`).
    """
    scan = _scan(path, StateRun(joint_state_decoder(), every=True))
    last = scan.states.runs - 1
    results: list[RunRecord | BagError] = []
    for index in range(last + 1):
        try:
            results.append(_record(scan, scan.states.only(index), t0,
                                   None if index == last else index, release=index == last))
        except BagError as error:
            results.append(error)
    return results


@dataclass
class _Scan:
    """What one read of a bag collected for :func:`_record`."""

    reader: object
    states: StateRun
    aligned: dict
    snapshots: list
    diagnostics: list
    prefix: str


def _scan(path, states: StateRun) -> _Scan:
    """Read the bag once into ``states`` and the aligned topics' buffers, refusing what is no
    run of this rig (see :func:`analyze_bag`).
    """
    reader = open_bag(path)
    base: list[str] = []
    roles_of: dict[str, str | None] = {}

    def role_of(topic: str) -> str | None:
        role = roles_of.get(topic, '')
        if role != '':
            return role
        role = 'diagnostics' if topic == TOPIC_SPECS['diagnostics'].name else None
        for name, suffix in _ROLES.items():
            ending = f'/{NAMESPACE}/{suffix}'
            if topic.endswith(ending):
                prefix = topic[:-len(ending)]
                if not base:
                    base.append(prefix)
                role = name if prefix == base[0] else None
                break
        roles_of[topic] = role
        return role

    aligned = {
        'applied_voltage': AlignedTopic(joint_state_decoder(), first_effort, 1),
        'voltage_command': AlignedTopic(joint_state_decoder(), first_effort, 1),
        'reference': AlignedTopic(joint_state_decoder(), NamedValues(REFERENCE_NAMES), 3),
        'controller_state': AlignedTopic(joint_state_decoder(), ControllerState(),
                                         len(INTERNAL_NAMES), flagged=True),
        'observer_state': AlignedTopic(joint_state_decoder(), joint_values, 4),
    }
    snapshots: list[BagMessage] = []
    diagnostics: list[BagMessage] = []
    handlers = {'joint_states': states.add, 'node_parameters': snapshots.append,
                'diagnostics': diagnostics.append,
                **{role: buffer.add for role, buffer in aligned.items()}}
    by_channel: dict[int, tuple] = {}

    for message in reader.messages(lambda topic: role_of(topic) is not None):
        channel = message.channel
        entry = by_channel.get(channel.id)
        if entry is None or entry[0] is not channel:
            if not channel.is_ros2:
                raise BagError(f'{reader.path}: {message.topic} is not CDR with a ros2msg schema '
                               f'({channel.message_encoding!r}); not a bag of ours')
            entry = by_channel[channel.id] = (channel, handlers[role_of(channel.topic)])
        entry[1](message)
    del handlers, by_channel  # they hold the buffers: align releases them one by one

    if not any(role_of(c.topic) == 'joint_states' for c in reader.channels.values()):
        found = ', '.join(sorted({c.topic for c in reader.channels.values()})) or 'no topics'
        what = 'no messages at all' if reader.message_count == 0 else f'only {found}'
        raise BagError(f'{reader.path} holds none of the flm topics (no .../{NAMESPACE}/'
                       f'joint_states): {what}')
    if states.foreign is not None:
        topic = next(c.topic for c in reader.channels.values()
                     if role_of(c.topic) == 'joint_states')
        raise BagError(f"{reader.path}: {topic} carries the joints {', '.join(states.foreign) or '(none)'}"
                       f", not {', '.join(JOINT_NAMES)} as the flm plant names them: not a run of "
                       'this rig, not analysed')
    if states.returns:
        topic = next(c.topic for c in reader.channels.values()
                     if role_of(c.topic) == 'joint_states')
        end, back, ahead = (stamp * 1e-9 for stamp in states.first_return)
        raise BagError(f'{reader.path}: {topic} interleaves two timelines (time went back and '
                       f'came forward again {states.returns} times, first {end:.3f} s -> {back:.3f} s '
                       f'-> {ahead:.3f} s): two plants published on one graph, not plant resets; '
                       'not analysed')
    if not states.runs:
        what = 'no messages' if not states.messages else f'{states.bad} malformed messages'
        raise BagError(f'{reader.path} has {what} on its {NAMESPACE}/joint_states topic: '
                       'nothing to analyse')
    return _Scan(reader, states, aligned, snapshots, diagnostics, base[0])


def _record(scan: _Scan, run: StateRun, t0: float, wanted: int | None,
            release: bool = False) -> RunRecord:
    """The record of the run ``run`` holds (``wanted``: its index, None for the bag's last run
    analysed by default); with ``release`` the scan's topic buffers go as they are used (its
    last record).
    """
    reader = scan.reader
    if release:
        aligned, scan.aligned = scan.aligned, {}
    else:
        aligned = dict(scan.aligned)
    snapshots, diagnostics = scan.snapshots, scan.diagnostics
    bad_states = run.bad
    if wanted is not None:
        apart = {role: buffer.runs for role, buffer in aligned.items()
                 if buffer.runs not in (0, run.runs)}
        if apart:
            role, runs = min(apart.items())
            raise BagError(f'{reader.path}: the stamps of its {NAMESPACE}/{_ROLES[role]} make '
                           f'{runs} runs where its states make {run.runs} (a run without it?): '
                           f'run {wanted} not analysed')
    start, end = run.start_log_time, run.end_log_time
    if end is not None:
        # A run before the last: what was logged once the next run had started is not its own,
        # nor the parameters set for the next run after this one's last state.
        snapshots = [m for m in snapshots if m.log_time <= run.last_log_time]
        diagnostics = [m for m in diagnostics if m.log_time < end]

    latest, changes, start_snapshot, published = _parameters(snapshots, start)
    plant_node, plant = _find_plant(start_snapshot)
    controller_node, controller = _find_controller(start_snapshot)
    kind = _controller_kind(controller_node)
    stop_time = float(latest.get(plant_node, plant).get('stop_time', 0.0) or 0.0)
    rate = float(plant.get('rate', 0.0)) or rate_from_stamps(np.frombuffer(run.stamps,
                                                                           dtype=np.int64))
    timeline = [(0, controller)] + [(stamp, values) for log_time, stamp, values
                                    in published.get(controller_node, ()) if log_time > start]
    feedback, recompute = _recompute(kind, controller_node, controller, timeline, scan.prefix)
    samples = align(run, aligned, round(stop_time * 1e9) if stop_time > 0.0 else None,
                    start if run.runs > 1 else None, round(1e9 / rate) if rate else 0,
                    feedback, recompute, index=wanted)
    del aligned
    if samples is None:
        raise BagError(f'{reader.path} has no complete sample (state, applied voltage and '
                       'reference with the same stamp): nothing to analyse')
    time, states, voltage, commanded, references, error, internals = samples.arrays
    final_state, n = samples.final_state, len(time)

    selected = time >= t0 - 1e-12
    if not selected.any():
        raise BagError(f'--t0 {t0:g} s leaves no sample: the run ends at {time[-1]:g} s')
    metrics = compute_metrics(time[selected], error[selected], voltage[selected],
                              states[selected, 1])

    settings = {**plant, **controller}
    settings['rate'] = rate
    if stop_time > 0.0:
        settings['duration'] = stop_time
    else:
        settings['duration'] = n / rate if rate else float(time[-1] - time[0])
    disturbance = bool(plant.get('disturbance.enabled', False))
    settings['disturbance.enabled'] = disturbance
    missing = leading = 0
    if rate:
        grid = round((samples.last - samples.first) * 1e-9 * rate) + 1
        missing = max(0, grid - samples.seen)
        leading = max(0, round(samples.states_from * 1e-9 * rate))
    label = f"{kind}, {'disturbance' if disturbance else 'no disturbance'}"
    record = RunRecord(
        controller=kind, time=time, states=states, voltage=voltage, command=commanded,
        reference=references, error=error, sliding=internals[:, 3].copy(),
        final_state=final_state,
        settings=settings, metrics=metrics, path=reader.path, label=label,
        disturbance=disturbance, controller_node=controller_node,
        parameters={node: dict(values) for node, values in start_snapshot.items()},
        parameter_changes=[c for c in changes if c.log_time >= start],
        counters=collect_counters(diagnostics, reader.metadata, start, bad_states, plant_node),
        duplicate_samples=run.duplicates + samples.duplicates,
        incomplete_samples=samples.incomplete, unanswered_samples=samples.unanswered,
        missing_samples=missing,
        leading_missing_samples=leading, runs_in_bag=run.runs,
        run_index=run.runs - 1 if wanted is None else wanted, run_window=(start, end),
        complete=reader.complete,
        warning=reader.warning, t0=t0, internals=internals,
        internals_source='recorded' if samples.recomputed is None else 'recomputed',
        replay=samples.recomputed, applied_source=samples.applied_from)
    late_start = _late_start(leading, samples.states_from, samples.topics_from, rate, scan.prefix)
    trouble = rig_integrity(latest, record.counters)
    inexact = ('' if record.replay is None or record.replay.exact else
               f'{controller_node or "the controller"}: {record.replay.describe()}')
    record.warning = '; '.join(filter(None, (record.warning, late_start, trouble, inexact))) or None
    return record


def _late_start(leading: int, states_from: int, topics_from: Mapping[str, int], rate: float,
                prefix: str) -> str:
    """What to say of a run whose states start after sample 0 ('' if they do not).

    The other topics' first samples tell a recorder that started late (all of them late alike)
    from states lost at the start (commands from sample 0 on, e.g. a recorder that had not yet
    matched the plant's writer).
    """
    if not leading:
        return ''
    text = (f'the run\'s states start at sample {leading} ({states_from * 1e-9:g} s), not 0: '
            f'{leading} leading samples are missing')
    earlier = {role: stamp for role, stamp in topics_from.items() if stamp < states_from}
    if earlier:
        role = min(earlier, key=lambda r: (earlier[r], r))
        text += (f' ({prefix}/{NAMESPACE}/{_ROLES[role]} has samples from '
                 f'{round(earlier[role] * 1e-9 * rate)} on)')
    return text


def analyze_bags(paths: Iterable, t0: float = 0.0) -> list[RunRecord]:
    """:func:`analyze_bag` of each path, in order (the first bad bag raises)."""
    return [analyze_bag(path, t0) for path in paths]


# --------------------------------------------------------------------------------------------
# Parameters


def _parameters(snapshots: list[BagMessage], start: int):
    """Per-node parameters: every node's latest, the changes, those in force at log time
    ``start``, and every snapshot of each node as ``(log_time, stamp, values)`` in log order.
    """
    latest: dict[str, dict] = {}
    at_start: dict[str, dict] = {}
    changes: list[ParameterChange] = []
    published: dict[str, list] = {}
    for message in sorted(snapshots, key=lambda m: m.log_time):
        try:
            event = decode(message)
        except BagError:
            continue
        node = str(event.node)
        values = {str(p.name): parameter_value(p.value) for p in event.new_parameters}
        previous = latest.get(node)
        stamp = event.stamp.sec * 1_000_000_000 + event.stamp.nanosec
        if previous is not None:
            for name, value in values.items():
                if previous.get(name) != value:
                    changes.append(ParameterChange(message.log_time, stamp, node, name,
                                                   previous.get(name), value))
        latest[node] = values
        published.setdefault(node, []).append((message.log_time, stamp, values))
        if message.log_time <= start or node not in at_start:
            at_start[node] = values
    return latest, changes, at_start, published


def _recompute(kind: str, node: str, values: Mapping[str, object], timeline: list,
               prefix: str):
    """The role of the states ``node`` fed back, and the ``recompute`` of :func:`align`.

    ``recompute`` replays the law ``kind`` over the answered stamps with ``timeline`` (the
    controller's snapshots, the first in force at the run's start; :func:`replay_law`). The
    feedback is the controller's ``state_topic`` resolved in its namespace; a topic that is not
    one of the rig's recorded states, or a bag without controller parameters, gives NaN
    internals and a report that says why.
    """
    topic = str(values.get('state_topic', f'{NAMESPACE}/joint_states'))
    if not topic.startswith('/'):
        topic = f"{node.rsplit('/', 1)[0] if '/' in node else ''}/{topic}"
    feedback = {f'{prefix}/{NAMESPACE}/{_ROLES[role]}': role
                for role in ('joint_states', 'observer_state')}.get(topic)
    if not node:
        reason = 'the bag has no parameters of a controller'
    elif ' and ' in node:
        reason = f'{node} both drove the plant (which answered is not known)'
    elif feedback is None:
        reason = f'its state_topic {topic} is not a recorded state of this rig'
    else:
        reason = ''


    def recompute(stamps: np.ndarray, states: np.ndarray, commands: np.ndarray):
        if not reason:
            replay = replay_law(kind, stamps, states, commands, timeline)
            return replay.reference, replay.internals, replay.report
        n = stamps.size
        report = ReplayReport(kind, n, 0, 0, 0, 0 if n else None,
                              int(stamps[0]) if n else None, reason, 0)
        return np.full((n, 3), math.nan), np.full((n, len(INTERNAL_NAMES)), math.nan), report

    return feedback or 'joint_states', recompute


def _find_plant(parameters: Mapping[str, dict]) -> tuple[str, dict]:
    for node, values in parameters.items():
        if 'disturbance.enabled' in values and 'stop_time' in values:
            return node, values
    return '', {}


def _find_controller(parameters: Mapping[str, dict]) -> tuple[str, dict]:
    found = [(node, values) for node, values in parameters.items()
             if all(name in values for name in CONTROLLER_MARKERS)]
    if len(found) == 1:
        return found[0]
    if not found:
        return '', {}
    nodes = ' and '.join(sorted(node for node, _ in found))
    return nodes, found[-1][1]


def _controller_kind(node: str) -> str:
    if not node:
        return 'unknown'
    names = [part.strip().rsplit('/', 1)[-1] for part in node.split(' and ')]
    kinds = [name[:-len('_node')] if name.endswith('_node') else name for name in names]
    return '+'.join(kinds)

