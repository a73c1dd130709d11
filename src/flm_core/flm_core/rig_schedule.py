"""When the simulated rig steps, and with which command: the plant node's scheduling machines.

``plant_node`` owns simulated time. Which sample it steps next, with which voltage, when it re-sends
a sample, when it gives up on its controller and when it refuses a second one are decided here, by
plain objects with one method per event and no rclpy; the node forwards its callbacks to them and
publishes what they decide. Wall-clock times come in as integer nanoseconds (the node passes
``time.monotonic_ns()``), so every machine is deterministic under test.

:class:`CommandWatchdog`
    No valid command for ``command_timeout`` (wall) -> 0 V; in lockstep it arms at the first valid
    command, and while tripped the plant coasts at real-time pace.
:class:`ControllerLatch`
    A controller answers each publication at most once; more answers than publications
    (:class:`flm_core.rig_accounting.AnswerLedger`) with two publishers on the command topic is a
    second controller: 0 V is latched until reset.
:class:`PlantSchedule`
    The plant's schedule in ``lockstep`` or ``realtime`` mode, built from the machines above and
    those of :mod:`flm_core.rig_accounting`: lockstep gating and its re-send, pause, stop time and
    reset, and what ``/diagnostics`` reports of them.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from flm_core.rig_accounting import AnswerLedger, RealtimeClock, RealtimeCommands

__all__ = [
    'MODES',
    'CommandWatchdog',
    'ControllerLatch',
    'CommandDecision',
    'WatchdogDecision',
    'PlantSchedule',
]

#: The plant's scheduling modes (``plant_node``'s ``mode`` parameter).
MODES = ('lockstep', 'realtime')

#: How late (ns) a watchdog tick may be before the delay counts as the plant's own deafness (the
#: node ticks the watchdog every 10 ms).
_WATCHDOG_SLACK_NS = 50_000_000

#: Least wall time (ns) between two graph checks for a second controller: a query per duplicate
#: would slow a plant flooded by one publisher; twice a second catches a second controller, which
#: answers every sample.
_PUBLISHER_CHECK_NS = 500_000_000


def _seconds_to_ns(seconds: float, name: str) -> int:
    if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds > 0):
        raise ValueError(f'{name} = {seconds!r} must be a finite number of seconds > 0')
    return round(seconds * 1e9)


class ControllerLatch:
    """Two controllers on one plant: latch 0 V until reset.

    The evidence comes in two events: :meth:`on_excess_answer` (a sample answered more often than
    published, :meth:`flm_core.rig_accounting.AnswerLedger.answered`) says whether the graph
    should be asked now, and :meth:`on_publishers` gives the answer: two or more publishers on the
    command topic latch. One publisher sending twice (a hostile or broken one) is not a second rig
    and latches nothing.

    Attributes
    ----------
    latched : bool
        0 V is applied until :meth:`reset`.
    conflicts : int
        How often it latched (a reset keeps the count).
    """

    def __init__(self) -> None:
        self.latched = False
        self.conflicts = 0
        self._next_check_ns: int | None = None

    def on_excess_answer(self, now_ns: int) -> bool:
        """A sample was answered more often than published; True when the graph is to be asked.

        Not while latched, and at most once per 0.5 s of wall time.
        """
        if self.latched or (self._next_check_ns is not None and now_ns < self._next_check_ns):
            return False
        self._next_check_ns = now_ns + _PUBLISHER_CHECK_NS
        return True

    def on_publishers(self, count: int) -> bool:
        """The graph holds ``count`` publishers on the command topic; True when this latches."""
        if self.latched or count < 2:
            return False
        self.latched = True
        self.conflicts += 1
        return True

    def voltage(self, command: float) -> float:
        """The command the plant steps with: 0 V while latched."""
        return 0.0 if self.latched else command

    def reset(self) -> None:
        """Unlatch (``flm/reset``); the conflict count stays."""
        self.latched = False


class CommandWatchdog:
    """No valid command for ``timeout_ns`` of wall time -> 0 V until commands return.

    Parameters
    ----------
    timeout_ns : int
        Wall time (ns) without a valid command after which it trips (``command_timeout``).
    now_ns : int
        Wall time at construction: the silence is timed from here until the first feed.
    armed : bool
        Whether it may trip before its first :meth:`feed`. Lockstep arms at the first valid
        command (a plant waiting at t = 0 for a controller that starts late does not run ahead at
        0 V); realtime is armed from the start.

    Attributes
    ----------
    active : bool
        Tripped: 0 V is applied.
    trips : int
        How often it tripped.
    trip_stamp_ns : int
        Sim time of the sample the last trip happened at (0 after a reset): an answer to an
        older sample proves nothing about the controller now.
    coasted : int
        Lockstep samples stepped at 0 V while tripped (:meth:`coast`).
    """

    def __init__(self, timeout_ns: int, now_ns: int, *, armed: bool = False) -> None:
        self.timeout_ns = timeout_ns
        self.armed = armed
        self.active = False
        self.trips = 0
        self.trip_stamp_ns = 0
        self.coasted = 0
        self._last_valid_ns = now_ns
        self._last_tick_ns = now_ns
        self._coast_start_ns = now_ns
        self._coast_steps = 0

    def feed(self, now_ns: int) -> None:
        """A valid command arrived: the silence restarts, and the watchdog is armed."""
        self._last_valid_ns = now_ns
        self.armed = True

    def excuse(self, now_ns: int) -> None:
        """The silence so far is not the controller's (the plant was paused or reset)."""
        self._last_valid_ns = now_ns

    def on_tick(self, now_ns: int, running: bool, stamp_ns: int) -> bool:
        """The periodic tick at wall time ``now_ns``; True when it trips now.

        Parameters
        ----------
        now_ns : int
            Wall time of the tick.
        running : bool
            The plant's clock runs (not paused, not past its stop time). While it does not, the
            silence is not the controller's.
        stamp_ns : int
            Sim time of the current sample (kept as :attr:`trip_stamp_ns` on a trip).

        Notes
        -----
        A tick more than 50 ms later than the one before means the process could not listen (a
        long callback, no CPU): commands may be waiting in its queue, so that delay is not counted
        as the controller's silence.
        """
        deaf_ns = now_ns - self._last_tick_ns - _WATCHDOG_SLACK_NS
        self._last_tick_ns = now_ns
        if deaf_ns > 0:
            self._last_valid_ns += deaf_ns
        if not running:
            self._last_valid_ns = now_ns
            return False
        if self.armed and not self.active and now_ns - self._last_valid_ns > self.timeout_ns:
            self.active = True
            self.trips += 1
            self.trip_stamp_ns = stamp_ns
            self._coast_start_ns = now_ns
            self._coast_steps = 0
            return True
        return False

    def coast(self, now_ns: int, period_ns: int, limit: int | None = None) -> int:
        """Lockstep while tripped: how many 0 V samples are due now to keep real-time pace.

        Free-running at 0 V as the motor would coast on the bench: one sample per ``period_ns``
        of wall time since the trip (or since the resume, :meth:`restart_coast`), less those
        already coasted, at most ``limit`` (the samples left before the stop time). The samples
        returned are counted as stepped.
        """
        if not self.active:
            return 0
        due = (now_ns - self._coast_start_ns) // period_ns - self._coast_steps
        steps = max(0, due if limit is None else min(due, limit))
        self._coast_steps += steps
        self.coasted += steps
        return steps

    def restart_coast(self, now_ns: int) -> None:
        """Resumed while tripped: coast on from ``now_ns``; the paused time is not owed as a burst
        of 0 V samples.
        """
        if self.active:
            self._coast_start_ns = now_ns
            self._coast_steps = 0

    def clear(self) -> bool:
        """Commands are back; True if it was tripped."""
        was_active, self.active = self.active, False
        return was_active

    def reset(self, now_ns: int) -> None:
        """The plant went back to t = 0: untripped, trip stamp 0, silence timed from ``now_ns``.

        Counters and arming stay.
        """
        self.active = False
        self.trip_stamp_ns = 0
        self._last_valid_ns = now_ns

