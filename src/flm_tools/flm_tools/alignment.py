"""The per-topic buffers of :func:`flm_tools.analysis.analyze_bag`: decoders, one run's states and
the topics aligned to them by stamp.

Samples
    One sample per header stamp ``t_k`` of ``flm/joint_states`` (the true state): ``theta``,
    ``alpha`` and their rates. Messages with the same stamp (lockstep re-sends, in bags recorded
    before the recorder left them out; or copies written by other tools) are deduplicated, the
    last received kept, on every topic. A stamp that goes back (the plant was reset) starts a new
    run (:class:`StateRun`); the last run in the bag is analysed, or the one asked for.

Applied voltage
    The voltage held over ``[t_k, t_k+1)``. A plant of the three-message contract sends it in the
    next state's ``effort[0]`` (the voltage held over the step that ended at that state; 0 at a
    run's first state), so sample ``k`` takes it from state ``k+1``, when that state is in the bag
    and one sample period later (a lost state leaves its sample without). A bag of the earlier
    contract has it on ``flm/applied_voltage``, stamped ``t_k``; that topic is used when the bag
    has it.

Reference and internals
    ``flm/reference`` (``y_d``, ``y_d_dot``, ``y_d_ddot``) and ``flm/controller_state`` (the seven
    :data:`flm_ros_common.interface.CONTROLLER_STATE_NAMES`) as recorded, aligned like the others.
    A bag without either (a controller without ``publish_internals``) has them recomputed over the
    stamps of ``flm/voltage_command`` (the states the controller answered) by the ``recompute``
    callable :func:`align` is given (:func:`flm_core.law_replay.replay_law` there).

This module has no rclpy import.
"""

from __future__ import annotations

import copy
import math
from array import array
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flm_core.errors import BagError
from flm_ros_common.interface import CONTROLLER_STATE_NAMES, JOINT_NAMES
from flm_tools.bag import BagMessage, JointStateDecoder, decode

__all__ = [
    'starts_run',
    'StateRun',
    'AlignedTopic',
    'Samples',
    'align',
    'applied_from_efforts',
    'joint_state_decoder',
    'first_effort',
    'joint_values',
    'NamedValues',
    'ControllerState',
    'rate_from_stamps',
]

_JOINT_NAMES = tuple(JOINT_NAMES)

#: A forward step that takes a run back to where the run before it ended is another timeline
#: going on (two plants on one topic) if it is longer than half the way back and than this many
#: sample periods; growth after a reset gets there a sample at a time, or in a step over states
#: lost on the way, which is shorter than half the way unless the reset came a few samples in.
_RETURN_STEPS = 4


def starts_run(stamp: int, last: int | None) -> bool:
    """Whether a topic's message of ``stamp`` starts a run after its previous one's ``last``:
    the first message, or a stamp that goes back (the plant was reset).
    """
    return last is None or stamp < last


