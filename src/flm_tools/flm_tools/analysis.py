"""Offline analysis of recorded runs: a bag in, the samples, settings and metrics of ``flm sim`` out.

:func:`analyze_bag` reads one recording (a bag, a rosbag2-style folder or the files of a split
recording, :func:`flm_tools.bag.open_bag`) and returns a :class:`RunRecord`, a
:class:`~flm_core.simulation.SimulationResult` with extra fields, so the plots and tables take
a recorded run and an offline simulation alike.

Samples
    One sample per header stamp ``t_k`` of ``flm/joint_states`` (the true state): ``theta``,
    ``alpha`` and their rates. Messages with the same stamp (lockstep re-sends, in bags recorded
    before the recorder left them out; or copies written by other tools) are deduplicated, the
    last received kept, on every topic. The other topics are aligned by stamp:
    ``flm/applied_voltage`` (the voltage held over ``[t_k, t_k+1)``, stamped ``t_k``),
    ``flm/reference`` (``y_d``, ``y_d_dot``, ``y_d_ddot``), ``flm/voltage_command`` and
    ``flm/controller_state`` (``sliding``). A sample needs the state, the applied voltage and
    ``y_d`` (or the controller's ``error``); stamps missing one are counted, not guessed. When
    the plant's ``stop_time`` is positive only ``t_k < stop_time`` are samples and the state at
    ``stop_time`` is :attr:`final_state`, exactly the horizon of ``flm sim``. A stamp that goes back
    (the plant was reset) starts a new run; the last run in the bag is analysed. Time that goes
    back and then returns to where it was (two plants publishing on one topic) is refused.

Configuration
    The parameters of every node come from ``flm/node_parameters`` (each node's full set,
    latched, re-published after every change); the snapshot in force when the analysed run
    starts gives :attr:`~flm_core.simulation.SimulationResult.settings`, and later snapshots
    give :attr:`RunRecord.parameter_changes`. The controller is the node with controller gains
    (``csmc_node`` -> ``csmc``), the disturbance the plant's ``disturbance.enabled``.

Health
    The last ``/diagnostics`` report of the plant gives its counters (``watchdog_trips``,
    ``late_commands``, ``missing_commands``, ``rejected_commands``, ``saturated_samples``,
    ``interlock_trips``, ... as the plant names them, counted since the plant started); the
    recorder's own report (or its closing metadata) gives the drops it saw.

Metrics are :func:`flm_core.metrics.compute_metrics` of the samples (from ``t0`` on), the
definition ``flm sim`` uses, so a lockstep run's bag reproduces the offline simulator.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_core.errors import BagError
from flm_core.metrics import compute_metrics
from flm_core.simulation import SimulationResult
from flm_ros_common.interface import JOINT_NAMES, NAMESPACE, REFERENCE_NAMES
from flm_tools.bag import BagMessage, JointStateDecoder, decode, open_bag

__all__ = [
    'PLANT_COUNTERS',
    'ParameterChange',
    'RealtimeAccounting',
    'RunRecord',
    'analyze_bag',
    'analyze_bags',
    'parameter_value',
    'realtime_accounting',
]

#: Plant counters reported by ``flm analyze`` (the plant's ``/diagnostics`` keys).
PLANT_COUNTERS = ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                  'saturated_samples', 'interlock_trips', 'controller_conflicts')
#: The recorder's drop counters (``/diagnostics`` and its ``flm_recorder_summary`` metadata).
RECORDER_COUNTERS = ('lost_events', 'stamp_gaps')

_JOINT_NAMES = tuple(JOINT_NAMES)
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
    unanswered_samples: int = 0
    missing_samples: int = 0
    leading_missing_samples: int = 0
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


#: A forward step that takes a run back to where the run before it ended is another timeline
#: going on (two plants on one topic) if it is longer than half the way back and than this many
#: sample periods; growth after a reset gets there a sample at a time, or in a step over states
#: lost on the way, which is shorter than half the way unless the reset came a few samples in.
_RETURN_STEPS = 4


class _Run:
    """``flm/joint_states`` of the current run (since the last plant reset), in stamp order.

    Within a run the stamps never go back (one that does starts a new run), so a re-send has
    the stamp of the message before it: it overwrites that one (the last received is kept).

    A reset sends time back once, and the new run grows from there a sample at a time. Two
    plants on one topic send it back and forth: after going back from ``P`` to the other plant's
    time, it jumps forward again to ``P`` or past it, the first plant going on. Such a return
    (a forward step that reaches the end ``P`` of the run before and is longer than half the
    way back and than :data:`_RETURN_STEPS` sample steps) is counted in :attr:`returns`; the
    first is kept as ``(P, the stamp gone back to, the stamp returned to)`` in :attr:`first_return`.
    """

    __slots__ = ('decode', 'runs', 'start_log_time', 'messages', 'bad', 'last', 'stamps',
                 'values', 'duplicates', 'names', 'foreign', 'first', 'went_back_from',
                 'min_step', 'returns', 'first_return')

    def __init__(self, decode: Callable) -> None:
        self.decode = decode
        self.runs = 0
        self.start_log_time = 0
        self.messages = 0
        self.bad = 0
        self.last = None
        self.stamps = array('q')
        self.values = array('d')  # theta, alpha, theta_dot, alpha_dot per stamp
        self.duplicates = 0
        self.names = None
        self.foreign: tuple | None = None
        self.first = 0  # the current run's first stamp
        self.went_back_from: int | None = None  # end of the run before, until this one passes it
        self.min_step = 1 << 62  # the smallest forward step seen: the sample period
        self.returns = 0
        self.first_return: tuple | None = None

    def add(self, message: BagMessage) -> None:
        self.messages += 1
        state = self.decode(message)
        if state is None or len(state[2]) < 2:
            self.bad += 1
            return
        stamp, names, position, velocity, _ = state
        if names is not self.names:
            # The decoder shares one names tuple per message layout: compared once per layout.
            if tuple(names) != _JOINT_NAMES:
                if self.foreign is None:
                    self.foreign = tuple(names)
                return
            self.names = names
        if len(velocity) < 2:
            velocity = (math.nan, math.nan)
        last = self.last
        if last is None or stamp < last:
            self.runs += 1
            self.start_log_time = message.log_time
            self.stamps = array('q')
            self.values = array('d')
            self.duplicates = 0
            self.first = stamp
            self.went_back_from = last
        elif stamp == last:
            values = self.values
            values[-4], values[-3], values[-2], values[-1] = (position[0], position[1],
                                                              velocity[0], velocity[1])
            self.duplicates += 1
            return
        else:
            step = stamp - last
            if step < self.min_step:
                self.min_step = step
            before = self.went_back_from
            if before is not None and stamp >= before:
                self.went_back_from = None
                if 2 * step > before - self.first and step > _RETURN_STEPS * self.min_step:
                    self.returns += 1
                    if self.first_return is None:
                        self.first_return = (before, self.first, stamp)
        self.last = stamp
        self.stamps.append(stamp)
        self.values.extend((position[0], position[1], velocity[0], velocity[1]))


class _Aligned:
    """One aligned topic: stamp, log time and ``width`` values per message, in file order.

    ``extract(state)`` turns a decoded JointState into its ``width`` values; with ``flagged`` it
    returns ``(values, flag)`` and the flag is kept too. Messages that do not decode are skipped.
    """

    __slots__ = ('decode', 'extract', 'width', 'stamps', 'log_times', 'values', 'flags')

    def __init__(self, decode: Callable, extract: Callable, width: int,
                 flagged: bool = False) -> None:
        self.decode = decode
        self.extract = extract
        self.width = width
        self.stamps = array('q')
        self.log_times = array('q')
        self.values = array('d')
        self.flags = bytearray() if flagged else None

    def add(self, message: BagMessage) -> None:
        state = self.decode(message)
        if state is None:
            return
        self.stamps.append(state[0])
        self.log_times.append(message.log_time)
        if self.flags is None:
            self.values.extend(self.extract(state))
        else:
            values, flag = self.extract(state)
            self.values.extend(values)
            self.flags.append(flag)

    def keep_last(self, since: int | None):
        """``(stamps, values, flags, duplicates)``: one row per stamp (the last received), sorted.

        Only messages logged at or after ``since`` (ns) count, if given.
        """
        stamps = np.frombuffer(self.stamps, dtype=np.int64)
        values = np.frombuffer(self.values, dtype=np.float64).reshape(-1, self.width)
        flags = (np.frombuffer(self.flags, dtype=np.bool_) if self.flags is not None
                 else np.zeros(stamps.size, dtype=bool))
        if since is not None:
            keep = np.frombuffer(self.log_times, dtype=np.int64) >= since
            stamps, values, flags = stamps[keep], values[keep], flags[keep]
        count = stamps.size
        if count > 1 and not np.all(stamps[1:] > stamps[:-1]):
            # First occurrence in reverse order = last received (np.unique's sort is stable).
            stamps, first = np.unique(stamps[::-1], return_index=True)
            last = count - 1 - first
            values, flags = values[last], flags[last]
        return stamps, values, flags, count - stamps.size


@dataclass
class _Samples:
    """The samples of a run, aligned by stamp (see :func:`_align`)."""

    arrays: tuple
    """time, states, voltage, command, reference, error, sliding."""
    final_state: np.ndarray
    first: int
    """First and last sample stamps (ns)."""
    last: int
    seen: int
    """State stamps from the first sample to the last (the rest of that grid was lost)."""
    incomplete: int
    duplicates: int
    """Re-sends dropped on the aligned topics."""
    states_from: int
    """The run's first state stamp (ns)."""
    topics_from: dict
    """The first stamp (ns) of each aligned topic that has one in the run, by role."""
    unanswered: int
    """Of the incomplete: states without ``y_d`` or the controller's ``error`` (its answer)."""


