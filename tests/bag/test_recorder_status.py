"""Layer 2: the recorder's latched status (flm/recorder/status), what ``flm run`` waits on.

A Recorder in a private context and a probe node in the same process: the status arrives however
late the probe subscribes (transient local), names the nodes whose parameter snapshot the recorder
holds and the publishers matched per topic, counts what was written, and is not itself recorded.
"""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip('rclpy')

import bagkit  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402
from rcl_interfaces.msg import ParameterEvent  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_ros_common.interface import DATA_QOS_DEPTH  # noqa: E402
from flm_tools.bag import read_bag  # noqa: E402
from flm_tools.recorder import STATUS_QOS, Recorder  # noqa: E402
from flm_tools.recorder_status import RecorderStatus  # noqa: E402

DATA_QOS = QoSProfile(depth=DATA_QOS_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


def test_the_status_says_what_the_recorder_holds(ros_context, tmp_path):
    ros = ros_context
    path = tmp_path / 'run.mcap'
    recorder = ros.add(Recorder(bag=str(path), context=ros.context, chunk_interval=0.2,
                                discovery_period=0.1))
    source = ros.node('plant_node')
    states = source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    configuration = source.create_publisher(ParameterEvent, 'flm/node_parameters', LATCHED)
    configuration.publish(bagkit.snapshot('/plant_node', {'rate': 1000.0}))
    # The probe joins late: the newest status is handed to it at once.
    probe = ros.node('probe')
    received = []
    probe.create_subscription(DiagnosticStatus, 'flm/recorder/status',
                              lambda msg: received.append(RecorderStatus.from_values(
                                  (kv.key, kv.value) for kv in msg.values)), STATUS_QOS)

    def latest():
        return received[-1] if received else None

    ros.spin_until(lambda: latest() is not None and '/plant_node' in latest().parameters
                   and latest().publishers.get('/flm/joint_states') == 1, 30,
                   lambda: f'status: {latest()}')
    status = latest()
    assert status.state == 'recording' and status.bag == str(path) and status.files == [path]
    assert status.parameters == {'/plant_node', '/recorder'}
    sent = bagkit.joint_states(50)
    for msg in sent:
        states.publish(msg)
    states.publish(sent[-1])  # re-sent, as a lockstep plant does while it waits for an answer
    ros.spin_until(lambda: recorder.stats.resent == 1
                   and latest().topic_messages.get('/flm/joint_states') == 50, 30,
                   lambda: f'{recorder.stats.resent} re-sends, status: {latest()}')
    # the copy is not written: the bag holds each sample once
    assert latest().topic_samples.get('/flm/joint_states') == 50
    # and the bag holds every sample up to the last stamp written (reliable, in order)
    assert latest().topic_stamps.get('/flm/joint_states') == sent[-1].header.stamp.sec * 10**9 \
        + sent[-1].header.stamp.nanosec
    assert latest().messages >= 52  # + the two snapshots
    # The newest sim time of each node's /diagnostics reports written (flm run stops the rig once
    # the plant's report from the end of the run is in); other reports and keys are not counted.
    reports = source.create_publisher(DiagnosticArray, '/diagnostics', 10)
    # (matched on both sides first: the recorder subscribes once it sees a publisher, and a
    # report sent before that, or before its writer matched the recorder, is not for the bag)
    ros.spin_until(lambda: reports.get_subscription_count() >= 1
                   and latest().publishers.get('/diagnostics', 0) >= 2, 30,
                   lambda: f'status: {latest()}')
    for sim_time in ('0.5', '1.25', '0.75', 'nan?'):
        reports.publish(DiagnosticArray(status=[
            DiagnosticStatus(name='/plant_node: plant', values=[KeyValue(key='late_commands', value='3'),
                                                                 KeyValue(key='sim_time', value=sim_time)]),
            DiagnosticStatus(name='/ismc_node: controller', values=[KeyValue(key='samples', value='9')])]))
    ros.spin_until(lambda: latest().topic_messages.get('/diagnostics', 0) >= 4, 30,
                   lambda: f'status: {latest()}')
    assert latest().reported_sim_time.get('/plant_node: plant') == 1.25
    assert '/ismc_node: controller' not in latest().reported_sim_time
    # only per-sample topics (JointState) count samples: reports of two nodes may share a stamp
    samples = latest().topic_samples
    assert '/diagnostics' not in samples and '/flm/node_parameters' not in samples
    # a contract topic is subscribed (and counted) before anyone publishes it
    assert samples['/flm/measured_joint_states'] == 0 and samples['/flm/joint_states'] == 50
    assert set(latest().topic_stamps) == {'/flm/joint_states'}  # none written on the others yet
    # A publisher that goes away is seen too.
    source.destroy_publisher(states)
    ros.spin_until(lambda: latest().publishers.get('/flm/joint_states') == 0, 30,
                   lambda: f'status: {latest()}')
    # ...and its replacement is counted as a new match, whatever the current count says.
    assert latest().matches.get('/flm/joint_states') == 1
    source.create_publisher(JointState, 'flm/joint_states', DATA_QOS)
    ros.spin_until(lambda: latest().matches.get('/flm/joint_states') == 2, 30,
                   lambda: f'status: {latest()}')
    assert latest().publishers.get('/flm/joint_states') == 1
    recorder.close()
    ros.spin_until(lambda: latest().state == 'closed', 30, lambda: f'status: {latest()}')
    contents = read_bag(path)
    assert '/flm/recorder/status' not in {m.topic for m in contents.messages}
    assert sum(m.topic == '/flm/joint_states' for m in contents.messages) == 50  # not the copy
