"""Offline analysis of recorded runs: a bag in, the samples, settings and metrics of ``flm sim`` out.

:func:`analyze_bag` reads one bag (:mod:`flm_bringup.bag`) and returns a :class:`RunRecord`, a
:class:`~flm_bringup.simulation.SimulationResult` with extra fields, so the plots and tables take
a recorded run and an offline simulation alike.

Samples
    One sample per header stamp ``t_k`` of ``flm/joint_states`` (the true state): ``theta``,
    ``alpha`` and their rates. Messages with the same stamp (lockstep re-sends) are deduplicated,
    the last received kept, on every topic. The other topics are aligned by stamp:
    ``flm/applied_voltage`` (the voltage held over ``[t_k, t_k+1)``, stamped ``t_k``),
    ``flm/reference`` (``y_d``, ``y_d_dot``, ``y_d_ddot``), ``flm/voltage_command`` and
    ``flm/controller_state`` (``sliding``). A sample needs the state, the applied voltage and
    ``y_d`` (or the controller's ``error``); stamps missing one are counted, not guessed. When
    the plant's ``stop_time`` is positive only ``t_k < stop_time`` are samples and the state at
    ``stop_time`` is :attr:`final_state`, exactly the horizon of ``flm sim``. A stamp that goes back
    (the plant was reset) starts a new run; the last run in the bag is analysed.

Configuration
    The parameters of every node come from ``flm/node_parameters`` (each node's full set,
    latched, re-published after every change); the snapshot in force when the analysed run
    starts gives :attr:`~flm_bringup.simulation.SimulationResult.settings`, and later snapshots
    give :attr:`RunRecord.parameter_changes`. The controller is the node with controller gains
    (``csmc_node`` -> ``csmc``), the disturbance the plant's ``disturbance.enabled``.

Health
    The last ``/diagnostics`` report of the plant gives its counters (``watchdog_trips``,
    ``late_commands``, ``missing_commands``, ``rejected_commands``, ``saturated_samples``,
    ``interlock_trips``, ... as the plant names them, counted since the plant started); the
    recorder's own report (or its closing metadata) gives the drops it saw.

Metrics are :func:`flm_bringup.metrics.compute_metrics` of the samples (from ``t0`` on), the
definition ``flm sim`` uses, so a lockstep run's bag reproduces the offline simulator.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_bringup.bag import BagError, BagMessage, BagReader, decode, joint_state_from_cdr
from flm_bringup.metrics import compute_metrics
from flm_bringup.simulation import SimulationResult
from flm_plant.interface import CONTROLLER_STATE_NAMES, NAMESPACE, REFERENCE_NAMES

__all__ = [
    'PLANT_COUNTERS',
    'ParameterChange',
    'RunRecord',
    'analyze_bag',
    'analyze_bags',
    'parameter_value',
]

#: Plant counters reported by ``flm analyze`` (the plant's ``/diagnostics`` keys).
PLANT_COUNTERS = ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                  'saturated_samples', 'interlock_trips')
#: The recorder's drop counters (``/diagnostics`` and its ``flm_recorder_summary`` metadata).
RECORDER_COUNTERS = ('lost_events', 'stamp_gaps')

_ROLES = {
    'joint_states': 'joint_states',
    'applied_voltage': 'applied_voltage',
    'voltage_command': 'voltage_command',
    'reference': 'reference',
    'controller_state': 'controller_state',
    'node_parameters': 'node_parameters',
}
_PARAMETER_FIELDS = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                     5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                     8: 'double_array_value', 9: 'string_array_value'}
#: A controller node is recognised by parameters only the sliding-mode nodes declare.
_CONTROLLER_MARKERS = ('switching_gain', 'lambda')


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
    missing_samples : int
        Stamps missing from the run's grid ``t_0 + k / rate``: lost messages.
    runs_in_bag : int
        Runs (separated by plant resets) in the bag; the last one is this record.
    complete : bool
        False if the bag was truncated (see :attr:`warning`).
    warning : str or None
        The reader's note on a truncated bag.
    t0 : float
        Metrics are over ``time >= t0``.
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
    missing_samples: int = 0
    runs_in_bag: int = 1
    complete: bool = True
    warning: str | None = None
    t0: float = 0.0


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


class _Segment:
    """Per-stamp values of one run (between plant resets)."""

    def __init__(self, start_log_time: int) -> None:
        self.start_log_time = start_log_time
        self.states: dict[int, tuple] = {}
        self.duplicates = 0


def _keyed(target: dict, stamp: int, value) -> int:
    duplicate = stamp in target
    target[stamp] = value
    return int(duplicate)


def analyze_bag(path, t0: float = 0.0) -> RunRecord:
    """Analyse one recorded run.

    Parameters
    ----------
    path : str or Path
        The bag.
    t0 : float
        Compute the metrics over samples with ``time >= t0`` (s), e.g. to skip the transient.

    Returns
    -------
    RunRecord

    Raises
    ------
    BagError
        If the bag cannot be read, holds none of the flm topics, holds no complete sample, or
        ``t0`` leaves no sample.
    """
    reader = BagReader(path)
    base: list[str] = []
    roles_of: dict[str, str | None] = {}

    def role_of(topic: str) -> str | None:
        role = roles_of.get(topic, '')
        if role != '':
            return role
        role = 'diagnostics' if topic == '/diagnostics' else None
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

    segments: list[_Segment] = []
    by_role: dict[str, list[BagMessage]] = {r: [] for r in ('applied_voltage', 'voltage_command',
                                                           'reference', 'controller_state')}
    snapshots: list[BagMessage] = []
    diagnostics: list[BagMessage] = []
    last_state_stamp = None
    bad_states = 0
    state_topics = 0

    for message in reader.messages(lambda topic: role_of(topic) is not None):
        role = role_of(message.topic)
        if not message.channel.is_ros2:
            raise BagError(f'{reader.path}: {message.topic} is not CDR with a ros2msg schema '
                           f'({message.channel.message_encoding!r}); not a bag of ours')
        if role == 'joint_states':
            state_topics += 1
            state = _joint_state(message)
            if state is None or len(state[2]) < 2:
                bad_states += 1
                continue
            stamp, _, position, velocity, _ = state
            if last_state_stamp is None or stamp < last_state_stamp:
                segments.append(_Segment(message.log_time))
            last_state_stamp = stamp
            velocity = velocity if len(velocity) >= 2 else (math.nan, math.nan)
            segment = segments[-1]
            segment.duplicates += _keyed(segment.states, stamp,
                                         (position[0], position[1], velocity[0], velocity[1]))
        elif role == 'node_parameters':
            snapshots.append(message)
        elif role == 'diagnostics':
            diagnostics.append(message)
        else:
            by_role[role].append(message)

    if not any(role_of(c.topic) == 'joint_states' for c in reader.channels.values()):
        found = ', '.join(sorted({c.topic for c in reader.channels.values()})) or 'no topics'
        what = 'no messages at all' if reader.message_count == 0 else f'only {found}'
        raise BagError(f'{reader.path} holds none of the flm topics (no .../{NAMESPACE}/'
                       f'joint_states): {what}')
    if not segments:
        what = 'no messages' if not state_topics else f'{bad_states} malformed messages'
        raise BagError(f'{reader.path} has {what} on its {NAMESPACE}/joint_states topic: '
                       'nothing to analyse')
    segment = segments[-1]
    start = segment.start_log_time

    def current(messages: list[BagMessage]) -> list[BagMessage]:
        return [m for m in messages if m.log_time >= start] if len(segments) > 1 else messages

    applied, duplicates = _named(current(by_role['applied_voltage']), 'effort', 0)
    command, more = _named(current(by_role['voltage_command']), 'effort', 0)
    duplicates += more
    reference, more = _values(current(by_role['reference']), REFERENCE_NAMES)
    duplicates += more
    internals, more = _values(current(by_role['controller_state']), CONTROLLER_STATE_NAMES)
    duplicates += more
    duplicates += segment.duplicates

    latest, changes, start_snapshot = _parameters(snapshots, start)
    plant_node, plant = _find_plant(start_snapshot)
    controller_node, controller = _find_controller(start_snapshot)
    kind = _controller_kind(controller_node)
    stop_time = float(latest.get(plant_node, plant).get('stop_time', 0.0) or 0.0)
    rate = float(plant.get('rate', 0.0)) or _rate_from_stamps(segment.states)

    stamps = np.array(sorted(segment.states), dtype=np.int64)
    final_state = None
    if stop_time > 0.0:
        stop_ns = round(stop_time * 1e9)
        if stop_ns in segment.states:
            final_state = np.array(segment.states[stop_ns], dtype=float)
        stamps = stamps[stamps < stop_ns]
    sample_stamps = []
    incomplete = 0
    for stamp in stamps.tolist():
        has_reference = stamp in reference or 'error' in internals.get(stamp, {})
        if stamp in applied and has_reference:
            sample_stamps.append(stamp)
        else:
            incomplete += 1
    if not sample_stamps:
        raise BagError(f'{reader.path} has no complete sample (state, applied voltage and '
                       'reference with the same stamp): nothing to analyse')
    n = len(sample_stamps)
    time = np.array(sample_stamps, dtype=np.int64) / 1e9
    states = np.array([segment.states[s] for s in sample_stamps], dtype=float)
    voltage = np.array([applied[s] for s in sample_stamps], dtype=float)
    commanded = np.array([command.get(s, math.nan) for s in sample_stamps], dtype=float)
    references = np.full((n, 3), math.nan)
    error = np.empty(n)
    sliding = np.full(n, math.nan)
    for i, stamp in enumerate(sample_stamps):
        values = reference.get(stamp)
        if values is not None:
            references[i] = [values.get(name, math.nan) for name in REFERENCE_NAMES]
            error[i] = states[i, 0] - references[i, 0]
        else:
            error[i] = internals[stamp]['error']
        sliding[i] = internals.get(stamp, {}).get('sliding', math.nan)
    if final_state is None:
        later = [s for s in segment.states if s > sample_stamps[-1]]
        final_state = np.array(segment.states[min(later)] if later else states[-1], dtype=float)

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
    missing = 0
    if rate:
        grid = round((sample_stamps[-1] - sample_stamps[0]) * 1e-9 * rate) + 1
        seen = np.count_nonzero((stamps >= sample_stamps[0]) & (stamps <= sample_stamps[-1]))
        missing = max(0, grid - int(seen))
    label = f"{kind}, {'disturbance' if disturbance else 'no disturbance'}"
    record = RunRecord(
        controller=kind, time=time, states=states, voltage=voltage, command=commanded,
        reference=references, error=error, sliding=sliding, final_state=final_state,
        settings=settings, metrics=metrics, path=reader.path, label=label,
        disturbance=disturbance, controller_node=controller_node,
        parameters={node: dict(values) for node, values in start_snapshot.items()},
        parameter_changes=[c for c in changes if c.log_time >= start],
        counters=_counters(diagnostics, reader.metadata, start, bad_states),
        duplicate_samples=duplicates, incomplete_samples=incomplete, missing_samples=missing,
        runs_in_bag=len(segments), complete=reader.complete, warning=reader.warning, t0=t0)
    return record


def analyze_bags(paths: Iterable, t0: float = 0.0) -> list[RunRecord]:
    """:func:`analyze_bag` of each path, in order (the first bad bag raises)."""
    return [analyze_bag(path, t0) for path in paths]


# --------------------------------------------------------------------------------------------
# Decoding helpers


def _joint_state(message: BagMessage):
    try:
        fast = joint_state_from_cdr(message.data)
    except (ValueError, IndexError, UnicodeDecodeError):
        return None
    if fast is not None:
        return fast
    try:
        msg = decode(message)
    except BagError:
        return None
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return stamp, list(msg.name), tuple(msg.position), tuple(msg.velocity), tuple(msg.effort)


def _named(messages: list[BagMessage], array: str, index: int) -> tuple[dict[int, float], int]:
    """``{stamp: field[index]}`` of JointState messages (NaN if short), duplicates counted."""
    out: dict[int, float] = {}
    duplicates = 0
    position = {'position': 2, 'velocity': 3, 'effort': 4}[array]
    for message in messages:
        state = _joint_state(message)
        if state is None:
            continue
        values = state[position]
        duplicates += _keyed(out, state[0], values[index] if len(values) > index else math.nan)
    return out, duplicates


def _values(messages: list[BagMessage], names) -> tuple[dict[int, dict], int]:
    """``{stamp: {name: value}}`` of named-values JointState messages, duplicates counted."""
    out: dict[int, dict] = {}
    duplicates = 0
    wanted = set(names)
    for message in messages:
        state = _joint_state(message)
        if state is None:
            continue
        values = {n: v for n, v in zip(state[1], state[2]) if n in wanted}
        duplicates += _keyed(out, state[0], values)
    return out, duplicates


def _rate_from_stamps(states: Mapping[int, object]) -> float:
    stamps = np.array(sorted(states), dtype=np.int64)
    if stamps.size < 2:
        return 0.0
    step = int(np.median(np.diff(stamps)))
    return 1e9 / step if step > 0 else 0.0


# --------------------------------------------------------------------------------------------
# Parameters


def _parameters(snapshots: list[BagMessage], start: int):
    """Per-node parameters in force at log time ``start``, every node's latest, and the changes."""
    latest: dict[str, dict] = {}
    at_start: dict[str, dict] = {}
    changes: list[ParameterChange] = []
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
        if message.log_time <= start or node not in at_start:
            at_start[node] = values
    return latest, changes, at_start


