"""Layer 2: the HotPathExecutor every flm executable spins, in one process on a private context.

It serves the nodes' per-sample subscriptions and timers from a wait set of their own and the rest
(services, parameters, other timers) at least every housekeeping period: the loop must stay the
offline simulation bit for bit, a controller must answer only the newest state, and services and
parameter requests must still be answered while the loop runs flat out.
"""

from __future__ import annotations

import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

import numpy as np  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import SetBool  # noqa: E402

from flm_controller.ismc_node import IsmcNode  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_plant.plant_node import PlantNode  # noqa: E402
from flm_ros_common.executor import (  # noqa: E402
    HotPath,
    HotPathExecutor,
    HotSubscription,
    take_queued,
)
from flm_ros_common.interface import (  # noqa: E402
    TOPICS,
    nanoseconds_from_stamp,
    stamp_from_nanoseconds,
    state_message,
)


@pytest.fixture
def hot(ros_context):
    """The test context with its executor replaced by a HotPathExecutor."""
    ros_context.executor.shutdown(timeout_sec=0)
    ros_context.executor = HotPathExecutor(context=ros_context.context)
    return ros_context


class StampProbe(Node):
    """Every message of a JointState topic, in arrival order.

    Its subscription is on the hot path too: the general wait set is served only every
    housekeeping period, which would let a 1 kHz topic pile up.
    """

    def __init__(self, ros, topic, name):
        super().__init__(name, context=ros.context)
        self.messages = []
        self.subscription = self.create_subscription(JointState, topic, self.messages.append,
                                                     10_000)
        ros.add(self)

    def hot_path(self):
        return HotPath(subscriptions=[HotSubscription(self.subscription)])

    def stamps(self):
        return [nanoseconds_from_stamp(m.header.stamp) for m in self.messages]


def _params(**values):
    return [Parameter(name, value=value) for name, value in values.items()]


def test_housekeeping_period_must_be_positive():
    with pytest.raises(ValueError, match='housekeeping_period'):
        HotPathExecutor(housekeeping_period=0.0)


