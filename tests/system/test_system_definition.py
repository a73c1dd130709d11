"""The system definition, the recorder's status, bag claims and process ownership, without ROS.

Layer 1 of issue 12 item 3 and issue 13 items 1 and 2: what a rig is (nodes, packages, config
files, order, readiness), the status the launcher waits on, the bag claim two runs contend for, and
the locks and death signal every node process inherits from the launcher.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from flm_bringup import claims, domains, errors, executables, params, processes, runner, system, tables
from flm_core.errors import FlmUsageError
from flm_ros_common.interface import TOPIC_SPECS
from flm_tools.recorder_status import RecorderStatus, split_path

CONFIG = Path(__file__).resolve().parents[2] / 'src' / 'flm_bringup' / 'config'


# -- the rig ---------------------------------------------------------------------------------------

def test_a_rig_in_start_order():
    assert [n.executable for n in system.rig('ismc')] == ['recorder', 'plant_node', 'ismc_node']
    assert [n.executable for n in system.rig('dismc', observer=True)] == [
        'recorder', 'plant_node', 'observer_node', 'dismc_node']
    assert [n.executable for n in system.rig('csmc', record=False)] == ['plant_node', 'csmc_node']
    packages = {n.executable: n.package for n in system.rig('dcsmc', observer=True)}
    assert packages == {'recorder': 'flm_bringup', 'plant_node': 'flm_plant',
                        'observer_node': 'flm_controller', 'dcsmc_node': 'flm_controller'}
    with pytest.raises(FlmUsageError, match="unknown controller 'pid'"):
        system.rig('pid')


def test_the_controller_feeds_back_what_the_rig_says():
    assert system.rig('ismc')[-1].subscribes == ('/flm/joint_states',)
    assert system.rig('ismc', observer=True)[-1].subscribes == ('/flm/observer/joint_states',)
    plant = system.NODES['plant_node']
    assert plant.services == (system.PAUSE_SERVICE,)
    assert set(plant.publishes) == {'/clock', '/flm/joint_states', '/flm/measured_joint_states'}
    # what a controller publishes per sample only on request is owed to no one
    assert system.rig('ismc')[-1].publishes == ('/flm/voltage_command',)
    optional = {'/' + spec.name for spec in TOPIC_SPECS.values() if spec.rate == 'optional'}
    assert optional == {'/flm/reference', '/flm/controller_state', '/flm/observer/internals'}
    assert not optional & {t for n in system.rig('ismc', observer=True) for t in n.publishes}


@pytest.mark.parametrize('node', sorted(n for n, v in system.NODES.items()
                                        if v.role not in ('viewer', 'starter', 'composition')))
def test_every_node_has_its_config_file(node):
    rig_node = system.NODES[node]
    assert (CONFIG / rig_node.config).is_file()
    # found through the ament index, in the installed share directory
    installed = system.config_path(rig_node)
    assert installed.parts[-3:] == ('flm_bringup', 'config', f'{node}.yaml')
    assert installed.read_text() == (CONFIG / rig_node.config).read_text(), 'make venv reinstalls'


def test_the_launcher_has_no_second_copy_of_the_rig():
    assert executables.NODE_PACKAGES == {n.executable: (n.package, n.module) for n in system.NODES.values()}
    spec = runner.RunSpec('dismc', 1.0, Path('x.mcap'), observer=True)
    assert spec.nodes == tuple(n.executable for n in system.rig('dismc', observer=True))
    for module in (executables, params, processes, runner, tables):
        source = Path(module.__file__).read_text()
        assert 'CONFIGURED_NODES' not in source and "'flm_plant.plant_node')" not in source, module


# -- readiness from the recorder's status ------------------------------------------------------------

def _status(**changes):
    status = RecorderStatus(
        bag='/b/run.mcap', files=[Path('/b/run.mcap')],
        parameters=frozenset({'/recorder', '/plant_node', '/ismc_node'}), messages=12,
        publishers={topic: 1 for node in system.rig('ismc') for topic in node.publishes},
        matches={'/flm/joint_states': 2}, topic_messages={'/flm/joint_states': 3},
        reported_sim_time={'/plant_node: plant': 0.30000000000000004})
    for name, value in changes.items():
        setattr(status, name, value)
    return status


def test_the_plant_waits_until_every_publisher_sends_to_every_subscriber():
    rig = system.rig('ismc')
    # A recorded rig: the recorder reads the plant's tap, not the loop's topics
    # (flm_ros_common.sample_tap), so they need the loop's own readers only.
    plant = {f'subscriptions {t}': '1' for t in ('/clock', '/flm/_sample_tap', '/flm/joint_states')}
    plant['publishers /flm/voltage_command'] = '1'  # the controller
    controller = {'subscriptions /flm/voltage_command': '1'}  # the plant
    controller['publishers /flm/joint_states'] = '1'  # the plant
    reports = {'/plant_node: plant': plant, '/ismc_node: controller': controller}
    assert system.match_problems(rig, reports, {}) == []
    # the plant's tap has not matched the recorder yet: the first batch would be lost
    untapped = {**reports, '/plant_node: plant': {**plant, 'subscriptions /flm/_sample_tap': '0'}}
    assert system.match_problems(rig, untapped, {}) == [
        'plant_node sending /flm/_sample_tap to all 1 subscribers (0 matched)']
    # a plant started without the tap says so in its report: named, not waited on as a match
    plain = {**reports, '/plant_node: plant': {k: v for k, v in plant.items() if '_sample_tap' not in k}}
    assert system.match_problems(rig, plain, {}) == [
        'plant_node tapping its samples for the recorder (it runs with sample_tap false)']
    # ...and the readiness stops at once on it: no timeout can bring it
    assert system.blocked_problems(rig, plain) == [
        'plant_node runs with sample_tap false, so the recorder would never get a sample (a '
        'recorded rig needs sample_tap:=true on the plant and the recorder, as rig_plan sets)']
    assert system.blocked_problems(rig, reports) == []
    assert system.blocked_problems(rig, {}) == []  # no report yet: nothing is known
    assert system.blocked_problems(system.rig('ismc', record=False), plain) == []
    with pytest.raises(system.RigBlockedError, match='cannot come up as started: plant_node runs '
                                                     'with sample_tap false'):
        system.start_problems(rig, None, None, plain)
    # the controller has not yet matched the plant
    short = {**reports, '/ismc_node: controller': {**controller,
                                                   'subscriptions /flm/voltage_command': '0'}}
    assert system.match_problems(rig, short, {}) == [
        'ismc_node sending /flm/voltage_command to all 1 subscribers (0 matched)']
    # the plant sends to the controller, but the controller has not matched the plant: it would
    # drop the first state
    deaf = {**reports, '/ismc_node: controller': {**controller, 'publishers /flm/joint_states': '0'}}
    assert system.match_problems(rig, deaf, {}) == [
        'ismc_node hearing /flm/joint_states from all 1 publishers (0 matched)']
    # a third subscriber the graph shows (a probe, a live view) must be matched too
    assert system.match_problems(rig, reports, {'/flm/joint_states': 2}) == [
        'plant_node sending /flm/joint_states to all 2 subscribers (1 matched)']
    # no report yet: every topic of that node is short, the one it publishes and the one it hears
    assert system.match_problems(rig, {'/plant_node: plant': plant}, {}) == [
        'ismc_node sending /flm/voltage_command to all 1 subscribers (0 matched)',
        'ismc_node hearing /flm/joint_states from all 1 publishers (0 matched)']
    # without a recorder a topic nobody in the rig subscribes to needs nobody
    bare = system.rig('ismc', record=False)
    assert system.match_problems(bare, {}, {}) == [
        'plant_node sending /flm/joint_states to all 1 subscribers (0 matched)',
        'plant_node hearing /flm/voltage_command from all 1 publishers (0 matched)',
        'ismc_node sending /flm/voltage_command to all 1 subscribers (0 matched)',
        'ismc_node hearing /flm/joint_states from all 1 publishers (0 matched)']
    # with the observer between them, each hears the node that feeds it
    observed = system.rig('ismc', observer=True, record=False)
    problems = system.match_problems(observed, {}, {})
    assert 'observer_node hearing /flm/measured_joint_states from all 1 publishers (0 matched)' in problems
    assert 'ismc_node hearing /flm/observer/joint_states from all 1 publishers (0 matched)' in problems
    assert not any('ismc_node hearing /flm/joint_states' in p for p in problems)


def test_status_round_trip():
    status = _status(files=[Path('/b/run_0.mcap'), Path('/b/run_1.mcap')], state='closed')
    again = RecorderStatus.from_values(status.to_values())
    assert again == status
    assert ('parameters', '/ismc_node,/plant_node,/recorder') in status.to_values()
    assert RecorderStatus.from_values({'messages': 'x', 'file 1': '/b', 'odd key': '1'}).messages == 0


def test_the_plant_waits_for_every_snapshot_and_per_sample_topic():
    rig = system.rig('ismc')
    assert system.recorder_problems(rig, _status()) == []
    assert system.recorder_problems(rig, None) == ['no status from the recorder']
    missing = _status(parameters=frozenset({'/recorder', '/plant_node'}))
    assert system.recorder_problems(rig, missing) == ['the parameters of ismc_node']
    unmatched = _status()
    unmatched.publishers['/flm/_sample_tap'] = 0
    del unmatched.publishers['/clock']
    assert system.recorder_problems(rig, unmatched) == ['a publisher on /clock',
                                                        'a publisher on /flm/_sample_tap']
    # the tapped topics come through the tap: no publisher of their own is asked for
    assert system.TAPPED_TOPICS == ('/flm/joint_states', '/flm/measured_joint_states',
                                    '/flm/voltage_command')
    tapped = _status()
    for topic in system.TAPPED_TOPICS:
        tapped.publishers[topic] = 0
    assert system.recorder_problems(rig, tapped) == []
    # without the tap (a rig the recorder reads directly) they are
    direct = tuple(dataclasses.replace(n, publishes=tuple(t for t in n.publishes if t != system.TAP_TOPIC))
                   for n in rig)
    assert system.recorder_problems(direct, tapped) == [
        'a publisher on /flm/joint_states', 'a publisher on /flm/measured_joint_states',
        'a publisher on /flm/voltage_command']
    # the observer's topics only count when it is part of the rig
    assert 'a publisher on /flm/observer/joint_states' in system.recorder_problems(
        system.rig('ismc', observer=True), _status(parameters=frozenset(
            {'/plant_node', '/ismc_node', '/observer_node'})))


class _Graph:
    """What a node on the rig's domain sees: endpoints by topic, services (graph queries only)."""

    class _Info:
        def __init__(self, node_name):
            self.node_name = node_name

    def __init__(self, publishers, subscriptions, services=()):
        self.publishers, self.subscriptions, self.services = publishers, subscriptions, services

    def get_publishers_info_by_topic(self, topic):
        return [self._Info(name) for name in self.publishers.get(topic, ())]

    def get_subscriptions_info_by_topic(self, topic):
        return [self._Info(name) for name in self.subscriptions.get(topic, ())]

    def count_subscribers(self, topic):
        return len(self.subscriptions.get(topic, ()))

    def get_service_names_and_types(self):
        return [(name, ['std_srvs/srv/SetBool']) for name in self.services]


