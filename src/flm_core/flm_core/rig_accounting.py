"""What the simulated rig counts about its commands and its clock: the plant node's accounting.

Plain objects with one method per event and no rclpy (``plant_node`` forwards its callbacks to
them through :class:`flm_core.rig_schedule.PlantSchedule`). Wall-clock times come in as integer
nanoseconds (the node passes ``time.monotonic_ns()``), so each is deterministic under test.

:class:`AnswerLedger`
    Per sample: how often it was published, how often answered, and the wall time of its first
    publication, which times the first answer into a :class:`LatencyHistogram`. More answers than
    publications is the evidence :class:`flm_core.rig_schedule.ControllerLatch` weighs.
:class:`RealtimeClock`
    The realtime timer's own ticks: ``overruns`` (ticks due and not made) and ``drift`` (sim minus
    wall time, paused time left out).
:class:`RealtimeCommands`
    The command held (ZOH) between realtime ticks and the count of every stepped sample:
    ``on_time + late + missing + held == samples``.
:func:`status_problems`
    What a ``/diagnostics`` report of the plant says is wrong: the latched states, and the
    counts that grew since the report before.

This module has no rclpy import.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

__all__ = [
    'LATENCY_EDGES_US',
    'LATENCY_KEYS',
    'LatencyHistogram',
    'AnswerLedger',
    'RealtimeClock',
    'RealtimeCommands',
    'status_problems',
]

#: Upper edges (us) of the state->command latency histogram on /diagnostics; one more bin holds
#: the rest (``latency_over_5000us``).
LATENCY_EDGES_US = (250, 500, 750, 1000, 1500, 2000, 3000, 5000)
#: The ``/diagnostics`` key of each bin, in bin order: ``latency_le_<N>us`` per edge, then
#: ``latency_over_<last>us``.
LATENCY_KEYS = tuple(f'latency_le_{edge}us' for edge in LATENCY_EDGES_US) + (
    f'latency_over_{LATENCY_EDGES_US[-1]}us',)

#: Counts whose growth since the last report the plant's status names, with the words it uses.
_GROWTH_WORDS = (('late_commands', 'late commands'), ('missing_commands', 'missing commands'),
                 ('overruns', 'ticks the plant could not make (overruns)'),
                 ('rejected_commands', 'non-finite commands rejected'))

#: Samples whose publications, answers and first publish time are kept (the two-controller check
#: and the latency histogram).
_ANSWERS_KEPT = 4096


class LatencyHistogram:
    """State->command latencies, binned at :data:`LATENCY_EDGES_US`, and the slowest.

    Attributes
    ----------
    counts : list of int
        ``counts[i]`` latencies within ``LATENCY_EDGES_US[i]`` us and above the edge before (not
        cumulative); the last bin holds those above the last edge.
    max_ns : int
        The slowest latency recorded (ns).
    """

    def __init__(self) -> None:
        self.counts = [0] * (len(LATENCY_EDGES_US) + 1)
        self.max_ns = 0

    def record(self, latency_ns: int) -> None:
        """Count one latency (ns); an edge belongs to the bin it closes."""
        latency_us = latency_ns / 1000.0
        index = 0
        for edge in LATENCY_EDGES_US:
            if latency_us <= edge:
                break
            index += 1
        self.counts[index] += 1
        self.max_ns = max(self.max_ns, latency_ns)

    def as_dict(self) -> dict:
        """The ``/diagnostics`` keys: ``latency_le_<N>us`` per edge, ``latency_over_<last>us`` and
        ``latency_max_ms``.
        """
        values = dict(zip(LATENCY_KEYS, self.counts))
        values['latency_max_ms'] = self.max_ns * 1e-6
        return values


class AnswerLedger:
    """Publications and answers per sample stamp, for the newest :data:`_ANSWERS_KEPT` samples.

    A controller answers each publication of a sample at most once, so a sample answered more
    often than it was published has a second answerer (:class:`ControllerLatch` decides whether
    that is a second controller). The first answer to a sample is timed from the sample's first
    publication into :attr:`latency`.

    Attributes
    ----------
    latency : LatencyHistogram
        First answers' latencies since construction (a :meth:`clear` keeps them).
    """

    def __init__(self) -> None:
        self._records: dict[int, list[int]] = {}  # stamp -> [publications, answers, first wall ns]
        self.latency = LatencyHistogram()

    def published(self, stamp_ns: int, now_ns: int) -> None:
        """The sample stamped ``stamp_ns`` was published at wall time ``now_ns``."""
        record = self._records.get(stamp_ns)
        if record is None:
            self._records[stamp_ns] = [1, 0, now_ns]
            if len(self._records) > _ANSWERS_KEPT:
                del self._records[next(iter(self._records))]
        else:
            record[0] += 1

    def answered(self, stamp_ns: int, now_ns: int) -> bool:
        """A command stamped ``stamp_ns`` arrived at wall time ``now_ns``.

        Returns
        -------
        bool
            True when the sample has now been answered more often than it was published. An
            answer to a sample not kept (never published, or forgotten) counts nowhere.
        """
        record = self._records.get(stamp_ns)
        if record is None:
            return False
        record[1] += 1
        if record[1] == 1:
            self.latency.record(now_ns - record[2])
            return False
        return record[1] > record[0]

    def clear(self) -> None:
        """Forget every sample (a reset: stamps start again at 0)."""
        self._records.clear()

class RealtimeClock:
    """Overruns and drift of the realtime timer, counted over segments of running ticks.

    A segment starts at the first tick after construction, a pause, a stop or a reset
    (:meth:`end_segment`) and is anchored at the time that tick was due. By the tick at which
    ``made`` samples were stepped since the anchor, ``(now - anchor) // period`` ticks were due;
    rcl's timer skips the periods it missed when its callback runs late, so every tick due and
    not made is one the plant could not make: an overrun, and sim time falls a period behind wall
    time.

    Parameters
    ----------
    period_ns : int
        The plant's sample period (ns).

    Attributes
    ----------
    overruns : int
        Ticks due and not made, over every segment (never decreases).
    """

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.overruns = 0
        self._overruns_before = 0  # overruns of the segments before the current one
        self._drift_before_ns = 0
        self._segment: tuple[int, int] | None = None  # (wall ns, k) of the anchor
        self._segment_drift_ns = 0

    def tick(self, now_ns: int, k: int, time_until_next: Callable[[], int | None]) -> None:
        """A running tick at wall time ``now_ns``, before the plant steps from sample ``k``.

        Parameters
        ----------
        now_ns : int
            Wall time of the tick.
        k : int
            Sample index the plant is at.
        time_until_next : callable
            Called only at a segment's first tick: ns until the timer's next call (None if it
            cannot tell). The executor has already called the timer, so its next call is one
            period after the time this tick was due: the anchor is the timer's schedule, not this
            tick's possibly late wall time.
        """
        if self._segment is None:
            until_next = time_until_next()
            due_at = now_ns + until_next - self.period_ns if until_next is not None else now_ns
            self._segment = (min(now_ns, due_at), k)
            return
        wall0, k0 = self._segment
        made = k - k0
        due = (now_ns - wall0) // self.period_ns
        self.overruns = max(self.overruns, self._overruns_before + due - made)
        self._segment_drift_ns = made * self.period_ns - (now_ns - wall0)

    def end_segment(self) -> None:
        """Close the current segment (pause, stop, reset): its overruns and drift are kept, and
        the next tick anchors a new one.
        """
        if self._segment is not None:
            self._overruns_before = self.overruns
            self._drift_before_ns += self._segment_drift_ns
            self._segment_drift_ns = 0
            self._segment = None

    @property
    def drift(self) -> float:
        """Sim time minus wall time (s) over the clock's running time; negative when the plant
        falls behind.
        """
        return (self._drift_before_ns + self._segment_drift_ns) * 1e-9


class RealtimeCommands:
    """The command held between realtime ticks (ZOH) and how every stepped sample got its own.

    Each tick steps the plant from sample ``k`` (sim time ``stamp``) with the newest command
    received: counted on time if it answers ``stamp``, late if it answers the sample before,
    missing if it is older or there is none (the older one, or 0 V, is held), and held if the
    watchdog applies 0 V. So ``on_time + late + missing + held == samples``.

    Parameters
    ----------
    period_ns : int
        The plant's sample period (ns).

    Attributes
    ----------
    samples, on_time, late, missing, held : int
        Samples stepped, and how each was commanded.
    latest : tuple of (int, float) or None
        ``(stamp_ns, voltage)`` of the newest command accepted since the last reset.
    """

    def __init__(self, period_ns: int) -> None:
        self.period_ns = period_ns
        self.samples = self.on_time = self.late = self.missing = self.held = 0
        self.latest: tuple[int, float] | None = None

    def receive(self, stamp_ns: int, voltage: float, current_ns: int) -> bool:
        """A command arrived while the plant is at sim time ``current_ns``; True if it is held.

        A command answering no sample published yet (``stamp_ns > current_ns``) or older than the
        command held is never applied (False: stale).
        """
        latest = self.latest
        if stamp_ns > current_ns or (latest is not None and stamp_ns < latest[0]):
            return False
        self.latest = (stamp_ns, voltage)
        return True

    def at_tick(self, current_ns: int, held: bool) -> float:
        """The voltage for the step from ``current_ns``; ``held``: the watchdog applies 0 V."""
        self.samples += 1
        latest = self.latest
        if held:
            self.held += 1
            return 0.0
        if latest is None or latest[0] < current_ns - self.period_ns:
            self.missing += 1
            return latest[1] if latest is not None else 0.0
        if latest[0] != current_ns:
            self.late += 1
        else:
            self.on_time += 1
        return latest[1]

    def reset(self) -> None:
        """Sim time went back to 0: forget the command held (the counts stay)."""
        self.latest = None


def status_problems(counters: Mapping, before: Mapping, command_publishers: Sequence[str]) -> list[str]:
    """The problems a plant report names, in order (the ``/diagnostics`` status message).

    Parameters
    ----------
    counters : mapping
        The plant's counters now (``plant_node``'s ``counters()``).
    before : mapping
        The counters of the report before (empty for the first): counts that grew since are
        named with their growth, so a monitor that shows only the level still sees them.
    command_publishers : sequence of str
        The command topic's publishers, named when two controllers latched.

    Returns
    -------
    list of str
        One phrase per problem; empty when all is well.
    """
    problems = []
    if counters['conflict_latched']:
        problems.append(f"{len(command_publishers)} controllers on one plant "
                        f"({', '.join(command_publishers)}): 0 V latched until reset")
    if counters['interlock_latched']:
        problems.append('deflection interlock latched (0 V until reset)')
    if counters['watchdog_active']:
        problems.append('watchdog: no valid commands, 0 V applied')
    for key, text in _GROWTH_WORDS:
        if counters[key] > before.get(key, 0):
            problems.append(f'{counters[key] - before.get(key, 0)} {text}')
    return problems