@pytest.mark.parametrize('disturbance', [False, True], ids=['nominal', 'disturbed'])
def test_lockstep_on_the_hot_path_is_the_offline_simulation(hot, disturbance):
    duration = 1.5
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        stop_time=duration, **{'disturbance.enabled': disturbance})))
    hot.add(IsmcNode(context=hot.context))
    states = StampProbe(hot, TOPICS['joint_states'], 'probe_states')
    hot.spin_until(plant._stopped, 60, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    hot.spin_for(0.2)

    offline = simulate('ismc', {'duration': duration, 'disturbance.enabled': disturbance})
    by_stamp = {nanoseconds_from_stamp(m.header.stamp): m for m in states.messages}
    stamps = np.array(sorted(k for k in by_stamp if k < round(duration * 1e9)))
    np.testing.assert_array_equal(stamps, np.arange(len(offline.time)) * 1_000_000)
    np.testing.assert_array_equal([list(by_stamp[k].position) + list(by_stamp[k].velocity)
                                   for k in stamps], offline.states)
    # Each state's effort: the voltage held over the step that ended at it.
    np.testing.assert_array_equal([by_stamp[(k + 1) * 1_000_000].effort[0] for k in range(len(stamps))],
                                  offline.voltage)
    assert plant.counters()['watchdog_trips'] == 0
    assert plant.counters()['stale_commands'] == 0


def test_controller_answers_only_the_newest_of_a_backlog(hot):
    controller = hot.add(IsmcNode(context=hot.context))
    feeder = hot.node('feeder')
    publisher = feeder.create_publisher(JointState, TOPICS['joint_states'], 10_000)
    commands = StampProbe(hot, TOPICS['voltage_command'], 'probe_commands')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    # Five states queued before the controller runs: it must answer the last one only.
    stamps = [k * 1_000_000 for k in range(5)]
    for stamp in stamps:
        publisher.publish(state_message(stamp_from_nanoseconds(stamp), [0.1, 0.0, 0.0, 0.0]))
    hot.spin_until(lambda: commands.messages, 10)
    hot.spin_for(0.3)
    assert commands.stamps() == [stamps[-1]]
    assert controller.samples == 1
    assert controller.hot_path().subscriptions[0].skipped == 4


def test_services_and_parameters_are_served_while_the_loop_runs(hot):
    plant = hot.add(PlantNode(context=hot.context))
    controller = hot.add(IsmcNode(context=hot.context))
    client_node = hot.node('client')
    pause = client_node.create_client(SetBool, 'flm/pause')
    parameters = AsyncParameterClient(client_node, 'ismc_node')
    hot.spin_until(lambda: plant.stamp_ns > 200_000_000, 60)  # the loop runs flat out

    assert pause.wait_for_service(timeout_sec=10)
    future = pause.call_async(SetBool.Request(data=True))
    hot.spin_until(future.done, 10)
    assert future.result().success and plant.paused
    paused_at = plant.stamp_ns
    hot.spin_for(0.3)
    assert plant.stamp_ns == paused_at

    assert parameters.wait_for_services(timeout_sec=10)
    future = parameters.set_parameters([Parameter('switching_gain', value=8.0)])
    hot.spin_until(future.done, 10)
    assert future.result().results[0].successful
    assert controller.controller.gains.switching_gain == 8.0

    future = pause.call_async(SetBool.Request(data=False))
    hot.spin_until(future.done, 10)
    hot.spin_until(lambda: plant.stamp_ns > paused_at + 100_000_000, 30)


def test_realtime_tick_runs_on_the_hot_path(hot):
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        mode='realtime', stop_time=0.3)))
    hot.spin_until(plant._stopped, 30, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    counters = plant.counters()
    # No controller: every stepped sample is missing its command, at 0 V.
    assert counters['missing_commands'] + counters['watchdog_samples'] == 300
    assert plant.stamp_ns == 300_000_000


class InfoProbe(Node):
    """A hot-path subscription whose callback takes ``(msg, MessageInfo)``."""

    def __init__(self, ros, topic, name):
        super().__init__(name, context=ros.context)
        self.received = []
        self.subscription = self.create_subscription(
            JointState, topic, lambda msg, info: self.received.append((msg, info)), 10)
        ros.add(self)

    def hot_path(self):
        return HotPath(subscriptions=[HotSubscription(self.subscription)])


def _feeder(hot, topic):
    publisher = hot.node('feeder').create_publisher(JointState, topic, 10)
    return publisher


def test_two_argument_callbacks_get_the_message_info(hot):
    probe = InfoProbe(hot, 'flm_test/info', 'info_probe')
    publisher = _feeder(hot, 'flm_test/info')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    publisher.publish(state_message(stamp_from_nanoseconds(7_000_000), [0.1, 0.0, 0.0, 0.0]))
    hot.spin_until(lambda: probe.received, 10)
    msg, info = probe.received[0]
    assert nanoseconds_from_stamp(msg.header.stamp) == 7_000_000
    assert info['source_timestamp'] > 0 and info['received_timestamp'] >= info['source_timestamp']


def test_spin_until_future_complete_serves_the_hot_path(hot):
    # A future completed by a hot-path callback: rclpy's own spin_until_future_complete went
    # round the general wait set only, which never holds the hot entities, and timed out.
    probe = InfoProbe(hot, 'flm_test/future', 'future_probe')
    publisher = _feeder(hot, 'flm_test/future')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    future = rclpy.task.Future()
    probe.subscription.callback = lambda msg, info: future.set_result(msg)
    publisher.publish(state_message(stamp_from_nanoseconds(3_000_000), [0.1, 0.0, 0.0, 0.0]))
    hot.executor.spin_until_future_complete(future, timeout_sec=30)
    assert future.done()
    assert nanoseconds_from_stamp(future.result().header.stamp) == 3_000_000


def test_a_removed_hot_node_leaves_nothing_behind(hot):
    first = StampProbe(hot, 'flm_test/removed', 'removed_probe')
    hot.executor.remove_node(first)
    first.destroy_node()
    assert not hot.executor._lean.entities
    # A plain node added afterwards is served by the general wait set as usual.
    plain = hot.node('plain')
    received = []
    plain.create_subscription(JointState, 'flm_test/removed', received.append, 10)
    publisher = _feeder(hot, 'flm_test/removed')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    publisher.publish(state_message(stamp_from_nanoseconds(0), [0.0] * 4))
    hot.spin_until(lambda: received, 10)


def test_nodes_added_and_removed_from_another_thread_while_it_spins(hot):
    import threading

    states = StampProbe(hot, 'flm_test/threads', 'threads_probe')
    publisher = _feeder(hot, 'flm_test/threads')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    done = threading.Event()
    errors = []

    def churn():
        try:
            for index in range(30):
                node = StampProbe.__new__(StampProbe)
                Node.__init__(node, f'churn_{index}', context=hot.context)
                node.messages = []
                node.subscription = node.create_subscription(JointState, 'flm_test/churn',
                                                             node.messages.append, 10)
                hot.executor.add_node(node)
                hot.executor.remove_node(node)
                node.destroy_node()
        except Exception as error:  # noqa: BLE001 - reported by the main thread
            errors.append(error)
        finally:
            done.set()

    worker = threading.Thread(target=churn)
    worker.start()
    sent = 0
    while not done.is_set():
        publisher.publish(state_message(stamp_from_nanoseconds(sent * 1_000_000), [0.0] * 4))
        sent += 1
        hot.executor.spin_once(timeout_sec=0.01)
    worker.join()
    hot.spin_until(lambda: len(states.messages) == sent, 30, lambda: f'{len(states.messages)}/{sent}')
    assert not errors
    assert states.stamps() == [k * 1_000_000 for k in range(sent)]


def test_the_watchdog_tick_is_on_the_hot_path(ros_context):
    # Housekeeping once a minute: only the hot path can run the plant's 10 ms watchdog tick, and
    # with no controller at all the realtime watchdog must trip.
    ros_context.executor.shutdown(timeout_sec=0)
    ros_context.executor = HotPathExecutor(context=ros_context.context, housekeeping_period=60.0)
    plant = ros_context.add(PlantNode(context=ros_context.context, parameter_overrides=_params(
        mode='realtime', stop_time=0.5, command_timeout=0.05)))
    ros_context.spin_until(plant._stopped, 60, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    counters = plant.counters()
    assert counters['watchdog_trips'] == 1
    assert counters['watchdog_samples'] > 0


def test_realtime_accounting_counts_every_sample_once(hot):
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        mode='realtime', stop_time=0.6, start_paused=True)))
    hot.add(IsmcNode(context=hot.context))
    commands = StampProbe(hot, TOPICS['voltage_command'], 'probe_rt_commands')
    pause = hot.node('pauser').create_client(SetBool, 'flm/pause')
    hot.spin_until(lambda: plant._command_sub.get_publisher_count() >= 1, 30)
    future = pause.call_async(SetBool.Request(data=False))
    hot.spin_until(future.done, 10)
    hot.spin_until(plant._stopped, 60, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    hot.spin_for(0.1)
    c = plant.counters()
    assert c['realtime_samples'] == 600
    assert (c['on_time_commands'] + c['late_commands'] + c['missing_commands']
            + c['watchdog_samples']) == c['realtime_samples']
    histogram = [v for k, v in c.items() if k.startswith(('latency_le_', 'latency_over_'))]
    # Every sample the controller answered was timed once (the last one may go unanswered).
    assert sum(histogram) == len(set(commands.stamps()))
    assert c['latency_max_ms'] > 0.0
    # A tick the plant could not make is a period of wall time it lost: the drift is the
    # overruns' periods plus less than one period of the last tick's own lateness.
    assert -(c['overruns'] + 1) * 1e-3 <= c['drift'] <= 0.0


def test_a_paused_or_stopped_realtime_plant_does_not_tick(hot):
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        mode='realtime', stop_time=0.2, start_paused=True, command_timeout=5.0)))
    hot.spin_for(0.3)
    # Paused: the 1 kHz tick is off, not waking to do nothing.
    assert plant._step_timer.is_canceled() and plant.counters()['realtime_samples'] == 0
    pause = hot.node('pauser').create_client(SetBool, 'flm/pause')
    future = pause.call_async(SetBool.Request(data=False))
    hot.spin_until(future.done, 10)
    hot.spin_until(plant._stopped, 30, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    hot.spin_for(0.1)
    # Stopped at stop_time: off again, every sample made once.
    assert plant._step_timer.is_canceled() and plant.counters()['realtime_samples'] == 200
    # A later stop_time (a live parameter) lets the clock run on to it.
    assert plant.set_parameters([Parameter('stop_time', value=0.3)])[0].successful
    hot.spin_until(lambda: plant._stopped() and plant.counters()['realtime_samples'] == 300, 30,
                   lambda: f"{plant.counters()['realtime_samples']} samples")
    hot.spin_for(0.1)
    assert plant._step_timer.is_canceled() and plant.counters()['realtime_samples'] == 300


class PolledProbe(Node):
    """A subscription on the hot path's ``polled`` list: the node takes its messages itself."""

    def __init__(self, ros, topic, name):
        super().__init__(name, context=ros.context)
        self.delivered = []
        self.subscription = self.create_subscription(JointState, topic, self.delivered.append, 10)
        ros.add(self)

    def hot_path(self):
        return HotPath(polled=[self.subscription])


def test_a_polled_subscription_is_never_delivered_and_take_queued_takes_it_in_order(hot):
    probe = PolledProbe(hot, 'flm_test/polled', 'polled_probe')
    publisher = _feeder(hot, 'flm_test/polled')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    for k in range(3):
        publisher.publish(state_message(stamp_from_nanoseconds(k * 1_000_000), [0.1, 0.0, 0.0, 0.0]))
    # Several housekeeping periods: neither wait set delivers it.
    hot.spin_for(0.2)
    assert probe.delivered == []
    taken = take_queued(probe.subscription)
    assert [nanoseconds_from_stamp(msg.header.stamp) for msg, _ in taken] == [0, 1_000_000, 2_000_000]
    assert all(info['received_timestamp'] >= info['source_timestamp'] > 0 for _, info in taken)
    assert take_queued(probe.subscription) == []


def test_realtime_plant_takes_its_commands_at_the_tick_timed_by_their_reception(hot):
    # The plant's command subscription is not on its wait set: a command waiting in the queue
    # while the plant cannot run is taken at the next tick, on time, and its latency is the
    # middleware's reception time, not the 0.3 s the plant was deaf.
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        mode='realtime', command_timeout=5.0)))
    assert plant.hot_path().subscriptions == []
    publisher = hot.node('commander').create_publisher(JointState, TOPICS['voltage_command'], 10)
    # Ticking (sample 0 went out at construction, long before the commander matched).
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1
                   and plant._command_sub.get_publisher_count() >= 1 and plant.stamp_ns > 0, 30)
    stamp_ns = plant.stamp_ns  # published in the spin that just returned
    command = JointState()
    command.header.stamp = stamp_from_nanoseconds(stamp_ns)
    command.effort = [1.5]
    publisher.publish(command)
    time.sleep(0.3)  # the plant deaf: nothing spins
    hot.spin_until(lambda: plant.stamp_ns > stamp_ns, 10)
    c = plant.counters()
    assert c['on_time_commands'] == 1 and c['stale_commands'] == 0
    assert plant.plant.applied_voltage == 1.5
    histogram = [v for k, v in c.items() if k.startswith(('latency_le_', 'latency_over_'))]
    assert sum(histogram) == 1
    assert 0.0 < c['latency_max_ms'] < 150.0