def _rows(keys: np.ndarray, stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row of each of ``stamps`` in the sorted, non-empty ``keys`` and whether it is there."""
    rows = np.searchsorted(keys, stamps)
    np.minimum(rows, keys.size - 1, out=rows)
    return rows, keys[rows] == stamps


def _member(keys: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """Whether each of ``stamps`` is in the sorted ``keys``."""
    if keys.size == 0:
        return np.zeros(stamps.size, dtype=bool)
    return _rows(keys, stamps)[1]


def _gather(keys: np.ndarray, values: np.ndarray, stamps: np.ndarray):
    """The row of ``values`` of each of ``stamps`` (NaN where ``keys`` lacks it), and presence.

    When ``stamps`` are a run of consecutive keys (a topic with every sample, the usual case)
    the rows are a slice of ``values``, returned without a copy.
    """
    if keys.size == 0:
        return (np.full((stamps.size, *values.shape[1:]), math.nan),
                np.zeros(stamps.size, dtype=bool))
    first = int(np.searchsorted(keys, stamps[0]))
    end = first + stamps.size
    if end <= keys.size and np.array_equal(keys[first:end], stamps):
        return values[first:end], np.ones(stamps.size, dtype=bool)
    rows, present = _rows(keys, stamps)
    out = values[rows]
    out[~present] = math.nan
    return out, present


def _align(run: _Run, aligned: dict, stop_ns: int | None, since: int | None) -> _Samples | None:
    """Samples of the last run: state stamps with an applied voltage and ``y_d`` (or ``error``).

    Each topic's buffer is released as soon as its column is built, or becomes the column (see
    :func:`_gather`), so the memory needed stays that of the scan's buffers. None if no stamp is
    a complete sample.
    """
    topics = {role: buffer.keep_last(since) for role, buffer in aligned.items()}
    aligned.clear()
    duplicates = sum(found[3] for found in topics.values())
    topics_from = {role: int(found[0][0]) for role, found in topics.items() if found[0].size}
    state_stamps = np.frombuffer(run.stamps, dtype=np.int64)
    states_from = int(state_stamps[0]) if state_stamps.size else 0
    state_values = np.frombuffer(run.values, dtype=np.float64).reshape(-1, 4)
    end = state_stamps.size
    final_state = None
    if stop_ns is not None:
        end = int(np.searchsorted(state_stamps, stop_ns))
        if end < state_stamps.size and state_stamps[end] == stop_ns:
            final_state = state_values[end].copy()
    stamps = state_stamps[:end]
    internal_stamps, _, has_error, _ = topics['controller_state']
    complete = _member(topics['reference'][0], stamps)
    complete |= _member(internal_stamps if has_error.all() else internal_stamps[has_error],
                        stamps)
    unanswered = int(stamps.size - np.count_nonzero(complete))
    complete &= _member(topics['applied_voltage'][0], stamps)
    chosen = np.flatnonzero(complete)
    del complete
    if not chosen.size:
        return None
    # Consecutive state rows (the usual case) are taken as slices of the buffers, not copied.
    rows = slice(int(chosen[0]), int(chosen[-1]) + 1)
    if rows.stop - rows.start != chosen.size:
        rows = chosen
    sample_stamps = stamps[rows]
    first, last = int(sample_stamps[0]), int(sample_stamps[-1])
    seen = int(np.searchsorted(stamps, last, side='right') - np.searchsorted(stamps, first))
    if final_state is None:
        later = int(np.searchsorted(state_stamps, last, side='right'))
        final_state = state_values[later if later < state_stamps.size else chosen[-1]].copy()
    states = state_values[rows]
    incomplete = int(stamps.size - chosen.size)
    del state_stamps, state_values, stamps, chosen, rows
    run.stamps = run.values = None

    time = sample_stamps / 1e9
    stamps, values, _, _ = topics.pop('applied_voltage')
    voltage = _gather(stamps, values[:, 0], sample_stamps)[0]
    stamps, values, _, _ = topics.pop('voltage_command')
    commanded = _gather(stamps, values[:, 0], sample_stamps)[0]
    stamps, values, _, _ = topics.pop('reference')
    references, referenced = _gather(stamps, values, sample_stamps)
    error = states[:, 0] - references[:, 0]
    stamps, values, _, _ = topics.pop('controller_state')
    del has_error, internal_stamps
    internals = _gather(stamps, values, sample_stamps)[0]
    del stamps, values
    unreferenced = ~referenced
    error[unreferenced] = internals[unreferenced, 0]
    sliding = internals[:, 1].copy()
    return _Samples((time, states, voltage, commanded, references, error, sliding), final_state,
                    first, last, seen, incomplete, duplicates, states_from, topics_from,
                    unanswered)


def analyze_bag(path, t0: float = 0.0) -> RunRecord:
    """Analyse one recorded run.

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

    Returns
    -------
    RunRecord

    Raises
    ------
    BagError
        If the bag cannot be read, holds none of the flm topics, names its joints otherwise
        than the flm plant (a foreign bag on our topic names), holds no complete sample, or
        ``t0`` leaves no sample.
    """
    reader = open_bag(path)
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

    run = _Run(_joint_state_decoder())
    aligned = {
        'applied_voltage': _Aligned(_joint_state_decoder(), _first_effort, 1),
        'voltage_command': _Aligned(_joint_state_decoder(), _first_effort, 1),
        'reference': _Aligned(_joint_state_decoder(), _NamedValues(REFERENCE_NAMES), 3),
        'controller_state': _Aligned(_joint_state_decoder(), _ControllerState(), 2, flagged=True),
    }
    snapshots: list[BagMessage] = []
    diagnostics: list[BagMessage] = []
    handlers = {'joint_states': run.add, 'node_parameters': snapshots.append,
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
    del handlers, by_channel  # they hold the buffers: _align releases them one by one

    if not any(role_of(c.topic) == 'joint_states' for c in reader.channels.values()):
        found = ', '.join(sorted({c.topic for c in reader.channels.values()})) or 'no topics'
        what = 'no messages at all' if reader.message_count == 0 else f'only {found}'
        raise BagError(f'{reader.path} holds none of the flm topics (no .../{NAMESPACE}/'
                       f'joint_states): {what}')
    if run.foreign is not None:
        topic = next(c.topic for c in reader.channels.values()
                     if role_of(c.topic) == 'joint_states')
        raise BagError(f"{reader.path}: {topic} carries the joints {', '.join(run.foreign) or '(none)'}"
                       f", not {', '.join(JOINT_NAMES)} as the flm plant names them: not a run of "
                       'this rig, not analysed')
    if run.returns:
        topic = next(c.topic for c in reader.channels.values()
                     if role_of(c.topic) == 'joint_states')
        end, back, ahead = (stamp * 1e-9 for stamp in run.first_return)
        raise BagError(f'{reader.path}: {topic} interleaves two timelines (time went back and '
                       f'came forward again {run.returns} times, first {end:.3f} s -> {back:.3f} s '
                       f'-> {ahead:.3f} s): two plants published on one graph, not plant resets; '
                       'not analysed')
    bad_states = run.bad
    if not run.runs:
        what = 'no messages' if not run.messages else f'{bad_states} malformed messages'
        raise BagError(f'{reader.path} has {what} on its {NAMESPACE}/joint_states topic: '
                       'nothing to analyse')
    start = run.start_log_time

    latest, changes, start_snapshot = _parameters(snapshots, start)
    plant_node, plant = _find_plant(start_snapshot)
    controller_node, controller = _find_controller(start_snapshot)
    kind = _controller_kind(controller_node)
    stop_time = float(latest.get(plant_node, plant).get('stop_time', 0.0) or 0.0)
    rate = float(plant.get('rate', 0.0)) or _rate_from_stamps(np.frombuffer(run.stamps,
                                                                            dtype=np.int64))
    samples = _align(run, aligned, round(stop_time * 1e9) if stop_time > 0.0 else None,
                     start if run.runs > 1 else None)
    del aligned
    if samples is None:
        raise BagError(f'{reader.path} has no complete sample (state, applied voltage and '
                       'reference with the same stamp): nothing to analyse')
    time, states, voltage, commanded, references, error, sliding = samples.arrays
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
        reference=references, error=error, sliding=sliding, final_state=final_state,
        settings=settings, metrics=metrics, path=reader.path, label=label,
        disturbance=disturbance, controller_node=controller_node,
        parameters={node: dict(values) for node, values in start_snapshot.items()},
        parameter_changes=[c for c in changes if c.log_time >= start],
        counters=_counters(diagnostics, reader.metadata, start, bad_states, plant_node),
        duplicate_samples=run.duplicates + samples.duplicates,
        incomplete_samples=samples.incomplete, unanswered_samples=samples.unanswered,
        missing_samples=missing,
        leading_missing_samples=leading, runs_in_bag=run.runs, complete=reader.complete,
        warning=reader.warning, t0=t0)
    late_start = _late_start(leading, samples.states_from, samples.topics_from, rate, base[0])
    trouble = rig_integrity(latest, record.counters)
    record.warning = '; '.join(filter(None, (record.warning, late_start, trouble))) or None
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
# Decoding helpers


def _joint_state_decoder() -> Callable:
    """A decoder of one topic's JointStates.

    ``message -> (stamp, names, position, velocity, effort)``, None if it does not decode.
    """
    fast = JointStateDecoder()

    def joint_state(message: BagMessage):
        try:
            state = fast(message.data)
        except (ValueError, IndexError, UnicodeDecodeError):
            return None
        if state is not None:
            return state
        try:
            msg = decode(message)
        except BagError:
            return None
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        return stamp, tuple(msg.name), tuple(msg.position), tuple(msg.velocity), tuple(msg.effort)

    return joint_state


def _first_effort(state) -> tuple[float]:
    """``effort[0]`` of a JointState (NaN if it has none): the voltage topics' value."""
    effort = state[4]
    return (effort[0] if effort else math.nan,)