class StateRun:
    """``flm/joint_states`` of one run (by default the current one, since the last plant reset),
    in stamp order.

    Within a run the stamps never go back (one that does starts a new run), so a re-send has
    the stamp of the message before it: it overwrites that one (the last received is kept).

    A reset sends time back once, and the new run grows from there a sample at a time. Two
    plants on one topic send it back and forth: after going back from ``P`` to the other plant's
    time, it jumps forward again to ``P`` or past it, the first plant going on. Such a return
    (a forward step that reaches the end ``P`` of the run before and is longer than half the
    way back and than :data:`_RETURN_STEPS` sample steps) is counted in :attr:`returns`; the
    first is kept as ``(P, the stamp gone back to, the stamp returned to)`` in :attr:`first_return`.

    Per stamp it keeps ``theta, alpha, theta_dot, alpha_dot`` (:attr:`values`) and ``effort[0]``
    (:attr:`efforts`, NaN for a state without effort: the applied voltage of the step that ended
    there in the three-message contract).

    With ``keep`` (a run's index, 0 for the first) only that run's states are kept, and
    :attr:`end_log_time` is the log time of the next run's first state (None while none came);
    the runs are counted, and the timelines checked for returns, over the whole topic either way.
    :attr:`last_log_time` is the log time of the kept run's last state so far. With ``every``,
    every run is kept: :meth:`only` gives each of them as a ``StateRun`` of its own, so one read
    of a bag serves the analysis of all its runs.
    """

    __slots__ = ('decode', 'keep', 'every', 'finished', 'storing', 'runs', 'start_log_time',
                 'last_log_time', 'end_log_time', 'messages',
                 'bad', 'last', 'stamps', 'values', 'efforts', 'duplicates', 'names', 'foreign',
                 'first', 'went_back_from', 'min_step', 'returns', 'first_return')

    def __init__(self, decode: Callable, keep: int | None = None, every: bool = False) -> None:
        self.decode = decode
        self.keep = None if every else keep
        self.every = every
        self.finished: list[tuple] = []  # with every: the runs before the current one
        self.storing = False
        self.runs = 0
        self.start_log_time = 0
        self.last_log_time = 0
        self.end_log_time: int | None = None
        self.messages = 0
        self.bad = 0
        self.last = None
        self.stamps = array('q')
        self.values = array('d')  # theta, alpha, theta_dot, alpha_dot per stamp
        self.efforts = array('d')  # effort[0] per stamp (NaN without): the applied voltage
        self.duplicates = 0
        self.names = None
        self.foreign: tuple | None = None
        self.first = 0  # the current run's first stamp
        self.went_back_from: int | None = None  # end of the run before, until this one passes it
        self.min_step = 1 << 62  # the smallest forward step seen: the sample period
        self.returns = 0
        self.first_return: tuple | None = None

    def add(self, message: BagMessage) -> None:
        """Take one ``flm/joint_states`` message (see the class docstring)."""
        self.messages += 1
        state = self.decode(message)
        if state is None or len(state[2]) < 2:
            self.bad += 1
            return
        stamp, names, position, velocity, effort = state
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
        if starts_run(stamp, last):
            self.runs += 1
            index = self.runs - 1
            if self.every and index:
                self.finished.append(self._current())
            self.storing = self.keep is None or index == self.keep
            if self.storing:
                self.start_log_time = message.log_time
                self.stamps = array('q')
                self.values = array('d')
                self.efforts = array('d')
                self.duplicates = 0
            elif index == self.keep + 1:  # (keep is not None: it stores every run otherwise)
                self.end_log_time = message.log_time
            self.first = stamp
            self.went_back_from = last
        elif stamp == last:
            if not self.storing:
                return
            values = self.values
            values[-4], values[-3], values[-2], values[-1] = (position[0], position[1],
                                                              velocity[0], velocity[1])
            self.last_log_time = message.log_time
            self.efforts[-1] = effort[0] if effort else math.nan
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
        if not self.storing:
            return
        self.last_log_time = message.log_time
        self.stamps.append(stamp)
        self.values.extend((position[0], position[1], velocity[0], velocity[1]))
        self.efforts.append(effort[0] if effort else math.nan)

    def _current(self) -> tuple:
        return (self.start_log_time, self.last_log_time, self.stamps, self.values, self.efforts,
                self.duplicates)

    def only(self, index: int) -> StateRun:
        """Run ``index`` (0 for the first) of a ``StateRun`` made with ``every``, as the
        ``StateRun`` made with ``keep=index`` would hold it.
        """
        parts = [*self.finished, self._current()]
        view = copy.copy(self)
        (view.start_log_time, view.last_log_time, view.stamps, view.values, view.efforts,
         view.duplicates) = parts[index]
        view.end_log_time = parts[index + 1][0] if index + 1 < len(parts) else None
        view.keep, view.every, view.finished = index, False, []
        return view