def _spin_fed(hot, publisher, seconds):
    """Spin ``hot`` for ``seconds`` while a thread publishes a state on ``publisher`` every 2 ms."""
    stop = threading.Event()

    def feed():
        while not stop.is_set():
            publisher.publish(state_message(stamp_from_nanoseconds(0), [0.1, 0.0, 0.0, 0.0]))
            time.sleep(0.002)

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        hot.spin_for(seconds)
    finally:
        stop.set()
        feeder.join()


class PacedProbe(Node):
    """A hot subscription that paces the housekeeping, a timer of the general wait set and a
    slack callback, each logging its turn (``events``) and when (``times``, monotonic s)."""

    def __init__(self, ros, topic, name, slack_wanted=None):
        super().__init__(name, context=ros.context)
        self.slack_wanted = slack_wanted
        self.events = []
        self.times = []
        self.subscription = HotSubscription(self.create_subscription(
            JointState, topic, lambda msg: self.note('hot'), 100))
        self.create_timer(0.001, lambda: self.note('general'))
        ros.add(self)

    def note(self, event):
        self.events.append(event)
        self.times.append(time.monotonic())

    def hot_path(self):
        return HotPath(subscriptions=[self.subscription], housekeeping_after=self.subscription,
                       housekeeping_delay=0.0, slack=lambda: self.note('slack'),
                       slack_wanted=self.slack_wanted)