def _full_graph(rig):
    publishers, subscriptions = {}, {}
    for node in rig:
        for topic in node.publishes:
            publishers.setdefault(topic, []).append(node.name)
        for topic in node.subscribes:
            subscriptions.setdefault(topic, []).append(node.name)
    for topic in publishers:
        subscriptions.setdefault(topic, []).append('recorder')
    return _Graph(publishers, subscriptions, (system.PAUSE_SERVICE,))


def _matched_reports(rig, graph):
    reports = {}
    for node in rig:
        if node.role == 'recorder':
            continue
        values = {f'subscriptions {t}': str(graph.count_subscribers(t)) for t in node.publishes}
        values.update({f'publishers {t}': str(len(graph.publishers.get(t, ()))) for t in node.subscribes})
        reports[node.status_name] = values
    return reports


def test_the_start_rule_is_graph_then_recorder_then_matches():
    rig = system.rig('ismc')
    graph = _full_graph(rig)
    reports = _matched_reports(rig, graph)
    assert system.start_problems(rig, graph, _status(), reports) == []
    # the controller is not on the graph yet: its endpoints, and what it does not report yet
    gone = _Graph({t: [n for n in names if n != 'ismc_node'] for t, names in graph.publishers.items()},
                  {t: [n for n in names if n != 'ismc_node'] for t, names in graph.subscriptions.items()},
                  graph.services)
    problems = system.start_problems(rig, gone, _status(), reports)
    assert problems[:2] == ['ismc_node subscribing to /flm/joint_states',
                            'ismc_node publishing /flm/voltage_command']
    assert not any('/flm/reference' in p or '/flm/controller_state' in p for p in problems)
    # no pause service: the plant cannot be resumed
    assert system.start_problems(rig, _Graph(graph.publishers, graph.subscriptions), _status(),
                                 reports) == ['plant_node serving /flm/pause']
    # a client's own readiness decides where one is given
    assert system.start_problems(rig, graph, _status(), reports, service_ready=lambda s: False) == [
        'plant_node serving /flm/pause']
    # the recorder's side, then the nodes' own
    assert system.start_problems(rig, graph, None, reports) == ['no status from the recorder']
    short = {**reports, '/plant_node: plant': {**reports['/plant_node: plant'],
                                               'subscriptions /clock': '0'}}
    assert system.start_problems(rig, graph, _status(), short) == [
        'plant_node sending /clock to all 1 subscribers (0 matched)']
    # without a recorder nothing is asked of one
    bare = system.rig('ismc', record=False)
    assert system.start_problems(bare, graph, None, reports) == []