class AlignedTopic:
    """One aligned topic: stamp, log time and ``width`` values per message, in file order.

    ``extract(state)`` turns a decoded JointState into its ``width`` values; with ``flagged`` it
    returns ``(values, flag)`` and the flag is kept too. Messages that do not decode are skipped.

    As for :class:`StateRun`, a stamp that goes back starts the topic's next run (:attr:`runs`
    counts them, :meth:`keep_last` takes one). A topic's own stamps, not log times, split it: the
    recorder logs each topic in the order it receives it, but across topics a command can be
    logged before the state it answers, and the command that answered a run's last state after
    the next run's first state.
    """

    __slots__ = ('decode', 'extract', 'width', 'stamps', 'log_times', 'values', 'flags', 'starts',
                 'last')

    def __init__(self, decode: Callable, extract: Callable, width: int,
                 flagged: bool = False) -> None:
        self.decode = decode
        self.extract = extract
        self.width = width
        self.stamps = array('q')
        self.log_times = array('q')
        self.values = array('d')
        self.flags = bytearray() if flagged else None
        self.starts: list[int] = []  # index of each run's first message
        self.last = None

    @property
    def runs(self) -> int:
        """Runs of stamps (each starts where a stamp goes back) so far."""
        return len(self.starts)

    def add(self, message: BagMessage) -> None:
        """Take one message of the topic (skipped if it does not decode)."""
        state = self.decode(message)
        if state is None:
            return
        stamp = state[0]
        if starts_run(stamp, self.last):
            self.starts.append(len(self.stamps))
        self.last = stamp
        self.stamps.append(stamp)
        self.log_times.append(message.log_time)
        if self.flags is None:
            self.values.extend(self.extract(state))
        else:
            values, flag = self.extract(state)
            self.values.extend(values)
            self.flags.append(flag)

    def keep_last(self, since: int | None, run: int | None = None):
        """``(stamps, values, flags, duplicates)``: one row per stamp (the last received), sorted.

        Only the messages of run ``run`` (an index of :attr:`runs`), or else those logged at or
        after ``since`` (ns), count, if given.
        """
        stamps = np.frombuffer(self.stamps, dtype=np.int64)
        values = np.frombuffer(self.values, dtype=np.float64).reshape(-1, self.width)
        flags = (np.frombuffer(self.flags, dtype=np.bool_) if self.flags is not None
                 else np.zeros(stamps.size, dtype=bool))
        if run is not None:
            part = slice(self.starts[run], self.starts[run + 1] if run + 1 < len(self.starts)
                         else stamps.size)
            stamps, values, flags = stamps[part], values[part], flags[part]
        elif since is not None:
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
class Samples:
    """The samples of a run, aligned by stamp (see :func:`align`)."""

    arrays: tuple
    """time, states, voltage, command, reference, error, internals (N x 7)."""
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
    applied_from: str
    """Where the applied voltage came from: ``'effort'`` (the states) or ``'topic'``."""
    recomputed: object = None
    """What ``recompute`` returned (its report) when the bag lacked the reference and internals."""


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
    if keys.size == 0 or stamps.size == 0:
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


def applied_from_efforts(state_stamps: np.ndarray, efforts: np.ndarray, period_ns: int):
    """``(stamps, values)`` of the applied voltage carried by the states' ``effort[0]``.

    State ``k+1`` carries the voltage held over ``[t_k, t_k+1)``: it is sample ``k``'s when it is
    one period after state ``k`` (a state lost in between would give sample ``k`` the voltage of a
    later step).
    """
    if state_stamps.size < 2:
        return np.empty(0, dtype=np.int64), np.empty((0, 1))
    follows = np.diff(state_stamps) == period_ns if period_ns > 0 else \
        np.ones(state_stamps.size - 1, dtype=bool)
    follows &= np.isfinite(efforts[1:])
    return state_stamps[:-1][follows], efforts[1:][follows].reshape(-1, 1)