def test_a_paced_housekeeping_runs_right_after_its_entity_and_alone_once_it_stops(hot):
    executor = hot.executor = HotPathExecutor(context=hot.context, housekeeping_period=0.01)
    probe = PacedProbe(hot, 'flm_test/paced', 'paced_probe')
    spin_once = executor.spin_once

    def logged_spin_once(timeout_sec=None):
        probe.note('spin')
        spin_once(timeout_sec)

    executor.spin_once = logged_spin_once
    publisher = _feeder(hot, 'flm_test/paced')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)
    _spin_fed(hot, publisher, 0.5)
    events, times = list(probe.events), list(probe.times)
    # one entry per turn of the general wait set (its 1 ms timer may fire twice in one turn)
    turns = [i for i, e in enumerate(events) if e == 'general' and events[i - 1] != 'general']
    del probe.events[:], probe.times[:]
    hot.spin_for(0.3)
    idle = [e for e in probe.events if e in ('general', 'slack')]
    # While messages come, the general wait set (the housekeeping, due every 10 ms, serving the
    # 1 ms timer) is served in the spin that served a message, after the message's slack; every
    # slack follows a served message. Only when no message was served for a whole period (the
    # feeder thread got no CPU for 10 ms) does the housekeeping keep its own period.
    assert events.count('hot') > 50 and len(turns) >= 10

    def paced(i):
        """Whether turn ``i`` came in the spin that served messages, after their slack."""
        spin = max(j for j in range(i) if events[j] == 'spin')
        served = events[spin + 1:i]
        return len(served) >= 2 and served[-1] == 'slack' and set(served[:-1]) == {'hot'}

    for i in turns[1:]:
        if not paced(i):
            served = [t for t, e in zip(times[:i], events[:i]) if e == 'hot']
            # 9 ms, not 10: the times are taken in the callbacks, microseconds after the executor's
            assert served and times[i] - served[-1] > 0.009, (events[i - 6:i + 1], times[i] - served[-1])
    assert sum(map(paced, turns)) >= len(turns) // 2, [events[i - 3:i] for i in turns]
    assert all(events[i - 1] == 'hot' for i, event in enumerate(events) if event == 'slack')
    # Once they stop it keeps its own period (0.3 s: about 30 turns, 15 at least), no slack.
    assert idle.count('general') >= 15 and idle.count('slack') <= 1


