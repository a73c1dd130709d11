"""One way to start a rig: the launch file's plan (system.rig_plan + rig_starter) and flm run.

``ros2 launch flm_bringup flm.launch.py`` starts every entry of :func:`flm_bringup.system.rig_plan`
as a node with the entry's parameter files and overrides (launch_ros writes the overrides into a
params file of its own, after the others) and ``rig_starter``, which resumes the paused plant once
:func:`flm_bringup.system.start_problems` is empty. launch_ros is not installable here, so this
starts exactly those processes by hand, as launch_ros would, and checks the bag against
``flm run``'s for the same case, sample for sample; and that rig_starter fails fast, naming what
is missing, when a node never comes up. The tests' own rig start (:class:`rosutil.RigReadiness`)
fails as fast: at once when a node of the rig exits, naming what is missing on a timeout.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
import rosutil
import yaml
from faultkit import Probe

from flm_bringup import executables, system
from flm_tools.analysis import analyze_bag
from flm_tools.recorder_status import RecorderStatus

pytestmark = pytest.mark.slow


def _launch_argv(start: system.NodeStart, tmp_path) -> list[str]:
    """The command line launch_ros gives a Node(parameters=[*files, overrides]) of the plan."""
    overrides = tmp_path / f'{start.node.name}_launch_params.yaml'
    overrides.write_text(yaml.safe_dump({'/**': {'ros__parameters': start.overrides}}))
    argv = [*executables.find_executable(start.node.executable), '--ros-args', '-r',
            f'__node:={start.node.name}']
    for path in (*start.files, overrides):
        argv += ['--params-file', str(path)]
    return argv


def test_the_launch_plan_and_flm_run_record_the_same_run(ros_context, processes, ros_domain, tmp_path):
    duration = 1.0
    bag = tmp_path / 'launched.mcap'
    plan = system.rig_plan('csmc', bag=bag, duration=duration, disturbance=True)
    assert [start.node.executable for start in plan] == ['recorder', 'plant_node', 'csmc_node']
    assert plan[1].overrides == {'stop_time': 1.0, 'start_paused': True, 'disturbance.enabled': True,
                                 'sample_tap': True}
    assert plan[0].overrides == {'bag': str(bag), 'sample_tap': True}
    probe = Probe(ros_context, topics=())
    started = {start.node.name: processes.start(*_launch_argv(start, tmp_path), name=start.node.name)
               for start in plan}
    starter = processes.start('rig_starter', '--controller', 'csmc', '--timeout', '120')
    assert starter.wait(timeout=180) == 0, starter.describe()
    assert 'plant_node resumed' in starter.stderr()
    expected = system.run_samples(duration, 1000.0, lockstep=True)

    def lacking(values):
        return system.recorder_shortfall(RecorderStatus.from_values(values), expected,
                                         {'/plant_node: plant': duration - 0.5e-3})

    probe.wait(lambda: any(not lacking(h[4]) for h in probe.status_history if h[1] == 'recorder: bag'),
               timeout=120, message='the launched rig\'s bag never held the run')
    recorder = started['recorder']
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0, recorder.describe()

    ran = tmp_path / 'ran.mcap'
    result = rosutil.run_script('flm', 'run', '--controller', 'csmc', '--disturbance', '--duration',
                                str(duration), '--bag', ran, env=ros_domain, timeout=300)
    assert result.returncode == 0, result.stderr
    launched, run = analyze_bag(bag), analyze_bag(ran)
    assert launched.missing_samples == 0 and run.missing_samples == 0
    assert launched.time[0] == 0.0 and len(launched.time) == len(run.time) == 1000
    np.testing.assert_array_equal(launched.time, run.time)
    np.testing.assert_array_equal(launched.states, run.states)
    np.testing.assert_array_equal(launched.voltage, run.voltage)


def test_rig_starter_names_what_never_came_up(processes, tmp_path):
    # a plant and no controller: the plant is up, the controller's endpoints never are
    processes.start('plant_node', '--ros-args', '-p', 'start_paused:=true')
    starter = processes.start('rig_starter', '--controller', 'ismc', '--no-record', '--timeout', '3',
                              '--report', '1')
    assert starter.wait(timeout=60) == 2, starter.describe()
    lines = starter.stderr().strip().splitlines()
    assert lines[-1].startswith('rig_starter: error: the rig did not come up in 3 s: still waiting '
                                'for '), lines
    assert 'ismc_node subscribing to /flm/joint_states' in lines[-1], lines
    assert 'ismc_node publishing /flm/voltage_command' in lines[-1], lines
    assert any(line.startswith('rig_starter: waiting for ') for line in lines[:-1]), lines


@pytest.mark.parametrize('args, message', [
    (['--controller', 'pid'], "invalid choice: 'pid'"),
    (['--timeout', '0'], '--timeout must be a positive number of seconds, not 0.0'),
    (['--report', 'nan'], '--report must be a positive number of seconds, not nan'),
], ids=['controller', 'timeout', 'report'])
def test_rig_starter_refuses_bad_options(args, message):
    result = rosutil.run_script('rig_starter', *args, timeout=60)
    assert result.returncode == 2, result
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith('rig_starter: error: ') and message in last, result.stderr


def test_the_tests_rig_start_stops_at_once_when_a_node_of_the_rig_exits(ros_context, processes):
    # The suite's rig start (rosutil.RigReadiness, the launcher's rule): a controller refused at
    # start-up ends the wait with its own error, not a 120 s timeout; so does every later wait.
    probe = Probe(ros_context, topics=('joint_states',))
    plant = processes.start('plant_node', '--ros-args', '-p', 'start_paused:=true')
    controller = processes.start('ismc_node', '--ros-args', '-p', 'switching_gain:=-1.0')
    with pytest.raises(rosutil.ProcessExitedError) as raised:
        probe.start_rig(system.rig('ismc', record=False), [plant, controller], timeout=120)
    assert controller.returncode == 2 and plant.running
    message = str(raised.value)
    assert message.startswith('ismc_node exited (status 2) while the test waited on it:'), message
    assert "'switching_gain'" in message and '[0, 10000]' in message, message
    with pytest.raises(rosutil.ProcessExitedError, match='ismc_node exited'):
        probe.wait_sim_time(1.0, timeout=120)


def test_the_tests_rig_start_names_what_never_came_up(ros_context, processes):
    probe = Probe(ros_context, topics=('joint_states',))
    plant = processes.start('plant_node', '--ros-args', '-p', 'start_paused:=true')
    rig = system.rig('ismc', record=False)
    # The plant is up (every endpoint on the graph), the controller never.
    probe.wait(lambda: not system.graph_problems(rig[:1], probe.node), timeout=60)
    with pytest.raises(rosutil.SpinTimeoutError) as raised:
        probe.start_rig(rig, [plant], timeout=3)
    message = str(raised.value)
    assert message.startswith('rig_ready still false after 3 s: the rig did not come up: still '
                              'waiting for '), message
    assert 'ismc_node subscribing to /flm/joint_states' in message, message
    assert 'plant_node publishing' not in message, message
    # A node the test stops itself is no failure of a later wait.
    assert plant.stop() == 0, plant.describe()
    ros_context.spin_for(0.2)


def test_rig_starter_stops_at_once_on_a_plant_that_will_never_tap(processes, tmp_path):
    """A recorded rig started by hand with the recorder on the plant's tap but the plant without
    it (``sample_tap`` false, its default): the plant's own report says it has no tap, so the
    recorder would never get a sample; rig_starter says so in one line and exits 2 at once, not
    after its --timeout, and leaves the nodes running."""
    recorder = processes.start('recorder', '--ros-args', '-p', f'bag:={tmp_path / "never.mcap"}',
                               '-p', 'sample_tap:=true')
    plant = processes.start('plant_node', '--ros-args', '-p', 'start_paused:=true')
    controller = processes.start('ismc_node')
    starter = processes.start('rig_starter', '--timeout', '300')
    assert starter.wait(timeout=120) == 2, starter.describe()
    lines = [line for line in starter.stderr().splitlines() if line.startswith('rig_starter: error:')]
    assert len(lines) == 1 and 'Traceback' not in starter.stderr(), starter.describe()
    assert 'plant_node runs with sample_tap false' in lines[0]
    assert all(p.running for p in (recorder, plant, controller))