class _NamedValues:
    """The values of ``names`` in a named-values JointState (``position`` by ``name``).

    As a ``{name: value}`` of the message would give them: the last of a repeated name, NaN for
    a name missing or without a value. Where each name sits is worked out once per layout.
    """

    __slots__ = ('wanted', '_names', '_count', '_rows')

    def __init__(self, names) -> None:
        self.wanted = tuple(names)
        self._names = None
        self._count = -1
        self._rows: tuple = ()

    def rows(self, names, count: int) -> tuple:
        """Index in ``position`` of each wanted name (None if absent)."""
        if names is not self._names or count != self._count:
            last = {name: i for i, name in enumerate(names[:count])}
            self._rows = tuple(last.get(name) for name in self.wanted)
            self._names, self._count = names, count
        return self._rows

    def __call__(self, state) -> tuple:
        position = state[2]
        return tuple(math.nan if i is None else position[i]
                     for i in self.rows(state[1], len(position)))


class _ControllerState(_NamedValues):
    """``(error, sliding)`` of ``flm/controller_state`` and whether ``error`` is there at all."""

    __slots__ = ()

    def __init__(self) -> None:
        super().__init__(('error', 'sliding'))

    def __call__(self, state):
        position = state[2]
        error, sliding = self.rows(state[1], len(position))
        return ((math.nan if error is None else position[error],
                 math.nan if sliding is None else position[sliding]), error is not None)