def test_a_slack_with_nothing_pending_costs_no_wake_up(hot):
    # HotPath.slack_wanted, asked after the serving's callbacks: False, and the spin waits for the
    # next message (or the housekeeping) instead of waking for a slack with nothing to send.
    hot.executor = HotPathExecutor(context=hot.context, housekeeping_period=0.01)
    wanted = [False]
    probe = PacedProbe(hot, 'flm_test/unwanted', 'unwanted_probe', slack_wanted=lambda: wanted[0])
    publisher = _feeder(hot, 'flm_test/unwanted')
    hot.spin_until(lambda: publisher.get_subscription_count() >= 1, 30)

    def fed(seconds):
        del probe.events[:], probe.times[:]
        _spin_fed(hot, publisher, seconds)
        return list(probe.events)

    unwanted = fed(0.4)
    assert unwanted.count('hot') > 50 and unwanted.count('slack') == 0
    # the housekeeping is still paced by the messages and still runs (its 1 ms timer)
    assert unwanted.count('general') >= 10
    wanted[0] = True
    events = fed(0.4)
    assert events.count('hot') > 50
    # each served message now has its slack, bar the ones a next message came before
    assert events.count('slack') >= events.count('hot') // 2, events[:40]


class SendProbe(Node):
    """The source timestamps of a plant's states and ``/clock``, on the hot path (a 1 kHz topic
    served only with the housekeeping would lose messages)."""

    def __init__(self, ros):
        super().__init__('send_probe', context=ros.context)
        self.sent = []
        self.subscriptions_ = [self.create_subscription(
            msg_type, topic, lambda msg, info, kind=msg_type: self.sent.append(
                (info['source_timestamp'], kind.__name__,
                 nanoseconds_from_stamp(msg.header.stamp if kind is JointState else msg.clock))),
            1000) for msg_type, topic in ((JointState, TOPICS['joint_states']), (Clock, '/clock'))]
        ros.add(self)

    def hot_path(self):
        return HotPath(subscriptions=[HotSubscription(s) for s in self.subscriptions_])