def test_settled_means_fewer_than_50_messages_over_two_status_periods():
    now = time.monotonic()
    window = runner._SETTLE_WINDOW
    assert window == 0.2
    assert not runner._settled([])
    assert runner._settled([(now - 1.4 * window, 100)])  # no report for a window: nothing written
    assert runner._settled([(now - 1.2 * window, 100), (now - 0.2 * window, 149)])
    assert not runner._settled([(now - 1.2 * window, 100), (now - 0.2 * window, 150)])
    # not a window of reports yet
    assert not runner._settled([(now - 0.6 * window, 100), (now - 0.2 * window, 101)])


def test_the_files_of_a_split_bag_in_order(tmp_path):
    bag = tmp_path / 'run.mcap'
    assert runner._recorded_files(bag, None) == []
    for index in range(3):
        split_path(bag, index).write_bytes(b'x')
    # the last status named two files; the third was opened after it
    status = _status(files=[split_path(bag, 0), split_path(bag, 1)])
    assert runner._recorded_files(bag, status) == [split_path(bag, i) for i in range(3)]
    bag.write_bytes(b'x')
    assert runner._recorded_files(bag, _status(files=[bag])) == [bag]


# -- the bag claim -----------------------------------------------------------------------------------

def test_a_bag_path_is_claimed_by_one_run(tmp_path):
    bag = tmp_path / 'run.mcap'
    locks = tmp_path / 'locks'
    with claims.claim_bag(bag, locks) as claim:
        with pytest.raises(errors.RunError, match=rf'bag {bag} is being written by another run '
                                                rf'\(pid {os.getpid()}\): choose another path'):
            claims.claim_bag(bag, locks)
        # another spelling of the same path is the same claim
        with pytest.raises(errors.RunError, match='being written by another run'):
            claims.claim_bag(tmp_path / '.' / 'run.mcap', locks)
        assert claim.path.is_file()
    assert not claim.path.exists(), 'the claim is removed with the run'
    claims.claim_bag(bag, locks).release()
    split_path(bag, 0).write_bytes(b'x')
    with pytest.raises(errors.RunError, match='already exists'):
        claims.claim_bag(bag, locks)
    assert split_path(bag, 0).read_bytes() == b'x'