@dataclass(frozen=True)
class CommandDecision:
    """What the plant does on a command (:meth:`PlantSchedule.on_command`).

    Attributes
    ----------
    step : float or None
        Step the plant now with this command (None: do not step).
    resend : bool
        Publish the current sample again.
    cleared : bool
        The watchdog has just cleared: commands are back.
    """

    step: float | None = None
    resend: bool = False
    cleared: bool = False


@dataclass(frozen=True)
class WatchdogDecision:
    """What the plant does on a watchdog tick (:meth:`PlantSchedule.on_watchdog_tick`).

    Attributes
    ----------
    tripped : bool
        The watchdog has just tripped: 0 V from now on.
    coast : int
        Lockstep: step the plant this many times at 0 V now.
    resend : bool
        Lockstep: publish the current sample again (no command came for ``resend_period``).
    """

    tripped: bool = False
    coast: int = 0
    resend: bool = False


_NOTHING = CommandDecision()
_CLEARED = CommandDecision(cleared=True)
_QUIET = WatchdogDecision()
_RESEND = WatchdogDecision(resend=True)


class PlantSchedule:
    """The plant's schedule: when it steps, with which command, and what it counts.

    ``lockstep``
        The plant steps from sample ``k`` only on a command stamped ``k * period``, computed from
        the state it published; while it waits it re-sends the sample every ``resend_period``.
    ``realtime``
        A wall-clock timer steps at the rate with the newest command held
        (:class:`RealtimeCommands`, :class:`RealtimeClock`).

    In both, :class:`CommandWatchdog` applies 0 V when valid commands stop (lockstep then coasts
    at real-time pace), :class:`ControllerLatch` 0 V when two controllers answer, and
    :class:`AnswerLedger` times every sample's first answer.

    Parameters
    ----------
    mode : {'lockstep', 'realtime'}
        Scheduling mode.
    period_ns : int
        Sample period (ns).
    now_ns : int
        Wall time at construction.
    command_timeout : float
        Watchdog timeout (wall s).
    resend_period : float
        Lockstep: re-send the current sample after this long without a command (wall s).
    stop_time : float
        Stop stepping once sim time reaches this (s); 0 runs on.
    paused : bool
        Start paused.

    Attributes
    ----------
    paused : bool
        Paused (:meth:`pause`).
    rejected_commands : int
        Non-finite commands, counted on receipt.
    stale_commands : int
        Commands whose stamp answers no sample the plant can step (lockstep: not the current one;
        realtime: from the future or older than the command held).
    watchdog, ledger, latch, clock, commands
        The machines (:class:`CommandWatchdog`, :class:`AnswerLedger`, :class:`ControllerLatch`,
        :class:`RealtimeClock`, :class:`RealtimeCommands`).

    Raises
    ------
    ValueError
        On an unknown mode, a period that is not a positive integer, or a time that is not a
        finite positive number of seconds (``stop_time``: >= 0).
    """

    def __init__(self, mode: str, period_ns: int, now_ns: int, *, command_timeout: float,
                 resend_period: float, stop_time: float = 0.0, paused: bool = False) -> None:
        if mode not in MODES:
            raise ValueError(f"mode = {mode!r} must be one of {', '.join(MODES)}")
        if not isinstance(period_ns, int) or period_ns <= 0:
            raise ValueError(f'period_ns = {period_ns!r} must be an integer number of ns > 0')
        self.mode = mode
        self.period_ns = period_ns
        self.paused = bool(paused)
        self.rejected_commands = 0
        self.stale_commands = 0
        self.watchdog = CommandWatchdog(_seconds_to_ns(command_timeout, 'command_timeout'), now_ns,
                                        armed=mode == 'realtime')
        self.ledger = AnswerLedger()
        self.latch = ControllerLatch()
        self.clock = RealtimeClock(period_ns)
        self.commands = RealtimeCommands(period_ns)
        self._resend_ns = 0
        self._stop_ns: int | None = None  # None: no stop time
        self._last_publish_ns = now_ns
        self._steps = 0  # steps since the last loop_rate
        self._rate_since_ns = now_ns
        self.configure(resend_period=resend_period, stop_time=stop_time)

    def configure(self, *, command_timeout: float | None = None, resend_period: float | None = None,
                  stop_time: float | None = None) -> None:
        """Change the live settings (those given); the state and counters stay.

        Raises
        ------
        ValueError
            As the constructor.
        """
        if command_timeout is not None:
            self.watchdog.timeout_ns = _seconds_to_ns(command_timeout, 'command_timeout')
        if resend_period is not None:
            self._resend_ns = _seconds_to_ns(resend_period, 'resend_period')
        if stop_time is not None:
            if not (isinstance(stop_time, (int, float)) and math.isfinite(stop_time)
                    and stop_time >= 0):
                raise ValueError(f'stop_time = {stop_time!r} must be a finite number of seconds >= 0')
            # Any stop time > 0 stops, one below half a nanosecond at once (at sample 0).
            self._stop_ns = round(stop_time * 1e9) if stop_time > 0.0 else None

    # -- the clock ---------------------------------------------------------------------------
    def stopped(self, k: int) -> bool:
        """Sample ``k`` is at or past the stop time."""
        return self._stop_ns is not None and k * self.period_ns >= self._stop_ns

    def running(self, k: int) -> bool:
        """The plant's clock runs at sample ``k``: not paused and not stopped."""
        return not self.paused and not self.stopped(k)

    def _steps_left(self, k: int) -> int | None:
        """Steps from sample ``k`` before the stop time (None: no stop time)."""
        if self._stop_ns is None:
            return None
        return max(0, -(-(self._stop_ns - k * self.period_ns) // self.period_ns))

    # -- events ------------------------------------------------------------------------------
    def on_published(self, k: int, now_ns: int) -> None:
        """Sample ``k`` was published (first time or re-sent) at wall time ``now_ns``."""
        self._last_publish_ns = now_ns
        self.ledger.published(k * self.period_ns, now_ns)

    def on_answer(self, stamp_ns: int, now_ns: int) -> bool:
        """A command stamped ``stamp_ns`` arrived (any voltage, any mode, also while paused).

        Returns
        -------
        bool
            True when the graph is to be asked how many publishers the command topic has (the
            answer goes to :meth:`on_publishers`): a sample was answered more often than it was
            published.
        """
        return self.ledger.answered(stamp_ns, now_ns) and self.latch.on_excess_answer(now_ns)

    def on_publishers(self, count: int) -> bool:
        """The command topic has ``count`` publishers on the graph; True when 0 V latches now."""
        return self.latch.on_publishers(count)

    def on_command(self, stamp_ns: int, voltage: float, k: int, now_ns: int) -> CommandDecision:
        """A command (after :meth:`on_answer`) while the plant is at sample ``k``.

        A non-finite voltage is counted at once (a realtime tick applies only the newest
        command, and every bad one must show); it never feeds the watchdog, and stepped with, it
        gives 0 V (the plant's amplifier rule).
        """
        valid = math.isfinite(voltage)
        if not valid:
            self.rejected_commands += 1
        if self.mode == 'lockstep':
            return self._lockstep_command(stamp_ns, voltage, valid, k, now_ns)
        if not self.commands.receive(stamp_ns, voltage, k * self.period_ns):
            self.stale_commands += 1
            return _NOTHING
        if valid:
            self.watchdog.feed(now_ns)
            if self.watchdog.clear():
                return _CLEARED
        return _NOTHING

    def _lockstep_command(self, stamp_ns: int, voltage: float, valid: bool, k: int,
                          now_ns: int) -> CommandDecision:
        if not self.running(k):
            return _NOTHING
        current = k * self.period_ns
        watchdog = self.watchdog
        if watchdog.active:
            # Coasting at real-time pace, the plant is always ahead of a returning controller, so
            # its answers never match the current stamp: any valid answer to a sample published
            # since the trip means commands are back. Hold here and wait for the current one.
            if valid and watchdog.trip_stamp_ns <= stamp_ns <= current:
                watchdog.feed(now_ns)
                watchdog.clear()
                if stamp_ns == current:
                    return CommandDecision(step=voltage, cleared=True)
                self.stale_commands += 1
                return CommandDecision(resend=True, cleared=True)
            self.stale_commands += 1
            return _NOTHING
        if stamp_ns != current:
            if valid and watchdog.trip_stamp_ns <= stamp_ns < current:
                # An answer to an earlier sample (a re-send's duplicate, or a controller working
                # through the states it missed after a cut or the watchdog): late, but alive.
                watchdog.feed(now_ns)
            self.stale_commands += 1
            return _NOTHING
        if valid:
            watchdog.feed(now_ns)
        return CommandDecision(step=voltage)

    def on_watchdog_tick(self, k: int, now_ns: int) -> WatchdogDecision:
        """The periodic watchdog tick (every 10 ms) while the plant is at sample ``k``.

        Trips the watchdog after ``command_timeout`` of silence; while tripped, lockstep coasts
        at 0 V at real-time pace up to the stop time; otherwise lockstep re-sends the current
        sample when nothing was published for ``resend_period``.
        """
        running = self.running(k)
        tripped = self.watchdog.on_tick(now_ns, running, k * self.period_ns)
        if not running:
            return _QUIET
        if self.watchdog.active:
            coast = 0
            if self.mode == 'lockstep':
                coast = self.watchdog.coast(now_ns, self.period_ns, self._steps_left(k))
            return WatchdogDecision(tripped=tripped, coast=coast) if tripped or coast else _QUIET
        if self.mode == 'lockstep' and now_ns - self._last_publish_ns > self._resend_ns:
            return _RESEND
        return _QUIET

    def on_realtime_tick(self, k: int, now_ns: int,
                         time_until_next: Callable[[], int | None]) -> float | None:
        """The realtime timer fired while the plant is at sample ``k``.

        Returns
        -------
        float or None
            The command to step with (counted in :attr:`commands`), or None when the clock does
            not run (paused or stopped: the segment ends, and the timer should stop).
        """
        if not self.running(k):
            self.clock.end_segment()
            return None
        self.clock.tick(now_ns, k, time_until_next)
        return self.commands.at_tick(k * self.period_ns, self.watchdog.active)

    def on_step(self, command: float) -> float:
        """The plant is about to step with ``command``; returns the command it is given (0 V while
        two controllers are latched).
        """
        self._steps += 1
        return self.latch.voltage(command)

    def pause(self, paused: bool, now_ns: int) -> None:
        """Pause or resume at wall time ``now_ns`` (``flm/pause``)."""
        self.paused = bool(paused)
        self.clock.end_segment()
        self.watchdog.excuse(now_ns)
        if not self.paused:
            self.watchdog.restart_coast(now_ns)

    def reset(self, now_ns: int) -> None:
        """The plant went back to its initial state at t = 0 (``flm/reset``).

        Unlatches, untrips, forgets the samples and the command held; every counter keeps
        counting since construction.
        """
        self.clock.end_segment()
        self.ledger.clear()
        self.latch.reset()
        self.watchdog.reset(now_ns)
        self.commands.reset()

    # -- reports -----------------------------------------------------------------------------
    @property
    def watchdog_samples(self) -> int:
        """Samples stepped at 0 V by the watchdog (realtime held + lockstep coasted)."""
        return self.commands.held + self.watchdog.coasted

    def loop_rate(self, now_ns: int) -> float:
        """Steps per wall second since the last call (or construction); restarts the count."""
        elapsed_ns = max(now_ns - self._rate_since_ns, 1)
        rate = self._steps / (elapsed_ns * 1e-9)
        self._rate_since_ns = now_ns
        self._steps = 0
        return rate

    def timing(self) -> dict:
        """Realtime accounting and the latency histogram, as reported on ``/diagnostics``.

        ``realtime_samples`` = ``on_time_commands + late_commands + missing_commands`` + the
        watchdog's realtime samples; ``overruns`` and ``drift`` as :class:`RealtimeClock`;
        ``latency_le_<N>us`` counts first answers to a sample within N us of its publication (not
        cumulative), ``latency_max_ms`` the slowest.
        """
        return {'realtime_samples': self.commands.samples, 'on_time_commands': self.commands.on_time,
                'overruns': self.clock.overruns, 'drift': self.clock.drift,
                **self.ledger.latency.as_dict()}
