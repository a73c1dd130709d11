"""Replay: the recorded sequence and timing come back onto the graph, /clock included."""

from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

import bagkit  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_core.errors import BagError  # noqa: E402
from flm_ros_common.interface import stamp_from_nanoseconds  # noqa: E402
from flm_tools.bag import BagWriter  # noqa: E402
from flm_tools.replay import Replay, ReplayConfigError, plan_replay, schedule  # noqa: E402

STEP_NS = 20_000_000  # 20 ms between samples in the bag
COUNT = 40


def write_bag(path, count=COUNT, step_ns=STEP_NS):
    """``count`` samples: /flm/joint_states k, /clock k ms later; plus /rosout-like noise."""
    with BagWriter(path) as writer:
        for k, msg in enumerate(bagkit.joint_states(count)):
            log_time = bagkit.WALL0 + k * step_ns
            writer.write_message('/clock', Clock(clock=stamp_from_nanoseconds(k * 1_000_000)),
                                 log_time)
            writer.write_message('/flm/joint_states', msg, log_time + 1_000_000)
        writer.write_message('/parameter_events', bagkit.snapshot('/x', {'a': 1.0}), bagkit.WALL0)
    return path


def test_plan_selects_topics_and_offsets(tmp_path):
    path = write_bag(tmp_path / 'plan.mcap')
    plan = plan_replay(path)
    assert set(plan.topics) == {'/clock', '/flm/joint_states'}  # /parameter_events left out
    assert plan.offsets[:4] == [0, 1_000_000, STEP_NS, STEP_NS + 1_000_000]
    assert [m.log_time for m in plan.messages] == sorted(m.log_time for m in plan.messages)
    assert plan.duration == pytest.approx(((COUNT - 1) * STEP_NS + 1_000_000) * 1e-9)
    only = plan_replay(path, topics=['flm/joint_states'])
    assert set(only.topics) == {'/flm/joint_states', '/clock'}  # /clock comes along
    assert set(plan_replay(path, topics=['/flm/joint_states'], clock=False).topics) == {
        '/flm/joint_states'}
    assert set(plan_replay(path, topics=['/parameter_events']).topics) == {'/parameter_events',
                                                                          '/clock'}
    later = plan_replay(path, start=0.5)
    assert later.messages[0].log_time == bagkit.WALL0 + 25 * STEP_NS
    assert later.offsets[0] == 0


def test_plan_refuses_what_it_cannot_replay(tmp_path):
    path = write_bag(tmp_path / 'plan.mcap')
    with pytest.raises(BagError, match='no topic /nope'):
        plan_replay(path, topics=['/nope'])
    with pytest.raises(BagError, match='past the end'):
        plan_replay(path, start=100.0)
    with pytest.raises(ReplayConfigError, match='start'):
        plan_replay(path, start=-1.0)


def test_schedule_scales_with_rate():
    assert schedule([0, 10_000_000, 30_000_000], 1.0) == [0.0, 0.01, 0.03]
    assert schedule([0, 10_000_000, 30_000_000], 2.0) == [0.0, 0.005, 0.015]
    with pytest.raises(ReplayConfigError, match='rate'):
        schedule([0], 0.0)


class Listener:
    """Records (number, source timestamp) of every JointState on /flm/joint_states, and /clock."""

    def __init__(self, ros, name='listener'):
        self.states, self.clock = [], []
        node = ros.node(name)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(JointState, '/flm/joint_states', self._on_state, qos)
        node.create_subscription(Clock, '/clock', self._on_clock, qos)
        self.node = node

    def _on_state(self, msg, info):
        self.states.append((msg.position[0], info['source_timestamp']))

    def _on_clock(self, msg):
        self.clock.append(msg.clock.sec * 10 ** 9 + msg.clock.nanosec)


def test_replay_reproduces_sequence_and_timing(ros_context, tmp_path):
    ros = ros_context
    path = write_bag(tmp_path / 'replay.mcap')
    listener = Listener(ros)
    sim_node = ros.node('sim_time_node', parameter_overrides=[
        rclpy.parameter.Parameter('use_sim_time', value=True)])
    plan = plan_replay(path)
    # Matched before the first message goes out.
    replay = ros.add(Replay(plan=plan, rate=2.0, autostart=False, context=ros.context))
    ros.spin_until(replay.matched, 20)
    started = time.time_ns()
    replay.start()
    ros.spin_until(lambda: replay.done and len(listener.states) == COUNT, 30,
                   lambda: f'{len(listener.states)} of {COUNT} received')
    ros.spin_for(0.2)
    assert [k for k, _ in listener.states] == [float(k) for k in range(COUNT)]
    assert listener.clock == [k * 1_000_000 for k in range(COUNT)]
    assert sim_node.get_clock().now().nanoseconds == (COUNT - 1) * 1_000_000
    # Never early: each message leaves at least its recorded offset (halved by rate 2) after the
    # playback started (1 ms of slack between the monotonic and the system clock).
    due = [offset / 2 for offset, m in zip(plan.offsets, plan.messages)
           if m.topic == '/flm/joint_states']
    for k, (_, sent) in enumerate(listener.states):
        assert sent - started >= due[k] - 1_000_000, k
    assert replay.published == 2 * COUNT and replay.loops == 1


