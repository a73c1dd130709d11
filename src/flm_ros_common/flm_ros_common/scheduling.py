"""Real-time scheduling of a node's process: ``SCHED_FIFO`` for every thread, as a rig needs.

A loop node on the default time-sharing policy waits for a core behind every other process of the
machine: on the 2-core machine of issue 24, the 1 kHz plant with its controller and the recorder
lost 15-22 % of its deadlines (late or missing commands) with the machine otherwise idle, and
1.5-4 % once the plant's and the controller's processes ran under ``SCHED_FIFO`` priority 20,
the recorder staying on the time-sharing policy (``per_sample_budget --quick``, 2026-12-23, load
1-4, three 3 s windows each). A rig that stands in for hardware runs its loop as a real-time
controller does (ros2_control's controller manager: ``SCHED_FIFO`` priority 50 on its update
thread): ``realtime_priority`` gives every thread of the process, the middleware's receive and
event threads included, that priority. Linux keeps 5 % of each second for other processes
(``sched_rt_runtime_us``), so a loop that spins cannot lock the machine.

``flm run --mode realtime`` and the launch file with ``mode:=realtime`` give the plant, the observer
and the controller :data:`RIG_REALTIME_PRIORITY` (:func:`flm_bringup.system.rig_plan`); lockstep
runs keep the time-sharing policy, where the recorder must share the cores to keep up.

Without the right (root, ``CAP_SYS_NICE``, or an ``rtprio`` limit such as ``@realtime - rtprio 98``
in ``/etc/security/limits.conf``) the node runs on as it would have, says so once in its log and
reports ``scheduling`` on ``/diagnostics``.
"""

from __future__ import annotations

import os

from flm_core.parameters import ParameterSpec

__all__ = ['REALTIME_PRIORITY_SPEC', 'RIG_REALTIME_PRIORITY', 'set_realtime_priority',
           'scheduling_text', 'apply_realtime_priority']

#: The priority a real-time rig's loop nodes get (ros2_control's default thread_priority).
RIG_REALTIME_PRIORITY = 50

#: The parameter every loop node declares.
REALTIME_PRIORITY_SPEC = ParameterSpec(
    'realtime_priority', 0, 'SCHED_FIFO priority (1-98) for every thread of the node\'s process, '
    'set at start-up; 0 = the default time-sharing policy (flm run --mode realtime gives '
    f'{RIG_REALTIME_PRIORITY})', 0, 98, read_only=True)


def set_realtime_priority(priority: int, pid: int | None = None) -> str:
    """Put every thread of process ``pid`` (default: this one) under ``SCHED_FIFO`` ``priority``.

    Call it once the node exists: the middleware's threads are created with the node, and a thread
    started later would keep the policy of the thread that starts it only if that one has it.

    Parameters
    ----------
    priority : int
        1-98; 0 leaves the scheduling as it is.
    pid : int, optional
        The process; default this one.

    Returns
    -------
    str
        ``''`` when done (or nothing asked), else why not, in one phrase.
    """
    if priority <= 0:
        return ''
    if not hasattr(os, 'SCHED_FIFO'):
        return 'SCHED_FIFO is not available on this system'
    task_dir = f"/proc/{pid if pid is not None else 'self'}/task"
    try:
        tids = [int(tid) for tid in os.listdir(task_dir)]
    except OSError as error:
        return f'cannot list the threads in {task_dir}: {error.strerror}'
    param = os.sched_param(priority)
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
        except ProcessLookupError:
            continue  # the thread ended meanwhile
        except PermissionError:
            return ('not permitted (needs root, CAP_SYS_NICE or an rtprio limit of at least '
                    f'{priority}, e.g. "@realtime - rtprio 98" in /etc/security/limits.conf)')
        except OSError as error:
            return f'refused by the system: {error.strerror}'
    return ''


def scheduling_text(priority: int, problem: str) -> str:
    """What a node reports as ``scheduling`` on /diagnostics."""
    if priority <= 0:
        return 'time-sharing'
    if problem:
        return f'time-sharing (SCHED_FIFO {priority} {problem})'
    return f'SCHED_FIFO {priority}'


def apply_realtime_priority(node, priority: int) -> str:
    """A node's ``realtime_priority`` applied to its process (:func:`set_realtime_priority`), a
    refusal logged once as a warning; returns the ``scheduling`` text it reports.

    Parameters
    ----------
    node : rclpy.node.Node
        The node, built (its middleware threads exist).
    priority : int
        Its ``realtime_priority``.
    """
    problem = set_realtime_priority(priority)
    if problem:
        node.get_logger().warning(f'realtime_priority {priority}: {problem}; running with the '
                                  'default scheduling, deadlines may be missed under load')
    return scheduling_text(priority, problem)