def test_run_refuses_a_bag_another_run_holds_and_touches_nothing(tmp_path, monkeypatch):
    monkeypatch.setattr(claims, 'BAG_LOCK_DIR', tmp_path / 'locks')
    bag = tmp_path / 'run.mcap'
    with claims.claim_bag(bag):
        with pytest.raises(errors.RunError, match='being written by another run'):
            runner.run_system(runner.RunSpec('ismc', 1.0, bag))


# -- what every node process inherits --------------------------------------------------------------

SLEEPER = [sys.executable, '-c', 'import time; print("up", flush=True); time.sleep(60)']


def _wait_gone(pid, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f'/proc/{pid}/stat') as stream:
                if stream.read().split(')')[-1].split()[0] in ('Z', 'X'):
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.02)
    return False


def test_the_domain_stays_leased_while_a_node_of_the_run_lives(tmp_path):
    lease = domains.acquire_domain((50,), tmp_path)
    child = processes.NodeProcess('sleeper', SLEEPER, os.environ, tmp_path / 'logs', keep_fds=(lease.fd,))
    try:
        lease.release()  # the launcher is gone, its node is not
        with pytest.raises(domains.NoFreeDomainError):
            domains.acquire_domain((50,), tmp_path)
    finally:
        child.stop(sigint_timeout=2.0)
    with domains.acquire_domain((50,), tmp_path) as again:
        assert again.domain_id == 50


