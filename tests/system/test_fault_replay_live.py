"""Fault: ``flm replay`` (and the ``replay`` executable) started onto a live graph.

A plant and controller run on the test's domain; replaying a bag there would feed old commands,
states and /clock into the running loop. Promise: refused with one error line and exit 2 before
anything is published or said (the live loop stays sample for sample the offline run; the error is
the only line, no summary of the bag before it), unless ``--force``;
a forced replay's /diagnostics reports are marked as replayed (key ``replayed: true``, hardware_id
suffix ``/replayed``), the live plant's are not.
"""

from __future__ import annotations

import re
import signal

import numpy as np
import pytest
import rosutil
from diagnostic_msgs.msg import DiagnosticArray
from faultkit import PLANT_STATUS, Probe, offline_loop, ros_args, start_controller, start_plant
from rclpy.serialization import deserialize_message

from flm_bringup import system
from flm_tools.bag import read_bag

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def recorded_bag(tmp_path_factory):
    """A bag of a real ``flm run`` (it leases its own domain)."""
    bag = tmp_path_factory.mktemp('replay_live') / 'run.mcap'
    rosutil.run_script('flm', 'run', '--duration', '0.3', '--bag', bag, timeout=300, check=True)
    return bag


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if ': error: ' in line]


def test_replay_onto_a_live_rig_is_refused_unless_forced(ros_context, processes, ros_domain,
                                                          recorded_bag):
    probe = Probe(ros_context, topics=('joint_states',))
    plant = start_plant(processes, stop_time=60.0, diagnostics_period=0.2, start_paused=True)
    controller = start_controller(processes, 'ismc')
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    probe.wait_sim_time(0.05, timeout=120)

    for argv in (['flm', 'replay', recorded_bag], ['replay', '--ros-args', '-p', f'bag:={recorded_bag}']):
        result = rosutil.run_script(argv[0], *argv[1:], env=ros_domain, timeout=120)
        assert result.returncode == 2, result.stderr
        assert 'Traceback' not in result.stderr, result.stderr
        errors = _error_lines(result.stderr)
        # The refusal is all it says: no summary of the bag before it.
        assert result.stderr.splitlines() == errors and len(errors) == 1, result.stderr
        # (whichever discovery shows first: the plant's /clock publisher or the plant node itself)
        assert re.search(r'the graph on this ROS_DOMAIN_ID is live \(/plant_node (publishes /clock|runs)\)',
                         errors[0]), errors[0]
        assert '--force' in errors[0]

    # Nothing was published: the live loop is still the offline loop, sample for sample.
    probe.wait_sim_time(1.0, timeout=240)
    stamps, states = probe['joint_states'].states(hi=1_000_000_000)
    offline = offline_loop('ismc', len(stamps))
    np.testing.assert_array_equal(stamps, offline['stamps'])
    np.testing.assert_array_equal(states, offline['states'])
    assert all(not name.endswith('/replayed') for _, name, *_ in probe.status_history)
    # The rest needs the live plant's reports, not its loop (which would step to its 60 s on a
    # core for the rest of the test).
    probe.set_paused(True)

    # Forced: it plays, and its reports say they are replayed.
    reports = []
    probe.node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: reports.extend(m.status), 1000)
    # Looping until one of its reports reaches the probe, however long the two take to match
    # under load (a fixed --delay of 2 s, then 5 s, then 10 s was short in CI), then stopped.
    forced = processes.start('flm', 'replay', recorded_bag, '--force', '--topics', '/diagnostics', '--loop')
    # (and one of the live plant's, which the listener, made just now, must have matched too)
    probe.wait(lambda: (any(s.hardware_id.endswith('/replayed') for s in reports)
                        and any(s.name == PLANT_STATUS and s.hardware_id == 'flm_sim' for s in reports))
               or forced.returncode is not None, timeout=120,
               message='no replayed report and live report both reached the probe')
    assert forced.returncode is None, forced.describe()
    forced.send_signal(signal.SIGINT)
    assert forced.wait(timeout=60) == 130, forced.describe()
    replayed = [s for s in reports if s.hardware_id.endswith('/replayed')]
    assert replayed, 'no replayed report reached the probe'
    assert all({kv.key: kv.value for kv in s.values}.get('replayed') == 'true' for s in replayed)
    recorded = {s.name for m in read_bag(recorded_bag).messages if m.topic == '/diagnostics'
                for s in deserialize_message(m.data, DiagnosticArray).status}
    assert {s.name for s in replayed} <= recorded
    # The live plant's reports, under the same name, are told apart by both marks.
    live = [s for s in reports if s.name == PLANT_STATUS and not s.hardware_id.endswith('/replayed')]
    assert live and all(s.hardware_id == 'flm_sim' for s in live)
    assert all('replayed' not in {kv.key for kv in s.values} for s in live)


def test_replay_refuses_a_graph_with_another_clock(ros_context, processes, ros_domain, recorded_bag):
    probe = Probe(ros_context, topics=())
    # Any /clock publisher: here a second replay, forced, looping.
    other = processes.start('replay', *ros_args(bag=str(recorded_bag), force=True, loop=True,
                                                topics=['/clock']))
    probe.wait_publishers('/clock', 1, timeout=60)
    result = rosutil.run_script('flm', 'replay', recorded_bag, env=ros_domain, timeout=120)
    assert result.returncode == 2, result.stderr
    assert 'Traceback' not in result.stderr
    (error,) = result.stderr.splitlines()
    assert 'is live (/replay publishes /clock)' in error
    assert other.running