def test_loop_starts_over(ros_context, tmp_path):
    ros = ros_context
    path = write_bag(tmp_path / 'loop.mcap', count=10, step_ns=1_000_000)
    listener = Listener(ros)
    replay = ros.add(Replay(plan=plan_replay(path, topics=['/flm/joint_states'], clock=False),
                            loop=True, context=ros.context))
    ros.spin_until(replay.matched, 20)
    ros.spin_until(lambda: len(listener.states) >= 35, 30)
    numbers = [k for k, _ in listener.states]
    assert replay.loops >= 2 and not replay.done
    # The listener may have matched during the first pass; from the next start on, 0..9 repeat.
    start = numbers.index(0.0, 1)
    assert numbers[start:start + 20] == [float(k) for k in range(10)] * 2


def test_replay_executable_feeds_a_subscriber(processes, ros_context, tmp_path):
    ros = ros_context
    path = write_bag(tmp_path / 'proc.mcap', count=200, step_ns=5_000_000)
    listener = Listener(ros)
    # The listener exists first and the replay waits 3 s for it to match; should discovery take
    # longer still, the head is lost, so the test asks for an in-order tail that ends the run.
    replay = processes.start('replay', '--ros-args', '-p', f'bag:={path}', '-p', 'rate:=1.0',
                             '-p', 'delay:=3.0')
    ros.spin_until(lambda: replay.returncode is not None, 60)
    assert replay.returncode == 0, replay.describe()
    ros.spin_for(0.3)
    numbers = [k for k, _ in listener.states]
    assert numbers and numbers == [float(k) for k in range(int(numbers[0]), 200)]
    assert 'replay finished: 400 messages published' in replay.stderr()


def test_flm_replay_command(processes, ros_context, tmp_path):
    ros = ros_context
    path = write_bag(tmp_path / 'cli.mcap', count=100, step_ns=5_000_000)
    listener = Listener(ros)
    flm = processes.start('flm', 'replay', str(path), '--rate', '2', '--topics', 'flm/joint_states',
                          '--delay', '3.0')
    ros.spin_until(lambda: flm.returncode is not None, 60)
    assert flm.returncode == 0, flm.describe()
    ros.spin_for(0.3)
    numbers = [k for k, _ in listener.states]
    assert numbers and numbers == [float(k) for k in range(int(numbers[0]), 100)]
    assert 'flm replay: 200 messages on /clock, /flm/joint_states' in flm.stderr()


def test_a_replay_publishes_the_live_copies_a_viewer_reads(ros_context, tmp_path):
    # live_view reads flm/live/* (flm_ros_common.live), never the per-sample topics: a replay
    # publishes those copies as the rig's nodes do, or a viewer of a replay would show nothing.
    ros = ros_context
    path = write_bag(tmp_path / 'live.mcap', count=200, step_ns=5_000_000)
    Listener(ros)  # the per-sample topics' subscriber the replay waits for
    live = []
    viewer = ros.node('viewer')
    viewer.create_subscription(JointState, '/flm/live/joint_states', live.append,
                               QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    replay = ros.add(Replay(plan=plan_replay(path), rate=1.0, autostart=False, context=ros.context))
    copy = replay._live_copies['/flm/joint_states']
    ros.spin_until(lambda: replay.matched() and copy.publisher.get_subscription_count() > 0, 20)
    replay.start()
    ros.spin_until(lambda: replay.done, 30)
    ros.spin_for(0.3)
    # The first sample of each 50 ms of stamps (live_rate 20), with the bag's values.
    every = round(50_000_000 / bagkit.PERIOD_NS)
    assert [m.position[0] for m in live] == [float(k) for k in range(0, 200, every)]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in live] == [
        k * bagkit.PERIOD_NS for k in range(0, 200, every)]
    assert '/clock' not in replay._live_copies