LAUNCHER = r'''
import os, sys, time
from pathlib import Path
from flm_bringup.processes import NodeProcess
import signal
child = NodeProcess('sleeper', {argv!r}, os.environ, Path({logs!r}), death_signal=signal.{sig})
print(child.pid, flush=True)
time.sleep(60)
'''


@pytest.mark.parametrize('sig', ['SIGKILL', 'SIGTERM'])
def test_a_node_dies_with_its_launcher_whatever_kills_it(tmp_path, sig):
    script = LAUNCHER.format(argv=SLEEPER, logs=str(tmp_path / 'logs'), sig=sig)
    launcher = subprocess.Popen([sys.executable, '-c', script], stdout=subprocess.PIPE, text=True)
    try:
        child = int(launcher.stdout.readline())
        assert not _wait_gone(child, 0.2), 'the node runs while its launcher does'
        launcher.kill()  # SIGKILL: no clean-up code of the launcher runs
        launcher.wait(timeout=10)
        assert _wait_gone(child, 2.0), f'node {child} outlived its launcher'
    finally:
        launcher.kill()
        launcher.wait()


def test_a_node_takes_sigint_even_when_the_launcher_ignores_it(tmp_path):
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a shell starts `&` jobs
    try:
        child = processes.NodeProcess('sleeper', SLEEPER, os.environ, tmp_path / 'logs')
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        with open(f'/proc/{child.pid}/status') as stream:
            ignored = int(next(line for line in stream if line.startswith('SigIgn:')).split()[1], 16)
        assert not ignored & (1 << (signal.SIGINT - 1))
    finally:
        assert child.stop(sigint_timeout=5.0) != 0
        assert child.stop_signals == ['SIGINT']


