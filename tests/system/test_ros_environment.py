"""Layer 3: the console scripts of .venv/bin work as the README says, with no ROS environment set.

Issue 25 item 4: ``.venv/bin/flm run --duration 1`` outside ``make`` ended in ``OSError:
Environment variable 'AMENT_PREFIX_PATH' is not set or empty``. Now every executable puts the
prefix it is installed in on the ament index (:mod:`flm_ros_common.ament_prefix`) and keeps a
sourced install's prefixes. Each test runs the real console scripts with the variable removed (or
set to a fake overlay first) and checks what they did.
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Mapping
from pathlib import Path

import faultkit
import pytest

pytest.importorskip('rclpy')

from flm_bringup import system  # noqa: E402
from flm_bringup.processes import run_environ  # noqa: E402
from flm_bringup.runner import sample_problems  # noqa: E402
from flm_ros_common.ament_prefix import ENV_VAR, MARKER_DIR  # noqa: E402
from flm_tools.analysis import analyze_bag  # noqa: E402
from flm_tools.bag import read_bag  # noqa: E402

pytestmark = [pytest.mark.slow]

#: Wall-clock budget of one flm run on a loaded 2-core machine.
BUDGET = 900
#: What the recorder logs when it cannot read the URDF (its bag then has no flm/rig_markers).
NO_DESCRIPTION = 'the robot description cannot be read'


def _bare(base: Mapping[str, str]) -> dict[str, str]:
    """What ``env -i HOME=$HOME PATH=/usr/bin:/bin`` leaves, plus the suite's own bookkeeping.

    Kept: the test's ROS_HOME (logs in tmp_path), the domain and bag lock folders the suite
    shares with flm run, and OPENBLAS_CORETYPE (the kernels the bit-for-bit tests pin). Gone:
    AMENT_PREFIX_PATH, RMW_IMPLEMENTATION, ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_DOMAIN_ID.
    """
    env = {'HOME': base.get('HOME', '/root'), 'PATH': '/usr/bin:/bin'}
    for name in ('ROS_HOME', 'OPENBLAS_CORETYPE', 'FLM_DOMAIN_LOCK_DIR', 'FLM_BAG_LOCK_DIR'):
        if name in base:
            env[name] = base[name]
    return env


def _without_ament(base: Mapping[str, str], **changes: str) -> dict[str, str]:
    env = {name: value for name, value in base.items() if name != ENV_VAR}
    env.update(changes)
    return env


def test_flm_run_needs_no_ros_environment(processes, ros_domain, tmp_path):
    bag = tmp_path / 'bare.mcap'
    env = _bare(ros_domain)
    assert not {ENV_VAR, 'RMW_IMPLEMENTATION', 'ROS_AUTOMATIC_DISCOVERY_RANGE'} & set(env)
    run = processes.start('flm', 'run', '--duration', '1', '--bag', bag, '--json', env=env)
    assert run.wait(timeout=BUDGET) == 0, run.describe()
    assert 'Traceback' not in run.stderr()
    printed = json.loads(run.stdout())
    assert printed['samples'] == 1000 and printed['mode'] == 'lockstep'
    # The config files came from the index (flm), and so did the recorder's URDF: it drew the
    # rig every 50 ms of sim time, which it cannot without the index (the recorder is a child).
    record = analyze_bag(bag)
    assert record.complete and sample_problems(record, 1.0) == ''
    assert printed['rms_error'] == record.metrics['rms_error']
    drawings = sum(m.topic == '/flm/rig_markers' for m in read_bag(bag).messages)
    assert drawings == 21


def test_the_recorder_reads_the_index_of_its_install_and_a_sourced_overlay_first(processes, ros_domain,
                                                                                  tmp_path):
    alone = processes.start('recorder', '--ros-args', '-p', f'bag:={tmp_path / "alone.mcap"}',
                            env=_without_ament(ros_domain), name='alone')
    alone.wait_for_output('recording to', timeout=120)
    assert alone.stop() == 0, alone.describe()
    assert NO_DESCRIPTION not in alone.stderr(), alone.describe()
    # A sourced overlay first on AMENT_PREFIX_PATH, with our prefix after it: the overlay's
    # flm_description (a marker, no URDF) is the one found, so the prefix was searched, in order.
    overlay = tmp_path / 'overlay'
    (overlay / MARKER_DIR).mkdir(parents=True)
    (overlay / MARKER_DIR / 'flm_description').write_text('')
    (overlay / 'share' / 'flm_description').mkdir()
    env = _without_ament(ros_domain, **{ENV_VAR: os.pathsep.join([str(overlay), sys.prefix])})
    sourced = processes.start('recorder', '--ros-args', '-p', f'bag:={tmp_path / "sourced.mcap"}',
                              env=env, name='sourced')
    sourced.wait_for_output('recording to', timeout=120)
    assert sourced.stop() == 0, sourced.describe()
    assert NO_DESCRIPTION in sourced.stderr()
    assert str(overlay / 'share' / 'flm_description' / 'urdf' / 'flm.urdf') in sourced.stderr()
    for name in ('alone.mcap', 'sourced.mcap'):
        assert read_bag(tmp_path / name).complete


def test_plant_and_controller_nodes_run_their_loop_without_the_index_variable(processes, ros_domain,
                                                                              ros_context):
    probe = faultkit.Probe(ros_context, topics=('joint_states', 'voltage_command'))
    env = _without_ament(ros_domain)
    plant = processes.start('plant_node', *faultkit.ros_args(start_paused=True), env=env)
    controller = processes.start('ismc_node', env=env)
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    probe.wait(lambda: len(probe['voltage_command'].by_stamp) >= 50, timeout=180,
               message=lambda: f'{len(probe["voltage_command"].by_stamp)} of 50 commands\n'
                               + plant.describe() + controller.describe())
    # Lockstep: every command answers a state the plant published, and the loop went on (the
    # newest command may be taken before its state, in the same spin of the probe).
    commands = probe['voltage_command'].stamps()
    states = probe['joint_states']
    assert set(commands[commands <= states.newest]) <= set(states.stamps())
    assert commands[-1] - commands[-50] == 49 * faultkit.PERIOD_NS
    assert controller.stop() == 0, controller.describe()
    assert plant.stop() == 0, plant.describe()
    for process in (plant, controller):
        assert 'Traceback' not in process.stderr(), process.describe()


def test_the_launcher_gives_its_children_the_index():
    ours = os.path.abspath(sys.prefix)
    assert Path(ours, MARKER_DIR, 'flm_bringup').is_file()
    assert run_environ(7, {'PATH': '/usr/bin'})[ENV_VAR] == ours
    # a sourced install stays, after ours; ours already on it: as it was
    assert run_environ(7, {ENV_VAR: '/opt/ros/jazzy'})[ENV_VAR] == os.pathsep.join([ours, '/opt/ros/jazzy'])
    overlay = os.pathsep.join(['/fake', ours])
    assert run_environ(7, {ENV_VAR: overlay})[ENV_VAR] == overlay
