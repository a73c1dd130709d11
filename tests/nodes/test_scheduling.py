"""realtime_priority: every thread of a loop node's process under SCHED_FIFO, or a clear warning."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

pytest.importorskip('rclpy')

import rosutil  # noqa: E402

from flm_bringup import system  # noqa: E402
from flm_ros_common.scheduling import (  # noqa: E402
    RIG_REALTIME_PRIORITY,
    scheduling_text,
    set_realtime_priority,
)

SCHED_OTHER, SCHED_FIFO = 0, 1


def _policies(pid: int) -> dict[int, tuple[int, int]]:
    """``{tid: (policy, rt_priority)}`` of every thread of ``pid`` (proc(5) stat fields 41, 40)."""
    found = {}
    for tid in os.listdir(f'/proc/{pid}/task'):
        try:
            text = Path(f'/proc/{pid}/task/{tid}/stat').read_text()
        except OSError:
            continue
        fields = text[text.rindex(')') + 2:].split()
        found[int(tid)] = (int(fields[38]), int(fields[37]))
    return found


def _can_use_fifo() -> bool:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return True


def test_priority_zero_changes_nothing_and_the_report_says_so():
    before = os.sched_getscheduler(0)
    assert set_realtime_priority(0) == ''
    assert os.sched_getscheduler(0) == before
    assert scheduling_text(0, '') == 'time-sharing'
    assert scheduling_text(50, '') == 'SCHED_FIFO 50'
    assert scheduling_text(50, 'not permitted').startswith('time-sharing (SCHED_FIFO 50 not permitted')


def test_a_realtime_rig_gives_its_loop_nodes_the_rig_priority_and_a_lockstep_one_does_not():
    for mode, expected in (('realtime', RIG_REALTIME_PRIORITY), ('lockstep', None), (None, None)):
        plan = system.rig_plan('ismc', observer=True, mode=mode)
        given = {start.node.role: start.overrides.get('realtime_priority') for start in plan}
        assert given == {'recorder': None, 'plant': expected, 'observer': expected,
                         'controller': expected}, mode


@pytest.mark.skipif(not _can_use_fifo(), reason='this process may not use SCHED_FIFO here')
def test_every_thread_of_the_plant_runs_under_fifo(processes):
    plant = processes.start('plant_node', '--ros-args', '-p', 'realtime_priority:=7',
                            '-p', 'start_paused:=true')
    plant.wait_for_output(r'plant ready', 60)
    policies = _policies(plant.pid)
    assert len(policies) >= 3, policies  # the Python thread and the middleware's
    assert set(policies.values()) == {(SCHED_FIFO, 7)}, policies
    assert 'realtime_priority' not in plant.output()  # no warning


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which('setpriv') is None or shutil.which('prlimit') is None,
                    reason='needs root to take CAP_SYS_NICE away from a child (setpriv, prlimit)')
def test_without_the_right_the_controller_warns_once_and_runs_on_time_sharing(processes):
    # No CAP_SYS_NICE and an rtprio limit of 0: what a normal user's session has.
    controller = processes.start(
        shutil.which('prlimit'), '--rtprio=0', shutil.which('setpriv'), '--bounding-set=-sys_nice',
        '--inh-caps=-sys_nice', str(rosutil.venv_executable('ismc_node')), '--ros-args', '-p',
        'realtime_priority:=50', name='ismc_node')
    controller.wait_for_output(r'ismc ready', 60)
    output = controller.output()
    assert output.count('realtime_priority 50: not permitted') == 1, output
    assert 'running with the default scheduling' in output
    assert {policy for policy, _ in _policies(controller.pid).values()} == {SCHED_OTHER}
    assert controller.running