def _rate_from_stamps(stamps: np.ndarray) -> float:
    """Sample rate (Hz) from the median step of sorted stamps (ns); 0 if unknown."""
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


def own_plant_status(name: str, plant_node: str = '') -> bool:
    """Whether /diagnostics status ``name`` is the report of this bag's plant ``plant_node``.

    /diagnostics is one global topic: with two rigs on a graph (``-r __ns:=/rig2``) each bag
    holds both plants' reports. They carry the node's full name (``/rig2/plant_node: plant``);
    the bag's own plant is known from its namespaced ``flm/node_parameters`` snapshot. Without
    a snapshot (or in a bag of before full names) any plant's report is taken.
    """
    node = name.split(':')[0].strip()
    if not (name.endswith(': plant') or 'plant' in node):
        return False
    if not plant_node or not node.startswith('/'):
        return True
    return node == plant_node


def rig_integrity(parameters: Mapping[str, dict], counters: Mapping[str, object]) -> str:
    """What in a bag says its rig was not one plant driven by one controller ('' if nothing).

    Two controllers show as two controller configurations on the rig's ``flm/node_parameters``,
    or as the plant's ``controller_conflicts`` count (it latched 0 V). Another /clock publisher
    (a second plant, a replay) shows as the plant's ``clock_publishers`` above 1 in its last
    report.
    """
    controllers = sorted(node for node, values in parameters.items()
                         if all(name in values for name in _CONTROLLER_MARKERS))
    conflicts = counters.get('controller_conflicts', 0)
    publishers = str(counters.get('command_publishers', '') or '')
    clocks = counters.get('clock_publishers', 1)
    problems = []
    if isinstance(clocks, int) and clocks > 1:
        problems.append(f'the plant reported {clocks} /clock publishers on its graph '
                        '(another plant or a replay): the run did not own its sim time')
    if len(controllers) >= 2 or (isinstance(conflicts, int) and conflicts > 0):
        names = sorted(set(controllers) | {n for n in publishers.split(',') if n})
        problems.append(f"{max(len(names), 2)} controllers drove one plant ({', '.join(names)}); "
                        f'controller_conflicts={conflicts}: the samples are not one controller\'s '
                        'run')
    return '; '.join(problems)


