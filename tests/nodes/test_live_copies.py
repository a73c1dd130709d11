"""Layer 1-2: the live copies (flm_ros_common.live) pick the same samples on every topic."""

from __future__ import annotations

import pytest

pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_controller.ismc_node import IsmcNode  # noqa: E402
from flm_plant.plant_node import PlantNode  # noqa: E402
from flm_ros_common.interface import TOPICS, nanoseconds_from_stamp  # noqa: E402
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


class _Probe:
    """Every message of one JointState topic, by stamp, read as a viewer reads (best effort)."""

    def __init__(self, ros, topic, qos):
        self.by_stamp = {}
        ros.node(f"probe_{topic.replace('/', '_')}").create_subscription(JointState, topic, self._take, qos)

    def _take(self, msg):
        self.by_stamp.setdefault(nanoseconds_from_stamp(msg.header.stamp), msg)


def _beam_run(ros, link_model, duration=1.0):
    overrides = {'stop_time': duration, 'link_model': link_model, 'link_modes': 5, 'live_rate': 20.0}
    plant = ros.add(PlantNode(context=ros.context, parameter_overrides=[
        Parameter(name, value=value) for name, value in overrides.items()]))
    ros.add(IsmcNode(context=ros.context))
    viewer_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    shape = _Probe(ros, TOPICS['link_shape'], viewer_qos)
    states = _Probe(ros, TOPICS['joint_states'], 1000)
    ros.spin_until(plant._stopped, 60, lambda: f'plant at t = {plant.stamp_ns * 1e-9:.3f} s')
    ros.spin_for(0.2)
    return plant, shape, states


def test_a_beam_plant_publishes_its_modal_coordinates_at_the_live_rate_only(ros_context):
    plant, shape, states = _beam_run(ros_context, 'beam')
    assert len(states.by_stamp) == 1001                       # the per-sample topic: every sample
    grid = set(range(0, 1_000_000_001, 50_000_000))          # live_rate 20: the first of each 50 ms
    stamps = set(shape.by_stamp)
    # best effort: a viewer may lose one, but never gets one off the grid or one per sample
    assert stamps <= grid and len(stamps) >= 15, sorted(stamps)
    for stamp, msg in shape.by_stamp.items():
        assert list(msg.name) == ['q_1', 'q_2', 'q_3', 'q_4', 'q_5']
        assert len(msg.position) == len(msg.velocity) == 5
        state = states.by_stamp[stamp]
        # phi_i(L) = L: the tip deflection alpha is the modal coordinates' sum, as the plant reports
        assert sum(msg.position) == pytest.approx(state.position[1], rel=1e-12, abs=1e-15)
        assert sum(msg.velocity) == pytest.approx(state.velocity[1], rel=1e-12, abs=1e-15)
    assert max(abs(v) for msg in shape.by_stamp.values() for v in msg.position) > 1e-4  # it moved
    n = 5
    last = shape.by_stamp[max(stamps)]
    if max(stamps) == plant.stamp_ns:                          # the final sample is on the grid
        assert list(last.position) == list(plant.plant.values[1:n + 1])


def test_a_lumped_plant_has_no_link_shape_topic(ros_context):
    plant, shape, states = _beam_run(ros_context, 'lumped', duration=0.3)
    assert len(states.by_stamp) == 301
    assert shape.by_stamp == {}
    assert plant.count_publishers(TOPICS['link_shape']) == 0
