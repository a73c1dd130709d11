"""Fault: one rig with two owners, and two rigs on one graph.

* Two controllers on one plant (ismc_node, then csmc_node on the same graph): the plant sees a
  sample answered more often than it published it, with two publishers on its command topic; it
  latches 0 V, reports ERROR on /diagnostics naming both nodes, counts it, and ``flm analyze`` of
  the recorded bag warns and prints the count.
* Two rigs on one graph, each in its namespace with /clock remapped into it (the README's recipe):
  both run in lockstep at once; each bag's samples equal the offline run, and each bag's counters
  are its own rig's (rig 2 trips its deflection interlock, rig 1 does not).
* Two rigs in namespaces that share the global /clock: each plant reports the other /clock
  publisher by its full name (ERROR on /diagnostics).
* Two plant_nodes without a namespace (one name, one graph, one controller): each plant counts
  the other's /clock publisher although it has its own name (ERROR on /diagnostics, logged), and
  ``flm analyze`` refuses the bag, whose stamps go back and forth between the two timelines, in
  one line with exit 2 instead of analysing the last of many "plant resets".
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
import rosutil
from diagnostic_msgs.msg import DiagnosticStatus
from faultkit import ISMC_STATUS, PERIOD_NS, Probe, offline_loop, replay_states, ros_args
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import SetBool

from flm_bringup import system
from flm_ros_common.interface import TOPICS
from flm_tools.alignment import applied_from_efforts
from flm_tools.bag import joint_state_from_cdr, read_bag
from flm_tools.recorder_status import STATUS_TOPIC as RECORDER_STATUS_TOPIC
from flm_tools.recorder_status import RecorderStatus

pytestmark = pytest.mark.slow


def _rig_args(namespace: str, clock: bool = True, **params) -> list[str]:
    args = ros_args(**params) if params else ['--ros-args']
    args += ['-r', f'__ns:={namespace}']
    if clock:
        args += ['-r', f'/clock:={namespace}/clock']
    return args


def _states(bag, topic='/flm/joint_states') -> tuple[np.ndarray, np.ndarray]:
    by_stamp = {}
    for message in read_bag(bag).messages:
        if message.topic == topic:
            stamp, _, position, velocity, _ = joint_state_from_cdr(message.data)
            by_stamp[stamp] = list(position[:2]) + list(velocity[:2])
    stamps = np.array(sorted(by_stamp), dtype=np.int64)
    return stamps, np.array([by_stamp[k] for k in stamps.tolist()]).reshape(-1, 4)


def test_two_controllers_on_one_plant_latch_zero_volts_and_are_reported(ros_context, processes,
                                                                        tmp_path):
    probe = Probe(ros_context, topics=('joint_states',))
    bag = tmp_path / 'two.mcap'
    recorder = processes.start('recorder', *ros_args(bag=str(bag), sample_tap=True))
    plant = processes.start('plant_node', *ros_args(sample_tap=True, stop_time=60.0, diagnostics_period=0.2,
                                                    command_timeout=30.0, start_paused=True))
    ismc = processes.start('ismc_node')
    # As flm run starts a rig: resumed only once the bag and every reader can take sample 0 (ci:
    # an unpaused plant ran 1.1 s before the recorder had matched /clock, and the bag lacked them).
    probe.start_rig(system.rig('ismc'), [recorder, plant, ismc])
    probe.wait_sim_time(0.2, timeout=120)
    status = probe.status.get('/plant_node: plant', {})
    assert not status.get('conflict_latched', False)
    # The fault: a second controller joins the running rig (its death stops every wait too).
    ros_context.depend_on([processes.start('csmc_node')])
    # Named in the report once discovery has named the second node (the first report after the
    # latch said "(not yet named)" for it once, under load).
    status = probe.wait_status('/plant_node: plant', lambda s: s['conflict_latched'] and '(not yet'
                               not in s['message'], timeout=120)
    assert status['level'] == 2, status
    assert '2 controllers on one plant (/csmc_node, /ismc_node)' in status['message'], status
    assert status['controller_conflicts'] == 1
    assert status['command_publishers'] == '/csmc_node,/ismc_node'
    # The report goes out the moment it latches: its sim_time is the first sample stepped at 0 V.
    first_latched = next(values for _, name, _, _, values in probe.status_history
                         if name == '/plant_node: plant' and values.get('conflict_latched'))
    latched_at = round(first_latched['sim_time'] * 1e9)
    probe.wait(lambda: probe['joint_states'].newest >= latched_at + 201 * PERIOD_NS, timeout=120)
    # From the latch on every sample is stepped at 0 V, whatever the two send; the plant
    # integrated exactly what it reports as applied.
    stamps, applied = probe['joint_states'].applied(lo=latched_at)
    np.testing.assert_array_equal(applied, 0.0)
    assert len(stamps) >= 200
    assert probe.fresh_status('/plant_node: plant', timeout=10)['controller_conflicts'] == 1
    # A free-running lockstep loop on 2 cores outruns the recorder (it reports /clock samples
    # lost): paused, and caught up, before it stops, or the latched report may still be in its
    # queue when its drain ends (CI: the bag's last plant report said 0 conflicts).
    probe.set_paused(True)
    paused_at = probe.fresh_status('/plant_node: plant', timeout=30)['sim_time']
    # Every sample up to the pause, and a plant report from after the latch: seen by the probe is
    # not in the bag (ci-n: the reports after it were lost on the way, due back at the writer's
    # next heartbeat after the recorder had stopped, and the bag's last plant report said 0
    # conflicts).
    expected = system.run_samples(paused_at, 1000.0, lockstep=True)
    # Past the latch the plant steps at 0 V without waiting for an answer, so a controller that
    # falls behind skips states there (ci, two xdist workers: 50 unanswered): only the commands
    # of the lockstep steps before it are owed.
    expected['/' + TOPICS['voltage_command']] = latched_at // PERIOD_NS

    def lacking(values):
        return system.recorder_shortfall(RecorderStatus.from_values(values), expected,
                                         {'/plant_node: plant': first_latched['sim_time'] + 1e-3})

    probe.wait(lambda: any(not lacking(h[4]) for h in probe.status_history if h[1] == 'recorder: bag'),
               timeout=120, message=lambda: 'the bag lacks ' + ', '.join(lacking(probe.status.get(
                   'recorder: bag', {}))))
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0, recorder.describe()

    result = rosutil.run_script('flm', 'analyze', bag, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'controller_conflicts=1' in result.stdout, result.stdout
    assert ('flm analyze: warning: 2 controllers drove one plant (/csmc_node, /ismc_node)'
            in result.stderr), result.stderr


def test_two_namespaced_rigs_run_at_once_each_bag_its_own(ros_context, processes, tmp_path):
    duration = 2.0
    samples = round(duration * 1e3)
    limit = 0.01  # rad: rig 2's link passes it about 80 ms into the run, rig 1 keeps 1.5 rad
    probe = Probe(ros_context, topics=())
    bags = {rig: tmp_path / f'{rig.strip("/")}.mcap' for rig in ('/rig1', '/rig2')}
    recorders = {}
    for rig, bag in bags.items():
        recorders[rig] = processes.start('recorder', *_rig_args(rig, bag=str(bag), discovery_period=0.1,
                                                                sample_tap=True),
                                         name=f'recorder{rig[-1]}')
    extra = {'/rig1': {}, '/rig2': {'deflection_limit': limit}}
    for rig in bags:
        processes.start('plant_node', *_rig_args(rig, sample_tap=True, stop_time=duration,
                                                 diagnostics_period=0.2,
                                                 start_paused=True, **extra[rig]),
                        name=f'plant{rig[-1]}')
        processes.start('ismc_node', *_rig_args(rig, diagnostics_period=0.2), name=f'ismc{rig[-1]}')
    # As flm run does it: the plants stay paused until each node says its per-sample publishers
    # send to every subscriber (its rig's recorder among them). Seen on the graph, or a settle
    # time, is not enough: a rig's bag once missed its controller's topics for the whole run.
    # (By hand, not Probe.start_rig: system.rig describes one rig in the root namespace, and two
    # rigs' nodes share their names, so its graph rule could not tell one rig's from the other's.)
    ros_context.depend_on(processes.processes)  # a wait stops when a node of either rig dies
    # Each rig's recorder, as the launcher's rule asks of the recorder (system.recorder_problems),
    # from its own latched status: every node's snapshot held and a publisher matched on every
    # per-sample topic, in its namespace (ci: a plant resumed while rig 1's recorder had not yet
    # matched it, so the probe's graph count let it through, and the bag never got sample 0).
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    recorder_status = {}
    for rig in bags:
        probe.node.create_subscription(
            DiagnosticStatus, f'{rig}/{RECORDER_STATUS_TOPIC}',
            lambda msg, rig=rig: recorder_status.__setitem__(rig, RecorderStatus.from_values(
                (kv.key, kv.value) for kv in msg.values)), latched)

    def recorder_short(rig):
        status = recorder_status.get(rig)
        if status is None:
            return ['no status']
        # (/clock is remapped into the namespace; the bag's samples are counted without it)
        topics = {rig + topic for node in system.rig('ismc')[1:] for topic in node.publishes
                  if topic != '/clock'}
        return sorted(topic for topic in topics if status.publishers.get(topic, 0) < 1)

    probe.wait(lambda: not any(recorder_short(rig) for rig in bags), timeout=120,
               message=lambda: f'recorders short of a publisher: { {r: recorder_short(r) for r in bags} }')
    probe.wait_matched_all([f'{rig}/{node}' for rig in bags
                               for node in ('plant_node: plant', 'ismc_node: controller')],
                              timeout=120)
    for rig in bags:
        probe.call(probe.node.create_client(SetBool, f'{rig}/flm/pause'), SetBool.Request(data=False))
    for rig in bags:
        probe.wait_status(f'{rig}/plant_node: plant', lambda s: s['sim_time'] >= duration, timeout=240)
    for rig in bags:
        status = probe.fresh_status(f'{rig}/plant_node: plant', timeout=10)
        assert status['clock_publishers'] == 1, status  # its own, in its namespace
        assert status['controller_conflicts'] == 0
    assert probe.status['/rig1/plant_node: plant']['interlock_trips'] == 0
    assert probe.status['/rig2/plant_node: plant']['interlock_trips'] == 1
    assert probe.status['/rig2/ismc_node: controller']['resets'] == 0
    # A recorder lagging behind its plant (two rigs on two cores) gets the rest before it stops.
    expected = system.run_samples(duration, 1000.0, lockstep=True)
    for rig in bags:
        # Every sample of the run, each topic (ci-p: rig 2's bag had every state but 276 applied
        # voltages were still due), and its plant's report from the end of the run, which
        # carries the counters flm analyze prints (ci-k: lost on the way, it would have come back
        # at the writer's next heartbeat, after this recorder had stopped; the bag's last rig 2
        # report was from 0.041 s). (The other rig's recorder holds none of this rig's topics.)
        # A sample the plant re-sent while it waited for its controller counts once.
        def lacking(values, rig=rig):
            counts = {rig + topic: count for topic, count in expected.items()}
            return system.recorder_shortfall(RecorderStatus.from_values(values), counts,
                                             {f'{rig}/plant_node: plant': duration})

        def newest(rig=rig):
            return next((h[4] for h in reversed(probe.status_history)
                         if h[1].endswith('recorder: bag') and rig.strip('/') in h[1]), {})

        probe.wait(lambda lacking=lacking: any(not lacking(h[4]) for h in probe.status_history),
                   timeout=120, message=lambda lacking=lacking, newest=newest, rig=rig:
                   f'the recorder of {rig} did not get all of its run: it lacks '
                   + ', '.join(lacking(newest())))
    for recorder in recorders.values():
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=30) == 0, recorder.describe()

    offline = offline_loop('ismc', samples)
    stamps, states = _states(bags['/rig1'], '/rig1/flm/joint_states')
    np.testing.assert_array_equal(stamps[:samples], offline['stamps'])
    np.testing.assert_array_equal(states[:samples], offline['states'])
    # Rig 2: the plant core with rig 2's interlock, driven by what its plant applied.
    stamps2, states2 = _states(bags['/rig2'], '/rig2/flm/joint_states')
    # (each state's effort[0] is the voltage applied over the step that ended at it)
    efforts = {stamp: effort[0] for stamp, _, _, _, effort in
               (joint_state_from_cdr(m.data) for m in read_bag(bags['/rig2']).messages
                if m.topic == '/rig2/flm/joint_states')}
    effort_stamps = np.array(sorted(efforts), dtype=np.int64)
    steps, volts = applied_from_efforts(
        effort_stamps, np.array([efforts[k] for k in effort_stamps.tolist()]), PERIOD_NS)
    np.testing.assert_array_equal(steps[:samples], offline['stamps'])
    volts = volts[:samples, 0]
    np.testing.assert_array_equal(stamps2[:samples], offline['stamps'])
    np.testing.assert_array_equal(states2[:samples + 1], replay_states(volts, deflection_limit=limit))
    assert np.any(volts == 0.0) and not np.array_equal(states2[:samples], offline['states'])

    for rig, trips in (('/rig1', 'interlock_trips=0'), ('/rig2', 'interlock_trips=1')):
        result = rosutil.run_script('flm', 'analyze', bags[rig], timeout=120)
        assert result.returncode == 0, result.stderr
        assert trips in result.stdout, (rig, result.stdout)
        assert 'controller_conflicts=0' in result.stdout
        assert 'warning' not in result.stderr, result.stderr


def test_a_second_clock_publisher_on_the_graph_is_reported_by_name(ros_context, processes):
    probe = Probe(ros_context, topics=())
    for rig in ('/rig1', '/rig2'):
        processes.start('plant_node', *_rig_args(rig, clock=False, diagnostics_period=0.2),
                        name=f'plant{rig[-1]}')
    for rig, other in (('/rig1', '/rig2'), ('/rig2', '/rig1')):
        status = probe.wait_status(f'{rig}/plant_node: plant', lambda s: s['clock_publishers'] == 2,
                                   timeout=120)
        assert status['level'] == 2, status
        assert f'another /clock publisher on this graph ({other}/plant_node)' in status['message']
        assert status['hardware_id'] == f'flm_sim{rig}'


def test_a_second_plant_of_the_same_name_is_reported_by_both_and_its_bag_refused(
        ros_context, processes, tmp_path):
    probe = Probe(ros_context, topics=('joint_states',))
    bag = tmp_path / 'two_plants.mcap'
    recorder = processes.start('recorder', *ros_args(bag=str(bag), sample_tap=True))
    params = {'stop_time': 60.0, 'diagnostics_period': 0.2, 'command_timeout': 30.0}
    first = processes.start('plant_node', *ros_args(**params, start_paused=True, sample_tap=True),
                            name='plant1')
    ismc = processes.start('ismc_node')
    # The rig comes up as flm run starts it; the fault is the second plant, unpaused, joining it.
    probe.start_rig(system.rig('ismc'), [recorder, first, ismc])
    probe.wait_sim_time(0.2, timeout=120)
    second = processes.start('plant_node', *ros_args(**params, sample_tap=True), name='plant2')
    # Each process logs it when its report finds the other: both reports are ERROR.
    for plant in (first, second):
        plant.wait_for_output(r'another /clock publisher on this graph: /plant_node \(another node '
                              r'of this name\)', timeout=120, stream='stderr')
    status = probe.wait_status('/plant_node: plant', lambda s: s['clock_publishers'] == 2,
                               timeout=60)
    assert status['level'] == 2, status
    assert ('another /clock publisher on this graph (/plant_node (another node of this name))'
            in status['message']), status

    # The one controller answers both plants, which go on side by side: their stamps, a few
    # tenths of a second apart, interleave on flm/joint_states, and the controller's state time
    # goes back at each turn. Its own count is the witness, not the probe's: this test is about
    # what the rig's processes see (a fresh clone once ran it with the probe, in a long-lived
    # pytest worker, given none of the second plant's states while the controller and the bag had
    # them).
    probe.wait_status(ISMC_STATUS, lambda s: s['resets'] >= 6, timeout=120)
    # The recorder read both writers from before the second plant started: once it has taken
    # two more seconds of traffic, the bag holds the interleaving.
    taken = probe.fresh_status('recorder: bag', timeout=30)['messages /flm/joint_states']
    probe.wait_status('recorder: bag', lambda s: s['messages /flm/joint_states'] >= taken + 2000,
                      timeout=120)
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0, recorder.describe()

    result = rosutil.run_script('flm', 'analyze', bag, timeout=120)
    assert result.returncode == 2, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f'flm analyze: error: {bag}: /flm/joint_states interleaves two '
                               'timelines'), result.stderr
    assert 'two plants published on one graph, not plant resets; not analysed' in lines[0]
    assert result.stdout == ''
