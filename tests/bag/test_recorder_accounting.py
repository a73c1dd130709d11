"""Layer 1: the recorder's accounting alone (flm_tools.recorder.accounting), no node, no graph.

What ``flm run`` reads from the recorder's status (distinct samples, the last stamp per per-sample
topic) must come from each per-sample topic's own stamps, never from ``/clock``: a plant may send
``/clock`` once per several samples, and a bag of such a run is as complete as one with a clock
per sample.
"""

from __future__ import annotations

import pytest

pytest.importorskip('rclpy')

import bagkit  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from flm_ros_common.interface import TOPICS, stamp_from_nanoseconds  # noqa: E402
from flm_tools.recorder.accounting import RecorderLedger, TopicEntry  # noqa: E402
from flm_tools.recorder.topics import CLOCK_TYPE, CONTRACT, RecordedTopics  # noqa: E402

_JOINT_STATE = 'sensor_msgs/msg/JointState'


def _receive(ledger: RecorderLedger, entry: TopicEntry, data: bytes) -> bool:
    """One message through the accounting as the writer passes it; True if it is written."""
    stamps = entry.receive(data, ledger.stats)
    if stamps is None:
        return False
    stamp, previous = stamps
    entry.written(data, stamp, previous, ledger.stats)
    if entry.per_sample and stamp is not None and entry.gaps:
        entry.count_gaps(previous, stamp, ledger.stats)
    return True


@pytest.mark.parametrize('decimation', [1, 10, 250], ids=['clock-every-sample', 'every-10th', 'every-250th'])
def test_samples_and_gaps_come_from_the_states_whatever_the_clock_rate(decimation):
    ledger = RecorderLedger()
    states = TopicEntry('/flm/joint_states', _JOINT_STATE, object, gaps=True)
    clock = TopicEntry('/clock', CLOCK_TYPE, object, gaps=False)
    ledger.subscribed += [states, clock]
    messages = bagkit.joint_states(1000)
    for k, msg in enumerate(messages):
        data = serialize_message(msg)
        assert _receive(ledger, states, data)
        if k % decimation == 0:
            tick = serialize_message(Clock(clock=msg.header.stamp))
            assert _receive(ledger, clock, tick)
        if k == 500:
            # the lockstep plant's re-send of the sample it waits on
            assert not _receive(ledger, states, data)
    # a stop re-sends the last clock: a copy, not written
    assert not _receive(ledger, clock, serialize_message(Clock(clock=stamp_from_nanoseconds(
        (999 // decimation) * decimation * bagkit.PERIOD_NS))))
    status = ledger.status('recording', 'x.mcap', [], {})
    assert status.topic_samples == {'/flm/joint_states': 1000}
    assert status.topic_stamps == {'/flm/joint_states': 999 * bagkit.PERIOD_NS}
    clocks = -(-1000 // decimation)
    assert status.topic_messages == {'/flm/joint_states': 1000, '/clock': clocks}
    assert (ledger.stats.stamp_gaps, ledger.stats.duplicate_stamps, ledger.stats.resent) == (0, 0, 2)
    assert ledger.stats.messages == 1000 + clocks
    values = {kv.key: kv.value for kv in ledger.diagnostic_status('/recorder: bag', 'x.mcap', 0).values}
    assert 'samples /clock' not in values and values['samples /flm/joint_states'] == '1000'
    assert values['resent /clock'] == values['resent /flm/joint_states'] == '1'


def test_a_missing_stretch_of_states_is_counted_as_gaps():
    ledger = RecorderLedger()
    states = TopicEntry('/flm/joint_states', _JOINT_STATE, object, gaps=True)
    ledger.subscribed.append(states)
    for msg in bagkit.joint_states(100, skip=set(range(40, 47))):
        _receive(ledger, states, serialize_message(msg))
    assert (ledger.stats.stamp_gaps, states.samples) == (7, 93)


def test_the_contract_topics_and_their_qos_come_from_the_interface():
    # every contract topic the recorder reads, each a JointState but the latched configuration;
    # only the display-rate one is best effort; not the recorder's own status
    assert set(CONTRACT) == set(TOPICS.values()) - {TOPICS['recorder_status'], TOPICS['sample_tap']}
    assert {n for n, t in CONTRACT.items() if t.type != _JOINT_STATE} == {TOPICS['node_parameters']}
    assert {n for n, t in CONTRACT.items() if t.transient_local} == {TOPICS['node_parameters']}
    assert {n for n, t in CONTRACT.items() if not t.reliable} == {TOPICS['link_shape']}
    topics = RecordedTopics('/rig2', selected=['/rig2/flm/joint_states'])
    subscribed = {topic: qos for topic, _, qos in topics.contract(123)}
    # a selection keeps the configuration, which is always recorded
    assert set(subscribed) == {'/rig2/flm/joint_states', '/rig2/flm/node_parameters'}
    assert {qos.depth for qos in subscribed.values()} == {123}
    assert topics.wanted('/clock') and not topics.wanted('/rig2/flm/recorder/status')
    # with the plant's tap its three topics are written from the batches, not subscribed, and
    # the tap is never recorded as itself (flm_ros_common.sample_tap)
    tapped = RecordedTopics('/rig2', tap=True)
    assert tapped.tapped == {'/rig2/flm/joint_states': 0, '/rig2/flm/measured_joint_states': 1,
                             '/rig2/flm/voltage_command': 2}
    subscribed = {topic for topic, _, _ in tapped.contract(10)}
    assert not subscribed & set(tapped.tapped) and '/rig2/flm/reference' in subscribed
    assert not tapped.wanted('/rig2/flm/_sample_tap') and not topics.wanted('/rig2/flm/_sample_tap')
    assert RecordedTopics('/', tap=False).tapped == {}
    # a selection without the measured topic taps the other two only
    assert set(RecordedTopics('/', selected=['/flm/joint_states'], tap=True).tapped) == {'/flm/joint_states'}