def test_a_realtime_plant_sends_its_clock_after_the_state_and_before_the_next(hot):
    # Realtime, a due /clock goes out in the tick's slack (HotPath.slack), after the sample's
    # state, so that the controller need not wait for it on a shared core; each once, in order.
    plant = hot.add(PlantNode(context=hot.context, parameter_overrides=_params(
        mode='realtime', stop_time=0.1, start_paused=True)))
    probe = SendProbe(hot)
    pause = probe.create_client(SetBool, 'flm/pause')
    hot.spin_until(lambda: plant._clock_pub.get_subscription_count() >= 1
                   and plant._state_pub.get_subscription_count() >= 1
                   and pause.service_is_ready(), 30)
    future = pause.call_async(SetBool.Request(data=False))
    hot.spin_until(lambda: future.done() and plant._stopped(), 30)
    hot.spin_for(0.2)
    clocks = [stamp for _, kind, stamp in probe.sent if kind == 'Clock']
    assert clocks == [k * 1_000_000 for k in range(0, 101, 10)]
    order = [(kind, stamp) for _, kind, stamp in sorted(probe.sent)]
    assert [stamp for kind, stamp in order if kind == 'JointState'][-101:] == [
        k * 1_000_000 for k in range(101)]
    for stamp in clocks[:-1]:
        at = order.index(('Clock', stamp))
        # after its sample's state, before the next sample's
        assert order[at - 1] == ('JointState', stamp), order[at - 3:at + 2]
    assert order[-1] == ('Clock', 100_000_000)  # the stop's goes with its state at once


class OverrunProbe(Node):
    """A hot timer due again before the slot it paces the housekeeping to (a pace that never
    leaves room), and a timer of the general wait set."""

    def __init__(self, ros):
        super().__init__('overrun_probe', context=ros.context)
        self.general = 0
        self.ticks = 0
        self.tick = self.create_timer(0.0004, self._busy_tick)
        self.create_timer(0.001, self._on_general)
        ros.add(self)

    def _busy_tick(self):
        self.ticks += 1
        end = time.monotonic() + 0.0001
        while time.monotonic() < end:
            pass

    def _on_general(self):
        self.general += 1

    def hot_path(self):
        return HotPath(timers=[self.tick], housekeeping_after=self.tick, housekeeping_delay=0.0005)


def test_a_paced_housekeeping_is_at_most_one_period_late_when_its_pace_never_leaves_room(hot):
    hot.executor = HotPathExecutor(context=hot.context, housekeeping_period=0.01)
    probe = OverrunProbe(hot)
    hot.spin_for(0.5)
    # The tick (0.4 ms) is due again before its slot (0.5 ms after it): the housekeeping (due
    # every 10 ms) waits for a slot one period at most: about 25 turns in 0.5 s.
    assert probe.ticks > 100
    assert probe.general >= 12, probe.general  # none without the cap