def test_a_replay_publishes_the_recomputed_reference_and_internals(ros_context, tmp_path):
    """A bag of a controller without publish_internals: the replay sends flm/reference and
    flm/controller_state recomputed, right after each command and with its stamp, equal to what
    the controller published into a bag of the earlier contract.
    """
    from flm_core.simulation import simulate
    from flm_ros_common.interface import CONTROLLER_STATE_NAMES, REFERENCE_NAMES
    from flm_tools.analysis import analyze_bag

    ros = ros_context
    result = simulate('ismc', {'duration': 0.05, 'disturbance.enabled': True})
    old_path = bagkit.write_run_bag(tmp_path / 'old.mcap', result)
    old = analyze_bag(old_path)
    path = bagkit.write_run_bag(tmp_path / 'new.mcap', result, contract='new')
    plan = plan_replay(path, topics=['flm/voltage_command'], clock=False)
    assert set(plan.topics) == {'/flm/voltage_command', '/flm/reference', '/flm/controller_state'}
    assert [m.topic for m in plan.messages[:6]] == [
        '/flm/voltage_command', '/flm/reference', '/flm/controller_state'] * 2
    assert plan.warning is None
    # A bag that has them replays its own, nothing added.
    assert set(plan_replay(old_path, topics=['flm/voltage_command'], clock=False).topics) == {
        '/flm/voltage_command'}
    # Asked for by name, alone.
    alone = plan_replay(path, topics=['flm/reference'], clock=False)
    assert set(alone.topics) == {'/flm/reference'}
    assert len(alone.messages) == len(result.time) and alone.offsets[0] == 0
    # Where the law cannot be replayed (a renamed node) the internals are not sent, and the plan
    # says why; the reference (the parameters' and the time's) is.
    renamed = plan_replay(bagkit.write_run_bag(tmp_path / 'renamed.mcap', result, contract='new',
                                               controller_node='/my_controller'), clock=False)
    assert '/flm/controller_state' not in {m.topic for m in renamed.messages} | set(renamed.topics)
    assert sum(m.topic == '/flm/reference' for m in renamed.messages) == len(result.time)
    assert "my_controller internals not recomputed" in renamed.warning
    received = {'/flm/reference': [], '/flm/controller_state': [], '/flm/voltage_command': []}
    listener = ros.node('internals_listener')
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    for topic, messages in received.items():
        listener.create_subscription(JointState, topic, messages.append, qos)
    replay = ros.add(Replay(plan=plan, autostart=False, context=ros.context))
    ros.spin_until(replay.matched, 20)
    replay.start()
    n = len(result.time)
    ros.spin_until(lambda: replay.done and all(len(m) == n for m in received.values()), 30,
                   lambda: {t: len(m) for t, m in received.items()})
    for topic, names, expected in (('/flm/reference', REFERENCE_NAMES, old.reference),
                                   ('/flm/controller_state', CONTROLLER_STATE_NAMES,
                                    old.internals)):
        messages = received[topic]
        assert [m.header.stamp.nanosec for m in messages] == [k * bagkit.PERIOD_NS
                                                              for k in range(n)]
        assert all(list(m.name) == names for m in messages)
        np.testing.assert_array_equal([list(m.position) for m in messages], expected)
    assert replay.published == 3 * n


def test_a_replay_of_a_bag_with_a_plant_reset_recomputes_every_run(tmp_path):
    """Each run of a bag with a reset gets its recomputed reference and internals, each run's
    from its own parameters (the first with the disturbance on), right after its own commands,
    equal to what the controller published into a bag of the earlier contract.
    """
    from rclpy.serialization import deserialize_message

    from flm_core.simulation import simulate
    from flm_tools.analysis import analyze_bag

    first = simulate('ismc', {'duration': 0.05, 'disturbance.enabled': True})
    second = simulate('ismc', {'duration': 0.03})
    paths = {}
    for contract in ('old', 'new'):
        bag = bagkit.RunBag(tmp_path / f'{contract}.mcap')
        bag.run(first, contract=contract)
        bag.run(second, contract=contract)
        bag.close()
        paths[contract] = tmp_path / f'{contract}.mcap'
    runs = [analyze_bag(paths['old'], run=k) for k in (0, 1)]
    plan = plan_replay(paths['new'], topics=['flm/voltage_command'], clock=False)
    assert plan.warning is None
    for topic, column in (('/flm/reference', 'reference'), ('/flm/controller_state', 'internals')):
        sent = [deserialize_message(m.data, JointState) for m in plan.messages if m.topic == topic]
        assert len(sent) == len(first.time) + len(second.time), topic
        expected = np.vstack([getattr(run, column) for run in runs])
        np.testing.assert_array_equal([list(m.position) for m in sent], expected, err_msg=topic)
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in sent]
        assert stamps == [k * bagkit.PERIOD_NS for k in range(len(first.time))] + \
            [k * bagkit.PERIOD_NS for k in range(len(second.time))]
    # Each right after the command of its stamp, in its own run.
    topics = [m.topic for m in plan.messages]
    assert topics == ['/flm/voltage_command', '/flm/reference', '/flm/controller_state'] * (
        len(first.time) + len(second.time))


def test_a_run_that_cannot_be_analysed_costs_only_its_own_recomputed_internals(tmp_path):
    """A first run without commands (a controller started after the reset): its analysis is
    refused, said in the plan's warning; the second run still gets its recomputed reference."""
    from flm_core.simulation import simulate

    first = simulate('ismc', {'duration': 0.02})
    second = simulate('ismc', {'duration': 0.03})
    bag = bagkit.RunBag(tmp_path / 'half.mcap')
    for topic, message in bagkit.run_messages(first, contract='new'):
        if topic != '/flm/voltage_command':
            bag.write(topic, message)
    bag.run(second, contract='new')
    bag.close()
    plan = plan_replay(tmp_path / 'half.mcap', topics=['flm/voltage_command'], clock=False)
    assert sum(m.topic == '/flm/reference' for m in plan.messages) == len(second.time)
    assert plan.warning.startswith('run 0: no recomputed reference or internals: '), plan.warning
    assert 'make 1 runs where its states make 2' in plan.warning, plan.warning