def align(run: StateRun, aligned: dict, stop_ns: int | None, since: int | None,
          period_ns: int = 0, feedback: str = 'joint_states',
          recompute: Callable | None = None, index: int | None = None) -> Samples | None:
    """Samples of the run ``run`` kept: state stamps with an applied voltage and ``y_d`` (or
    ``error``).

    Parameters
    ----------
    run : StateRun
        The states (its buffers are released here).
    aligned : dict
        :class:`AlignedTopic` by role: ``applied_voltage``, ``voltage_command``, ``reference``,
        ``controller_state`` and, for an observer rig, ``observer_state``.
    stop_ns : int or None
        The plant's ``stop_time``: only earlier stamps are samples, the state at it is final.
    since : int or None
        Log time (ns) the run starts: only later messages count of a topic whose stamps do not
        start over as often as the states' (a topic missing from a run).
    period_ns : int
        The sample period (the applied voltage from the states' effort needs it).
    feedback : str
        The role of the states the controller fed back (``joint_states`` or ``observer_state``).
    recompute : callable, optional
        ``recompute(stamps, states, commands) -> (reference, internals, report)`` over the
        controller's answered stamps, their fed-back states and commands; called when the bag has
        neither ``flm/reference`` nor ``flm/controller_state`` in the run.
    index : int, optional
        Which run ``run`` is (by default the last): of a topic whose stamps start over as often
        as the states', that run is taken.

    Each topic's buffer is released as soon as its column is built, or becomes the column (see
    :func:`_gather`), so the memory needed stays that of the scan's buffers. None if no stamp is
    a complete sample.
    """
    index = run.runs - 1 if index is None else index
    topics = {role: buffer.keep_last(since, index if buffer.runs == run.runs else None)
              for role, buffer in aligned.items()}
    aligned.clear()
    duplicates = sum(found[3] for found in topics.values())
    topics_from = {role: int(found[0][0]) for role, found in topics.items() if found[0].size}
    state_stamps = np.frombuffer(run.stamps, dtype=np.int64)
    states_from = int(state_stamps[0]) if state_stamps.size else 0
    state_values = np.frombuffer(run.values, dtype=np.float64).reshape(-1, 4)
    applied_from = 'topic'
    if not topics['applied_voltage'][0].size:
        applied_from = 'effort'
        keys, values = applied_from_efforts(state_stamps, np.frombuffer(run.efforts), period_ns)
        topics['applied_voltage'] = (keys, values, None, 0)
    recomputed = None
    if recompute is not None and not (topics['reference'][0].size
                                      or topics['controller_state'][0].size):
        keys, values, _, _ = topics['voltage_command']
        if feedback == 'joint_states':
            fed_back = _gather(state_stamps, state_values, keys)[0]
        else:
            found = topics.get(feedback)
            fed_back = (_gather(found[0], found[1], keys)[0] if found is not None
                        else np.full((keys.size, 4), math.nan))
        reference, internals, recomputed = recompute(keys, fed_back, values[:, 0])
        del fed_back
        topics['reference'] = (keys, reference, None, 0)
        topics['controller_state'] = (keys, internals, np.ones(keys.size, dtype=bool), 0)
    topics.pop('observer_state', None)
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
    run.stamps = run.values = run.efforts = None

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
    return Samples((time, states, voltage, commanded, references, error, internals), final_state,
                   first, last, seen, incomplete, duplicates, states_from, topics_from,
                   unanswered, applied_from, recomputed)


# --------------------------------------------------------------------------------------------
# Decoders


def joint_state_decoder() -> Callable:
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


def first_effort(state) -> tuple[float]:
    """``effort[0]`` of a JointState (NaN if it has none): the voltage topics' value."""
    effort = state[4]
    return (effort[0] if effort else math.nan,)


class NamedValues:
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
        """The wanted values of one decoded named-values message."""
        position = state[2]
        return tuple(math.nan if i is None else position[i]
                     for i in self.rows(state[1], len(position)))


class ControllerState(NamedValues):
    """The seven :data:`~flm_ros_common.interface.CONTROLLER_STATE_NAMES` of
    ``flm/controller_state`` (NaN for one a message lacks) and whether ``error`` is there at all.
    """

    __slots__ = ()

    def __init__(self) -> None:
        super().__init__(CONTROLLER_STATE_NAMES)

    def __call__(self, state):
        """``(the seven values, whether error is there)`` of one decoded message."""
        position = state[2]
        rows = self.rows(state[1], len(position))
        return (tuple(math.nan if i is None else position[i] for i in rows),
                rows[0] is not None)


def joint_values(state) -> tuple:
    """``[theta, alpha, theta_dot, alpha_dot]`` of a decoded JointState (NaN rates without
    velocities), as the controller reads a state (``state_from_message``); NaN without positions.
    """
    position, velocity = state[2], state[3]
    if len(position) < 2:
        return (math.nan,) * 4
    if len(velocity) < 2:
        return position[0], position[1], math.nan, math.nan
    return position[0], position[1], velocity[0], velocity[1]


def rate_from_stamps(stamps: np.ndarray) -> float:
    """Sample rate (Hz) from the median step of sorted stamps (ns); 0 if unknown."""
    if stamps.size < 2:
        return 0.0
    step = int(np.median(np.diff(stamps)))
    return 1e9 / step if step > 0 else 0.0