def _find_plant(parameters: Mapping[str, dict]) -> tuple[str, dict]:
    for node, values in parameters.items():
        if 'disturbance.enabled' in values and 'stop_time' in values:
            return node, values
    return '', {}


def _find_controller(parameters: Mapping[str, dict]) -> tuple[str, dict]:
    found = [(node, values) for node, values in parameters.items()
             if all(name in values for name in _CONTROLLER_MARKERS)]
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


# --------------------------------------------------------------------------------------------
# Counters


def _number(text: str):
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        lowered = text.strip().lower()
        if lowered in ('true', 'false'):
            return lowered == 'true'
        return text


def _counters(diagnostics: list[BagMessage], metadata, start: int, bad_states: int) -> dict:
    counters: dict[str, object] = {}
    plant_values: dict[str, str] = {}
    recorder_values: dict[str, str] = {}
    for message in diagnostics:
        try:
            array = decode(message)
        except BagError:
            continue
        for status in array.status:
            name = str(status.name)
            values = {str(kv.key): str(kv.value) for kv in status.values}
            if name.endswith(': plant') or 'plant' in name.split(':')[0]:
                if message.log_time >= start or not plant_values:
                    plant_values = values
            elif name.startswith('recorder'):
                recorder_values = values
    for name, values in metadata:
        if name == 'flm_recorder_summary':
            recorder_values = dict(values)
    for key in PLANT_COUNTERS:
        if key in plant_values:
            counters[key] = _number(plant_values[key])
    for key, value in plant_values.items():
        if key not in counters and key not in ('sim_time', 'loop_rate'):
            counters[key] = _number(value)
    for key in RECORDER_COUNTERS:
        if key in recorder_values:
            counters[f'recorder_{key}'] = _number(recorder_values[key])
    if bad_states:
        counters['malformed_states'] = bad_states
    return counters
