"""Layer 1-2: the live copies (flm_ros_common.live) pick the same samples on every topic."""

from __future__ import annotations

import pytest

pytest.importorskip('rclpy')

from sensor_msgs.msg import JointState  # noqa: E402

from flm_ros_common.live import LiveCopy, live_topic  # noqa: E402


def test_live_topic_names():
    assert live_topic('flm/joint_states') == 'flm/live/joint_states'
    assert live_topic('/rig2/flm/observer/joint_states') == '/rig2/flm/live/observer/joint_states'
    with pytest.raises(ValueError, match='not an flm topic'):
        live_topic('/diagnostics')


def _copy(ros, rate, name='live'):
    return LiveCopy(ros.node(f'{name}_{rate:g}'.replace('.', '_')), JointState, 'flm/joint_states', rate)


def test_the_first_sample_of_each_interval_is_copied(ros_context):
    copy = _copy(ros_context, 50.0)
    picked = [k for k in range(1001) if copy.due(k * 1_000_000)]
    assert picked == list(range(0, 1001, 20))
    # The same stamp again (a re-sent sample) gets the same answer.
    assert copy.due(1_000_000_000) and copy.due(1_000_000_000)
    assert not copy.due(1_001_000_000) and not copy.due(1_001_000_000)
    # A stamp earlier than the last (the plant was reset) starts over at once.
    assert copy.due(0) and not copy.due(1_000_000)


def test_any_sample_grid_gives_one_copy_per_interval(ros_context):
    # 300 Hz: stamps are multiples of 3333333 ns, never of 20 ms; still one per 20 ms.
    copy = _copy(ros_context, 50.0)
    picked = [k for k in range(301) if copy.due(k * 3_333_333)]
    assert len(picked) == 50 and picked[:3] == [0, 7, 13]
    # A plant slower than live_rate: every sample.
    every = _copy(ros_context, 1000.0)
    assert all(every.due(k * 5_000_000) for k in range(100))


def test_two_copies_offered_the_same_stamps_pick_the_same_samples(ros_context):
    # As the plant's state (stamp k) and the controller's answer (stamp k) do, and the applied
    # voltage, stamped with the sample it was applied from (offered one sample later).
    state, answer, applied = (_copy(ros_context, 50.0, name) for name in ('state', 'answer', 'applied'))
    for k in range(2000):
        stamp = k * 1_000_000
        assert state.due(stamp) == answer.due(stamp)
        if k:
            previous = (k - 1) * 1_000_000
            assert applied.due(previous) == (previous % 20_000_000 == 0)


def test_live_rate_must_be_positive(ros_context):
    with pytest.raises(ValueError, match='live_rate must be > 0'):
        _copy(ros_context, 0.0)
