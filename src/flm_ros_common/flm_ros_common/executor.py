"""The Jazzy ``main`` shape shared by every flm executable, and the executor that spins it.

Every flm node spins on :class:`HotPathExecutor`: rclpy's ``SingleThreadedExecutor`` for everything
(services, parameters, timers, ``/clock``), except the few entities a node names as its per-sample
path (:meth:`hot_path` on the node), which it serves from a wait set of their own. The default
executor rebuilds a wait set of every entity of the node (a dozen services, timers, waitables) on
every wake-up, which bounds a lockstep loop at a third of what the middleware can do here
(bench/results.md, figure 3); the lean wait set costs a few microseconds. The rest is served at
least every ``housekeeping_period`` (tasks, added nodes, a shutdown from another thread wait for
it; under rclpy's own signal handlers SIGINT wakes the hot wait at once).

A hot path may name the entity that paces the housekeeping (:attr:`HotPath.housekeeping_after`):
the housekeeping's empty poll of the general wait set costs 200-350 us here, and landing at any
point of a 1 kHz sample it held the controller's answer past the plant's next tick, in bursts 20 ms
(its period) apart, when the rig shared one core. ``flm run --mode realtime`` with every process
on one core (``taskset -c 0``, 15 s runs, 2026-12-24): unpaced 1.12-4.49 % late + missing (4
runs); paced (the controller right after it answered, the realtime plant half a period after its
tick) 0.30-1.24 % in 11 of 12 runs, interleaved with those; with a ``sched_yield`` before the
housekeeping and the plant's ``/clock`` moved into the slack too (the remaining lates had
gathered at the samples that sent it), 0.21-0.37 % in 6 of 6. One paced run fell to 40 % from its
6th second on, the plant overrunning and the recorder losing messages; not seen again in the 19
runs after it, and not explained.

rclpy 7.1's experimental C++ ``EventsExecutor`` (driven by a ``spin_once`` loop under our own signal
handlers, which stops it cleanly) was measured against this one, interleaved in one run
(2026-12-16, load 2.8, ``bench/figures/closed_loop_lockstep.py``): it is the faster executor for a
bare ping-pong (2817 against 1091 round trips/s for ``SingleThreadedExecutor``), but it runs the
lockstep loop of plant_node + ismc_node at 1487 samples/s against 2206 here (median of 3 windows
of 3 s): with a dozen services, timers and parameter events per node it takes an event for every
one, while this executor waits on the two or three per-sample entities only.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import rclpy
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import (
    ConditionReachedException,
    ExternalShutdownException,
    ShutdownException,
    SingleThreadedExecutor,
    TimeoutException,
)
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.publisher import Publisher
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription

from flm_core.errors import FlmError
from flm_ros_common.interface import matched_key, matched_publishers_key
from flm_ros_common.startup import init_ros, leave_process, stop_signals

__all__ = ['run_node', 'run_nodes', 'hot_path', 'hot_path_subscription', 'HotPath', 'HotSubscription',
           'HotPathExecutor', 'EndpointMatches', 'serve_ready', 'take_queued']

RCLError = _rclpy.RCLError
InvalidHandle = _rclpy.InvalidHandle


def hot_path(matched=None) -> dict:
    """Keyword arguments for a publisher on the per-sample path.

    rclpy gives every publisher and subscription two QoS event handlers by default (incompatible QoS
    and type warnings); the executor re-adds each to its wait set on every spin, which costs a
    lockstep loop about a third of its time here. Our per-sample topics are matched by our own
    nodes with our own QoS, so they go without; the other topics keep the warnings.

    Parameters
    ----------
    matched : callable, optional
        Called with rclpy's ``QoSPublisherMatchedInfo`` when the publisher matches or loses a
        subscription (:class:`EndpointMatches`); served with the housekeeping, never on the
        per-sample wait.
    """
    return {'event_callbacks': PublisherEventCallbacks(matched=matched, use_default_callbacks=False)}


def hot_path_subscription(matched=None) -> dict:
    """As :func:`hot_path`, for a subscription (``matched`` gets rclpy's
    ``QoSSubscriptionMatchedInfo``).
    """
    return {'event_callbacks': SubscriptionEventCallbacks(matched=matched, use_default_callbacks=False)}


class EndpointMatches:
    """What a node's per-sample publishers and subscriptions have matched, each counted on its own side.

    A subscriber that the graph shows, or that has matched the publisher from its side, may still
    miss what is published next: the publisher sends to the subscriptions *it* has matched, and
    the two sides discover each other independently (on a loaded machine seconds apart; the
    recorder lost a restarted controller's first 2.7 s of commands that way). The other way round,
    a subscription drops what a publisher it has not matched yet sends to it. Each node reports
    both counts on /diagnostics (:func:`~flm_ros_common.interface.matched_key`,
    :func:`~flm_ros_common.interface.matched_publishers_key`) and publishes a report as soon as
    one changes, so ``flm run`` can resume the plant only when every publisher sends to every
    subscriber and every subscriber hears every publisher.

    Parameters
    ----------
    on_change : callable
        Called with no argument after a publisher's or a subscription's match count changed.
    """

    def __init__(self, on_change) -> None:
        self._endpoints = []
        self._on_change = on_change

    def publisher_options(self) -> dict:
        """``create_publisher`` keyword arguments: :func:`hot_path` with the match event."""
        return hot_path(matched=self._matched)

    def subscription_options(self) -> dict:
        """``create_subscription`` keyword arguments: :func:`hot_path_subscription` with the match
        event.
        """
        return hot_path_subscription(matched=self._matched)

    def watch(self, endpoint):
        """Count the matches of ``endpoint``, a publisher created with :meth:`publisher_options` or
        a subscription created with :meth:`subscription_options`; returns it.
        """
        if not isinstance(endpoint, (Publisher, Subscription)):
            raise TypeError(f'a publisher or a subscription, not {type(endpoint).__name__}')
        self._endpoints.append(endpoint)
        return endpoint

    def counts(self) -> dict[str, int]:
        """``{matched_key(topic): subscriptions matched}`` for every watched publisher and
        ``{matched_publishers_key(topic): publishers matched}`` for every watched subscription.
        """
        counts = {}
        for endpoint in self._endpoints:
            if isinstance(endpoint, Publisher):
                counts[matched_key(endpoint.topic_name)] = endpoint.get_subscription_count()
            else:
                counts[matched_publishers_key(endpoint.topic_name)] = endpoint.get_publisher_count()
        return counts

    def _matched(self, info) -> None:
        self._on_change()


@dataclass
class HotSubscription:
    """A subscription on a node's per-sample path.

    Parameters
    ----------
    subscription : rclpy.subscription.Subscription
        Created on the node as usual (its callback is what gets called).
    newest_only : bool
        Take every message queued and call the callback with the newest one only: a controller
        that fell behind answers the state that is current, not a backlog the plant has moved
        past. ``False`` calls the callback for each message in order.

    Attributes
    ----------
    skipped : int
        Messages taken and dropped because a newer one was queued behind them.
    """

    subscription: object
    newest_only: bool = False
    skipped: int = 0


@dataclass
class HotPath:
    """What a node puts on its per-sample path: subscriptions and timers (e.g. a realtime tick).

    Attributes
    ----------
    subscriptions : list of HotSubscription
        Waited on: each message wakes the executor and is delivered to its callback.
    timers : list of rclpy.timer.Timer
        Waited on and called as they fall due.
    polled : list of rclpy.subscription.Subscription
        Never waited on by either wait set, and never delivered to their callbacks: the node takes
        their messages itself (:func:`take_queued`) in one of its callbacks. A realtime plant
        drains its commands at each tick this way and wakes once a sample, not twice.
    housekeeping_after : HotSubscription or rclpy.timer.Timer, optional
        One of ``subscriptions`` or ``timers`` that paces the housekeeping: once it is due, the
        housekeeping runs ``housekeeping_delay`` after this entity is next served, where it
        cannot hold up the loop's next message (a controller: right after it answered; a
        realtime plant: half a period after its tick). While the entity is not served (a
        paused plant) the housekeeping keeps its own period; at most one period late.
    housekeeping_delay : float
        Seconds after ``housekeeping_after`` is served (>= 0).
    slack : callable, optional
        Called once ``housekeeping_delay`` after each serving of ``housekeeping_after`` (before
        a housekeeping due then): the node's per-sample work that the loop does not wait for
        (a realtime plant's ``/clock``). A serving that comes first moves it on: the node sends
        what is still pending itself.
    slack_wanted : callable, optional
        Asked once the serving's callbacks have run: ``False`` (nothing pending) and the
        executor does not wake for that slack. A realtime plant has something for 1 tick in 10
        (its ``/clock``); the wake-up for nothing cost it 30-60 us of its 220 us of CPU a tick
        (8 s of ticks in-process, 2026-12-24).
    """

    subscriptions: list = field(default_factory=list)
    timers: list = field(default_factory=list)
    polled: list = field(default_factory=list)
    housekeeping_after: object = None
    housekeeping_delay: float = 0.0
    slack: object = None
    slack_wanted: object = None


class _Lean(NamedTuple):
    """One consistent snapshot of the hot path: its entities and the wait set sized for them.

    Built whole by :meth:`HotPathExecutor._rebuild` and swapped in with one assignment, so a spin
    in another thread sees either the old snapshot or the new one, never lists of one and a wait
    set of the other.
    """

    subscriptions: tuple
    timers: tuple
    entities: frozenset
    wait_set: object
    pacing: dict  # id(entity) -> (housekeeping delay (ns) after it is served, slack, wanted)


class HotPathExecutor(SingleThreadedExecutor):
    """A single-threaded executor that serves the nodes' per-sample entities from a lean wait set.

    A node added with a ``hot_path()`` method returning a :class:`HotPath` has those subscriptions
    and timers taken out of the general wait set; each :meth:`spin_once` waits on them (plus the
    SIGINT guard condition) only, and serves whatever else is ready every ``housekeeping_period``,
    for at most a tenth of it. Callbacks run in this
    thread, in the order their entities become ready, as with ``SingleThreadedExecutor``; with no
    hot path it behaves as ``SingleThreadedExecutor``.

    Parameters
    ----------
    context : rclpy.context.Context, optional
    housekeeping_period : float
        Longest time (s) services, parameter requests and the nodes' other timers and
        subscriptions wait while the hot path is busy.
    """

    def __init__(self, *, context=None, housekeeping_period: float = 0.02) -> None:
        if not housekeeping_period > 0.0:
            raise ValueError(f'housekeeping_period must be > 0 s, got {housekeeping_period!r}')
        super().__init__(context=context)
        self._housekeeping_ns = int(housekeeping_period * 1e9)
        self._next_housekeeping = 0
        self._hot = {}  # node -> HotPath
        self._hot_lock = threading.RLock()  # add_node re-enters through node.executor = self
        self._lean = _Lean((), (), frozenset(), None, {})
        self._paced_ns = None  # when the pacing entity's last serving puts the housekeeping
        self._slack_ns = None  # when the pending slack callback runs
        self._slack = None
        self._slack_wanted = None

    # -- registration -------------------------------------------------------------------------------
    def add_node(self, node) -> bool:
        """Add ``node``; its ``hot_path()`` entities, if it has the method, go on the lean wait set."""
        hot = getattr(node, 'hot_path', None)
        with self._hot_lock:
            added = super().add_node(node)
            if added and callable(hot):
                self._hot[node] = hot()
                self._rebuild()
        return added

    def remove_node(self, node) -> None:
        """Remove ``node`` and its hot path."""
        with self._hot_lock:
            super().remove_node(node)
            if self._hot.pop(node, None) is not None:
                self._rebuild()

    def _rebuild(self) -> None:
        subscriptions = tuple(h for path in self._hot.values() for h in path.subscriptions)
        timers = tuple(t for path in self._hot.values() for t in path.timers)
        polled = [s for path in self._hot.values() for s in path.polled]
        # The entities themselves, not their id(): an id is reused once its entity is collected,
        # and a new entity that got it would never be served.
        entities = frozenset([h.subscription for h in subscriptions] + list(timers) + polled)
        pacing = {id(path.housekeeping_after): (int(path.housekeeping_delay * 1e9), path.slack,
                                                path.slack_wanted)
                  for path in self._hot.values() if path.housekeeping_after is not None}
        wait_set = None
        if entities:
            wait_set = _rclpy.WaitSet(len(subscriptions), 1, len(timers), 0, 0, 0,
                                      self._context.handle)
        self._lean = _Lean(subscriptions, timers, entities, wait_set, pacing)
        self._paced_ns = self._slack_ns = self._slack = self._slack_wanted = None
        self._next_housekeeping = 0

    def can_execute(self, entity) -> bool:
        """Whether the general wait set serves ``entity`` (the hot path's entities: never)."""
        return entity not in self._lean.entities and super().can_execute(entity)

    # -- spinning -----------------------------------------------------------------------------------
    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Serve the hot path for up to ``timeout_sec`` (``None``: until something happens)."""
        if not self._lean.entities:
            super().spin_once(timeout_sec)
            return
        now = time.monotonic_ns()
        at = self._housekeeping_at(now)
        self._drop_unwanted_slack()  # nothing pending: no wake-up for it
        if self._slack_ns is not None:
            at = min(at, self._slack_ns)
        wait_ns = max(0, at - now)
        if timeout_sec is not None and timeout_sec >= 0:
            wait_ns = min(wait_ns, int(timeout_sec * 1e9))
        woken = self._wait_hot(wait_ns)
        now = time.monotonic_ns()
        self._drop_unwanted_slack()  # the serving just now may have left nothing for it
        if self._slack_ns is not None and now >= self._slack_ns:
            slack, self._slack_ns, self._slack = self._slack, None, None
            slack()
        if woken or now >= self._housekeeping_at(now):
            if self._paced_ns is not None:
                # On a shared core under SCHED_FIFO the readers just woken by this node's publish
                # (the plant's command reader) run before the housekeeping, not after it.
                os.sched_yield()
            self._housekeeping()

    def _drop_unwanted_slack(self) -> None:
        """Forget the pending slack if its node says it has nothing to send
        (:attr:`HotPath.slack_wanted`).
        """
        if self._slack_ns is not None and self._slack_wanted is not None and not self._slack_wanted():
            self._slack_ns = self._slack = None

    def _housekeeping_at(self, now: int) -> int:
        """When the next housekeeping runs (monotonic ns): every ``housekeeping_period``, or,
        on a paced hot path (:attr:`HotPath.housekeeping_after`), in the first slot after it
        falls due; a pace that stopped for a period no longer holds it back, and none holds it
        more than one period past due. Why it is paced: the module docstring.
        """
        due = self._next_housekeeping
        paced = self._paced_ns
        if paced is None:
            return due
        latest = due + self._housekeeping_ns  # a pace that never leaves room holds it no longer
        if paced >= due:
            return min(paced, latest)
        if now - paced > self._housekeeping_ns:
            return due
        return latest

    def spin_once_until_future_complete(self, future, timeout_sec=None) -> None:
        """As :meth:`spin_once` (so ``spin_until_future_complete`` serves the hot path too); the
        caller checks the future between spins.
        """
        timeout = getattr(timeout_sec, 'timeout', timeout_sec)
        self.spin_once(timeout)

    def _wait_hot(self, timeout_ns: int) -> bool:
        """Wait up to ``timeout_ns`` on the hot path and serve it; ``True`` if SIGINT woke it."""
        subs, timers, _, lean, pacing = self._lean  # one snapshot: another thread may swap it
        sigint = self._sigint_gc
        if sigint is None:  # shut down
            return True
        try:
            lean.clear_entities()
            for hot in subs:
                lean.add_subscription(hot.subscription.handle)
            for timer in timers:
                lean.add_timer(timer.handle)
            # Not the executor's own guard condition: every callback the general wait set runs
            # triggers it, so it would turn each housekeeping into the next one's wake-up. Tasks,
            # added nodes and a shutdown from another thread wait for the next housekeeping.
            lean.add_guard_condition(sigint.handle)
            lean.wait(timeout_ns)
        except InvalidHandle:
            # An entity was destroyed under us (its node is being removed): the next spin has
            # the new snapshot.
            return False
        # Messages before timers: a command that arrived with the realtime tick is the tick's
        # command, not a late one.
        for index, hot in enumerate(subs):
            if lean.is_ready('subscription', index):
                if pacing:
                    self._pace(pacing, hot)
                self._take(hot)
        for index, timer in enumerate(timers):
            if lean.is_ready('timer', index):
                if pacing:
                    self._pace(pacing, timer)
                self._call_timer(timer)
        return lean.is_ready('guard_condition', 0)

    def _pace(self, pacing: dict, entity) -> None:
        paced = pacing.get(id(entity))
        if paced is not None:
            delay, slack, wanted = paced
            self._paced_ns = time.monotonic_ns() + delay
            if slack is not None:
                self._slack_ns, self._slack, self._slack_wanted = self._paced_ns, slack, wanted

    @staticmethod
    def _call_timer(timer) -> None:
        try:
            with timer.handle:
                if not timer.handle.is_timer_ready():
                    return
                timer.handle.call_timer()
        except InvalidHandle:
            return
        timer.callback()

    @staticmethod
    def _take(hot: HotSubscription) -> None:
        sub = hot.subscription
        with_info = sub._callback_type is Subscription.CallbackType.WithMessageInfo
        try:
            with sub.handle:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                if taken is None:
                    return
                if not hot.newest_only:
                    while taken is not None:
                        _deliver(sub, taken, with_info)
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    return
                newest = taken
                while taken is not None:
                    newest = taken
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    if taken is not None:
                        hot.skipped += 1
        except InvalidHandle:
            return
        _deliver(sub, newest, with_info)

    def _housekeeping(self) -> None:
        """Run the callbacks of the general wait set that are ready, for at most a tenth of the
        housekeeping period (a backlog there must not starve the hot path).
        """
        self._next_housekeeping = time.monotonic_ns() + self._housekeeping_ns
        serve_ready(self, self._housekeeping_ns * 1e-10)

    def spin(self) -> None:
        """Execute callbacks until shutdown."""
        while self._context.ok() and not self._is_shutdown:
            self.spin_once()


def serve_ready(executor, budget: float) -> None:
    """Run the callbacks of ``executor``'s wait set that are ready now, one after the other, until
    none is or ``budget`` seconds have passed (at least one callback if any is ready).

    What :class:`HotPathExecutor` runs at each housekeeping, and the recorder between the batches
    it takes itself. An exception of a callback is raised here.
    """
    end = time.monotonic_ns() + int(budget * 1e9)
    while True:
        try:
            handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=0.0)
        except (ShutdownException, ExternalShutdownException, TimeoutException,
                ConditionReachedException):
            return
        handler()
        if handler.exception() is not None:
            raise handler.exception()
        handler.result()
        if time.monotonic_ns() >= end:
            return


def take_queued(subscription) -> list[tuple]:
    """Take every message queued on ``subscription``, oldest first, without calling its callback.

    For a subscription its node drains itself (:attr:`HotPath.polled`).

    Parameters
    ----------
    subscription : rclpy.subscription.Subscription
        One no executor delivers (a :attr:`HotPath.polled` one, or of a node on no executor),
        or one its node drains itself between deliveries (the recorder's).

    Returns
    -------
    list of tuple
        ``(message, info)`` per message: the message as the subscription takes it (bytes when
        created with ``raw=True``) and rclpy's message info (``received_timestamp``: when the
        middleware received it, system clock ns, 0 where the middleware does not say;
        ``source_timestamp``). Empty when none is queued or the subscription is destroyed.
    """
    taken = []
    try:
        with subscription.handle:
            while (message := subscription.handle.take_message(subscription.msg_type,
                                                                subscription.raw)) is not None:
                taken.append(message)
    except InvalidHandle:
        pass
    return taken


def _deliver(sub, taken: tuple, with_info: bool) -> None:
    """Call ``sub``'s callback with the message, and its ``MessageInfo`` if it takes two arguments."""
    if with_info:
        sub.callback(*taken)
    else:
        sub.callback(taken[0])


def run_node(node_class, args=None) -> None:
    """Initialise rclpy, build ``node_class()``, spin it until shutdown, then clean up.

    A :class:`~flm_core.errors.FlmError` at start-up (a bad ``-p`` value, ROS_DOMAIN_ID, a missing
    ``--params-file``) is printed as one line on stderr and exits with code 2.
    """
    run_nodes([node_class], args, getattr(node_class, 'executable', node_class.__name__))


def run_nodes(node_factories, args=None, executable: str = 'flm') -> None:
    """Build every node of ``node_factories`` in one process and spin them on one executor.

    Parameters
    ----------
    node_factories : sequence of callables
        Each returns a node of the default context (node classes, or ``functools.partial``).
    args : list of str, optional
        Command line with ROS arguments, for ``rclpy.init``. None: the process's own (a node's
        console script), and then the process ends at once after the clean-up
        (:func:`~flm_ros_common.startup.leave_process`).
    executable : str
        Name for error messages.
    """
    with stop_signals() as stop:
        try:
            init_ros(args, signal_handler_options=SignalHandlerOptions.NO)
        except FlmError as error:
            print(f'{executable}: error: {error}', file=sys.stderr)
            raise SystemExit(2) from None
        nodes = []
        executor = None
        try:
            executor = HotPathExecutor()
            for factory in node_factories:
                if stop:
                    return
                nodes.append(factory())
                executor.add_node(nodes[-1])
            context = executor.context
            # Bounded waits: a Python signal handler runs only between waits.
            while not stop and context.ok():
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RCLError:
            # The context shut down by another path while the executor built its wait set; that
            # is a normal stop ("the given context is not valid"), anything else a real error.
            if rclpy.ok():
                raise
        except FlmError as error:
            print(f'{executable}: error: {error}', file=sys.stderr)
            raise SystemExit(2) from None
        finally:
            for node in reversed(nodes):
                node.destroy_node()
            if executor is not None:
                executor.shutdown(timeout_sec=0)
            rclpy.try_shutdown()
    if args is None:
        leave_process(0)  # a console script: its context is shut down, nothing is left to do
