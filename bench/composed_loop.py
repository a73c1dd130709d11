"""Figure 3's in-process composition: PlantNode and IsmcNode in one process, one executor.

    python -m bench.composed_loop            # then commands on stdin, one per line

What the ``composed_loop`` executable runs (flm_bringup/composed.py), driven window by window:
both nodes, unchanged, in one process on one ``HotPathExecutor`` (messages still go through Fast
DDS, rclpy has no intra-process path). Lockstep as in the two-process run; nothing spins between
windows, so the run stands still while the figure measures its baseline.

Commands (answers are one JSON line on stdout):

``window W``
    Spin for ``W`` wall seconds; answer ``sim`` (sim seconds the plant advanced), ``wall`` and
    ``cpu`` seconds of the window.
``profile S``
    The same under :mod:`cProfile` timing CPU (``time.process_time``: on a shared machine wall
    time would count the time others ran); the answer adds ``profile``: the functions with the
    most own CPU time (``tottime``), their call counts and share of the window's CPU, and
    ``groups``: the CPU share of the executor's wait-set machinery, of ``publish`` and of our
    callbacks (cumulative times, so groups may overlap).
``quit``
    Destroy the nodes and exit.
"""

from __future__ import annotations

import cProfile
import json
import pstats
import sys
import time

__all__ = ['main']


def _spin_wall(executor, plant, seconds: float) -> dict:
    start_ns = plant.stamp_ns
    wall, cpu = time.perf_counter(), time.process_time()
    end = wall + seconds
    while time.perf_counter() < end:
        executor.spin_once(timeout_sec=0.1)
    return {'sim': (plant.stamp_ns - start_ns) * 1e-9, 'wall': time.perf_counter() - wall,
            'cpu': time.process_time() - cpu}


def _entities(node) -> dict:
    """What the executor walks for this node on every spin."""
    return {'subscriptions': len(list(node.subscriptions)), 'timers': len(list(node.timers)),
            'services': len(list(node.services)), 'clients': len(list(node.clients)),
            'guards': len(list(node.guards)), 'waitables': len(list(node.waitables))}


#: Profile groups: (label, predicate on (file, line, function)) summed over cumulative time.
_GROUPS = (
    ('executor: _wait_for_ready_callbacks', lambda f, fn: fn == '_wait_for_ready_callbacks'),
    ('hot path: lean wait and callbacks', lambda f, fn: fn == '_wait_hot'),
    ('housekeeping (general wait set)', lambda f, fn: fn == '_housekeeping'),
    ('Publisher.publish', lambda f, fn: fn == 'publish' and f.endswith('publisher.py')),
    ('plant callback _on_command', lambda f, fn: fn == '_on_command'),
    ('controller callback _on_state', lambda f, fn: fn == '_on_state'),
    ('TimeSource clock callback', lambda f, fn: fn == 'clock_callback'),
    ('plant step (FlexibleLinkPlant.step)', lambda f, fn: fn == 'step' and f.endswith('plant.py')),
    ('control law update', lambda f, fn: fn == 'update' and f.endswith('laws.py')),
)


def _where(filename: str, line: int) -> str:
    return '/'.join(filename.split('/')[-2:]) + f':{line}'


def _profile_summary(profiler: cProfile.Profile, cpu: float, top: int = 15) -> dict:
    stats = pstats.Stats(profiler)
    rows = []
    for (filename, line, function), (_, calls, tottime, cumtime, _) in stats.stats.items():
        rows.append((tottime, cumtime, calls, filename, line, function))
    rows.sort(reverse=True)
    profile = [{'function': f'{fn} ({_where(filename, line)})',
                'calls': calls, 'tottime_s': tottime, 'share': tottime / cpu}
               for tottime, _, calls, filename, line, fn in rows[:top]]
    groups = {}
    for label, wanted in _GROUPS:
        # Cumulative time of the outermost matching entries (recursion is not expected here).
        total = sum(cumtime for _, cumtime, _, filename, _, fn in rows if wanted(filename, fn))
        calls = sum(calls for _, _, calls, filename, _, fn in rows if wanted(filename, fn))
        groups[label] = {'share': total / cpu, 'calls': calls,
                         'us_per_call': 1e6 * total / calls if calls else None}
    return {'profile': profile, 'groups': groups}


def main() -> int:
    import rclpy

    from flm_controller.ismc_node import IsmcNode
    from flm_plant.plant_node import PlantNode
    from flm_ros_common.executor import HotPathExecutor

    rclpy.init()
    executor = HotPathExecutor()
    plant = PlantNode()
    controller = IsmcNode()
    executor.add_node(plant)
    executor.add_node(controller)
    try:
        deadline = time.monotonic() + 30.0
        while plant.stamp_ns == 0:  # matched and the first command answered
            if time.monotonic() > deadline:
                print(json.dumps({'error': 'the loop did not start within 30 s'}), flush=True)
                return 1
            executor.spin_once(timeout_sec=0.05)
        print(json.dumps({'ready': True, 'entities': {n.get_name(): _entities(n)
                                                      for n in (plant, controller)}}), flush=True)
        for line in sys.stdin:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == 'quit':
                break
            seconds = float(parts[1])
            if parts[0] == 'window':
                answer = _spin_wall(executor, plant, seconds)
            elif parts[0] == 'profile':
                profiler = cProfile.Profile(time.process_time)
                profiler.enable()
                answer = _spin_wall(executor, plant, seconds)
                profiler.disable()
                answer.update(_profile_summary(profiler, answer['cpu']))
            else:
                answer = {'error': f'unknown command {parts[0]!r}'}
            answer['counters'] = {k: v for k, v in plant.counters().items()
                                  if k in ('stale_commands', 'watchdog_trips', 'late_commands')}
            print(json.dumps(answer), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        for node in (controller, plant):
            executor.remove_node(node)
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
