"""``rig_starter``: resume a paused rig once it is ready, then exit; what the launch file starts.

    ros2 run flm_bringup rig_starter --controller ismc [--observer] [--no-record] [--timeout 60]

A rig starts with its plant paused (``start_paused``, as :func:`flm_bringup.system.rig_plan` gives
it). This waits until :func:`flm_bringup.system.start_problems` is empty for the rig of
``--controller`` / ``--observer`` / ``--no-record``, the rule ``flm run`` applies before it resumes:
the graph shows every node's endpoints, the recorder holds every node's snapshot and has matched
every per-sample publisher, every node reports its per-sample endpoints matched. It then calls
``flm/pause`` with ``false`` and exits 0, so the launch file starts the same rig, sample 0 in the bag
included, that ``flm run`` does. Every ``--report`` seconds of waiting it says what it still waits
for. When ``--timeout`` passes first it exits 2 with one line naming what is missing (the launch
file then shuts the rig down with that reason).

The rig is the one in the default namespace of this process's ROS domain.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from flm_bringup import system
from flm_bringup.errors import RunError
from flm_bringup.monitor import GraphMonitor
from flm_core.errors import FlmUsageError
from flm_ros_common.startup import check_domain_id
from flm_ros_common.transport import use_loopback_udp

__all__ = ['start_rig', 'main']


def start_rig(monitor: GraphMonitor, rig: tuple[system.RigNode, ...], timeout: float,
              report: float = 5.0, say=None) -> float:
    """Wait until ``monitor`` finds nothing missing for ``rig``, then resume the plant.

    Parameters
    ----------
    monitor : GraphMonitor
        On the rig's domain.
    rig : tuple of RigNode
        :func:`flm_bringup.system.rig`.
    timeout : float
        Seconds to wait at most.
    report : float
        Say what is still missing every ``report`` seconds.
    say : callable, optional
        Where those lines go (default: stderr).

    Returns
    -------
    float
        Seconds it waited.

    Raises
    ------
    RunError
        If the rig is not ready within ``timeout`` (naming what is missing), or the plant does
        not resume.
    """
    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    start = time.monotonic()
    next_report = start + report
    while True:
        monitor.spin(0.05)
        problems = monitor.start_problems(rig)
        now = time.monotonic()
        if not problems:
            break
        if now - start > timeout:
            raise RunError(f'the rig did not come up in {timeout:g} s: still waiting for '
                           + ', '.join(problems))
        if now >= next_report:
            say(f'rig_starter: waiting for {", ".join(problems)}')
            next_report = now + report
        time.sleep(0.05)
    monitor.resume(timeout=max(1.0, timeout - (time.monotonic() - start)))
    return time.monotonic() - start


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='rig_starter', description='resume a paused rig once every node, the recorder and '
                                        'every per-sample match are ready; then exit')
    parser.add_argument('--controller', default='ismc', choices=system.CONTROLLERS,
                        help='the rig\'s law (default ismc)')
    parser.add_argument('--observer', action='store_true',
                        help='the rig has observer_node between plant and controller')
    parser.add_argument('--no-record', dest='record', action='store_false',
                        help='the rig has no recorder (do not wait for one)')
    parser.add_argument('--timeout', type=float, default=60.0, metavar='S',
                        help='give up after this many seconds (default 60)')
    parser.add_argument('--report', type=float, default=5.0, metavar='S',
                        help='say what is missing every S seconds of waiting (default 5)')
    return parser


def main(args=None) -> int:
    """Entry point of ``ros2 run flm_bringup rig_starter``."""
    argv = sys.argv[1:] if args is None else list(args)
    # launch_ros appends --ros-args (node name, parameters) to every Node action.
    if '--ros-args' in argv:
        argv = argv[:argv.index('--ros-args')]
    options = _parser().parse_args(argv)
    monitor = None
    try:
        for name in ('timeout', 'report'):
            value = getattr(options, name)
            if not (math.isfinite(value) and value > 0.0):
                raise FlmUsageError(f'--{name} must be a positive number of seconds, not {value!r}')
        domain = check_domain_id() or 0
        rig = system.rig(options.controller, observer=options.observer, record=options.record)
        use_loopback_udp()
        monitor = GraphMonitor(domain)
        waited = start_rig(monitor, rig, options.timeout, options.report)
        print(f'rig_starter: {", ".join(n.name for n in rig)} ready after {waited:.1f} s; '
              'plant_node resumed', file=sys.stderr, flush=True)
        return 0
    except FlmUsageError as error:
        print(f'rig_starter: error: {error}', file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        if monitor is not None:
            monitor.close()


if __name__ == '__main__':
    sys.exit(main())