def _counters(diagnostics: list[BagMessage], metadata, start: int, bad_states: int,
              plant_node: str = '') -> dict:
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
            if own_plant_status(name, plant_node):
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


# --------------------------------------------------------------------------------------------
# Realtime accounting (the plant's timing keys on /diagnostics)


@dataclass
class RealtimeAccounting:
    """How a realtime run kept its clock, from the plant's last ``/diagnostics`` counters.

    Attributes
    ----------
    samples : int
        Samples the realtime clock stepped.
    on_time, late, missing, held : int
        Samples that applied their own command, the previous sample's, an older one or none, and
        0 V held by the watchdog.
    overruns : int
        Ticks the plant itself could not make (its timer ran more than a period late).
    drift : float
        Sim time minus wall time (s) over the clock's running time.
    histogram : list of (str, int)
        State->command latency bins (``'<=250us'``, ..., ``'>5000us'``) and their counts.
    latency_max_ms : float
        Slowest first answer to a sample.
    """

    samples: int
    on_time: int
    late: int
    missing: int
    held: int
    overruns: int
    drift: float
    histogram: list
    latency_max_ms: float

    @property
    def consistent(self) -> bool:
        """Every sample counted once: ``on_time + late + missing + held == samples``."""
        return self.on_time + self.late + self.missing + self.held == self.samples

    @property
    def late_fraction(self) -> float:
        """``(late + missing) / samples`` (NaN without samples)."""
        return (self.late + self.missing) / self.samples if self.samples else math.nan

    def lines(self) -> list[str]:
        """The section ``flm analyze`` prints."""
        share = (lambda n: f'{100 * n / self.samples:.2f} %') if self.samples else (lambda n: '-')
        out = [f'realtime: {self.samples} samples: on time {self.on_time} ({share(self.on_time)}), '
               f'late {self.late} ({share(self.late)}), missing {self.missing} '
               f'({share(self.missing)}), held by the watchdog {self.held}'
               + ('' if self.consistent else '  (counts do not add up: plant report inconsistent)'),
               f'  overruns {self.overruns} (ticks the plant could not make), drift '
               f'{1e3 * self.drift:+.3f} ms (sim - wall)']
        answered = sum(count for _, count in self.histogram)
        if answered:
            out.append('  state->command latency: ' + '  '.join(
                f'{label} {count}' for label, count in self.histogram if count)
                + f'  (max {self.latency_max_ms:.3f} ms, {answered} answers)')
        return out


def realtime_accounting(counters: Mapping) -> RealtimeAccounting | None:
    """The realtime accounting of a run's plant counters (:attr:`RunRecord.counters`).

    Returns ``None`` for a plant that did not report it (a lockstep run, or an older plant).
    """
    if not counters.get('realtime_samples'):
        return None
    histogram = []
    for key, value in counters.items():
        if key.startswith('latency_le_') and key.endswith('us'):
            histogram.append((int(key[11:-2]), f'<={key[11:]}', int(value)))
        elif key.startswith('latency_over_') and key.endswith('us'):
            histogram.append((math.inf, f'>{key[13:]}', int(value)))
    histogram.sort(key=lambda item: item[0])

    def count(key: str) -> int:
        return int(counters.get(key, 0))

    return RealtimeAccounting(
        samples=count('realtime_samples'), on_time=count('on_time_commands'),
        late=count('late_commands'), missing=count('missing_commands'),
        held=count('watchdog_samples'), overruns=count('overruns'),
        drift=float(counters.get('drift', math.nan)),
        histogram=[(label, n) for _, label, n in histogram],
        latency_max_ms=float(counters.get('latency_max_ms', math.nan)))