def test_sigint_raises_keyboard_interrupt_inside_the_block_even_if_ignored():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with pytest.raises(KeyboardInterrupt, match='SIGINT'):
            with processes.terminate_as_interrupt():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(5)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_run_ends_when_the_recorder_holds_every_sample_of_it():
    lockstep = system.run_samples(2.0, 1000.0, lockstep=True)
    # the states (the last one's effort is the last step's applied voltage) and every answer
    assert lockstep == {'/flm/joint_states': 2001, '/flm/voltage_command': 2000}
    # in real time a late answer may be dropped: only the plant's states are owed
    assert system.run_samples(0.5, 500.0, lockstep=False) == {'/flm/joint_states': 251}


def test_recorder_shortfall_names_every_topic_and_report_the_bag_still_lacks():
    expected = system.run_samples(1.0, 1000.0, lockstep=True)
    assert system.recorder_shortfall(None, expected, {'/plant_node: plant': 1.0}) == [
        '0 of the 1001 samples on /flm/joint_states', '0 of the 1000 samples on /flm/voltage_command',
        'no report of /plant_node: plant from the end of the run']
    status = _status(topic_samples={'/flm/joint_states': 1001, '/flm/voltage_command': 999},
                     reported_sim_time={'/plant_node: plant': 1.0})
    assert system.recorder_shortfall(status, expected, {'/plant_node: plant': 1.0}) == [
        '999 of the 1000 samples on /flm/voltage_command']
    # re-sent copies raise the messages, not the samples: a copy never stands in for one due
    status.topic_messages = {'/flm/joint_states': 1003, '/flm/voltage_command': 1000}
    assert system.recorder_shortfall(status, expected, {'/plant_node: plant': 1.0}) == [
        '999 of the 1000 samples on /flm/voltage_command']
    status.topic_samples['/flm/voltage_command'] = 1000
    assert system.recorder_shortfall(status, expected, {'/plant_node: plant': 1.0}) == []
    assert system.recorder_shortfall(status, expected, {'/plant_node: plant': 1.5}) == [
        'no report of /plant_node: plant from the end of the run']


def test_a_composed_rig_runs_its_loop_in_one_process_beside_the_recorder(tmp_path):
    from flm_bringup.composed import _parser

    extra = tmp_path / 'extra.yaml'
    extra.write_text('/**:\n  ros__parameters:\n    rate: 500.0\n')
    plan = system.rig_plan('dismc', observer=True, params_file=extra, bag='b.mcap', duration=2.0,
                           mode='lockstep', node_parameters={'plant_node': {'mass': 0.2},
                                                             'dismc_node': {'lambda': 10.0}})
    separate = system.rig_processes(plan)
    assert [p.executable for p in separate] == ['recorder', 'plant_node', 'observer_node', 'dismc_node']
    for process, start in zip(separate, plan):
        assert process.nodes == (start,) and process.arguments == ()
        assert process.files == start.files and process.name == start.node.executable
    recorder, loop = system.rig_processes(plan, compose=True)
    assert recorder == separate[0]  # the recorder writes on a core of its own
    assert loop.executable == system.COMPOSED_EXECUTABLE == 'composed_loop'
    assert loop.arguments == ('--controller', 'dismc', '--observer')
    options = _parser().parse_args(loop.arguments)  # what composed_loop takes
    assert (options.controller, options.observer) == ('dismc', True)
    assert loop.nodes == plan[1:]
    # every node's own file, then the run's file once
    assert loop.files == (*(system.config_path(s.node) for s in plan[1:]), extra)
    by_node = loop.overrides_by_node()
    assert list(by_node) == ['plant_node', 'dismc_node']  # the observer has none here
    assert by_node['plant_node']['ros__parameters'] == plan[1].overrides
    assert by_node['plant_node']['ros__parameters']['mass'] == 0.2
    controller = by_node['dismc_node']['ros__parameters']
    assert controller == {'state_topic': 'flm/observer/joint_states', 'lambda': 10.0}
    # without an observer, no --observer; a rig without a recorder is the loop alone
    unrecorded = system.rig_processes(system.rig_plan('csmc', record=False), compose=True)
    assert [(p.executable, p.arguments) for p in unrecorded] == [
        ('composed_loop', ('--controller', 'csmc'))]
