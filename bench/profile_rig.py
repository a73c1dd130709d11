"""Where a recorded lockstep sample's CPU goes: py-spy on the plant, the controller and the recorder.

    python -m bench.profile_rig                  # 10 s unprofiled, then 30 s under py-spy (Python)
    python -m bench.profile_rig --native         # py-spy --native: C frames too (slows the loop)

Starts the rig ``flm run`` starts (recorder, ``plant_node`` in lockstep, ``ismc_node``, as the
per_sample_budget figure does), resumes it, and over a first window counts, per thread of each
process, the CPU (``/proc/<pid>/task/<tid>/stat``) and the scheduler's view
(``/proc/<pid>/task/<tid>/schedstat`` and ``status``: run time, time runnable but waiting for a
core, voluntary and involuntary context switches) per sample. Then ``py-spy record`` samples the
three main threads at once over a second window and each stack is put in one category of
:data:`CATEGORIES` (its deepest Python frame and, with ``--native``, the C frames under it). Without
``--native`` py-spy samples without stopping the processes (``--nonblocking``) and so cannot tell
a thread blocked in a wait from one running: the samples in the wait calls are reported apart,
and the categories are shares of the others. ``--native`` stops each process for every sample,
which slows the loop several times, so fixed-rate costs (timers, housekeeping, the recorder's
batches) weigh more there: it is for splitting ``publish`` into its parts, not for the shares.
Prints a table and one JSON object (``--json``). Needs ``py-spy`` (requirements-dev.txt) and the
right to trace the rig's processes (they are this process's children).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from rclpy import executors as rclpy_executors  # noqa: E402

from bench.figures.closed_loop_realtime import _recorder_reads_all  # noqa: E402
from bench.figures.per_sample_budget import _start_rig  # noqa: E402
from bench.harness import Context, load_average  # noqa: E402
from bench.procs import Processes, python_module  # noqa: E402
from bench.rosmon import Monitor  # noqa: E402
from flm_ros_common import executor as hot_executor  # noqa: E402
from flm_tools.recorder import node as recorder  # noqa: E402

__all__ = ['CATEGORIES', 'category', 'main']

def _frames(function: str, module, needle: str) -> tuple[str, ...]:
    """py-spy's names (``function (package/file.py:line)``) of the lines of ``module``'s source
    that contain ``needle``: found in the installed sources, so they follow their edits."""
    path = Path(module.__file__)
    short = f'{path.parent.name}/{path.name}'
    return tuple(f'{function} ({short}:{number})'
                 for number, line in enumerate(path.read_text().splitlines(), 1) if needle in line)


#: The deepest Python frames of a thread sitting in a wait (or the recorder's batching sleep).
WAIT_CALLS = (_frames('HotPathExecutor._wait_hot', hot_executor, 'lean.wait(')
              + _frames('Executor._wait_for_ready_callbacks', rclpy_executors, 'wait_set.wait(')
              + _frames('main', recorder, 'time.sleep(_BATCH_PERIOD)'))
#: The lines that take a message (HotPathExecutor._take, the recorder's drain).
_TAKES = (_frames('HotPathExecutor._take', hot_executor, 'take_message(')
          + _frames('Recorder.drain', recorder, 'take_message(') + ('_take_subscription',))
#: Python frames of the executors' wait-set building and readiness checks.
_WAITSET = ('_wait_hot', '_wait_for_ready_callbacks', 'can_execute', 'add_to_wait_set',
            'get_num_entities', 'NumberOfEntities', '_housekeeping', 'spin_once', 'Service.handle',
            'Context.ok', 'is_ready', 'WaitSet', 'Timer.handle', 'Client.handle',
            'Subscription.handle', 'GuardCondition', 'EventHandler', 'ExitStack', 'Waitable')
_BLOCKING = re.compile(r'^(0x[0-9a-f]+ \(libc\.so\.6\)|clock_nanosleep|pthread_cond_(timed)?wait|'
                       r'__futex|poll|epoll_wait|select|nanosleep)')
_DDS_WRITE = ('sendto', 'eprosima', 'fastrtps', 'fastdds', 'pthread_cond_signal', 'setsockopt',
              'rmw_publish', 'rcl_publish')
#: Every category a stack can fall in, in report order.
CATEGORIES = (
    'publish (rclpy Publisher.publish, whole call)',
    'publish: message -> C struct (convert_from_py)',
    'publish: CDR serialisation',
    'publish: DDS write (history, send to each reader)',
    'publish: other (rclpy/rmw)',
    'take: deserialise (CDR -> Python message)',
    'take: DDS (rmw take, copy)',
    'executor: wait set, readiness (CPU)',
    'recorder: mcap write',
    'recorder: (de)serialise (live copies, stamps)',
    'message building (rosidl Python)',
    'our Python: core (law, ZOH step)',
    'our Python: node plumbing',
    'rclpy other (timers, time, logging)',
    'other',
)


def category(frames: list[str], native: bool) -> str:
    """The category of one py-spy stack (root first); ``'wait'`` or ``'idle'`` for a thread in
    a wait call (``'idle'`` only when native frames show it blocked)."""
    stack = ';'.join(frames)
    leaf = frames[-1].strip()
    python = [f.strip() for f in frames if '.py:' in f]
    deepest = python[-1] if python else ''
    if native:
        waiting = any(k in deepest for k in _WAITSET) or '__rmw_wait' in stack or 'rcl_wait' in stack
        if 'clock_nanosleep' in leaf or (waiting and _BLOCKING.match(leaf)):
            return 'idle'
    elif deepest in WAIT_CALLS:
        return 'wait'
    if 'Publisher.publish (rclpy/publisher.py' in stack:
        if not native:
            return CATEGORIES[0]
        if 'convert_from_py' in stack:
            return 'publish: message -> C struct (convert_from_py)'
        if 'fastcdr' in stack.lower() or 'serialize' in stack.lower():
            return 'publish: CDR serialisation'
        if any(k in stack for k in _DDS_WRITE):
            return 'publish: DDS write (history, send to each reader)'
        return 'publish: other (rclpy/rmw)'
    if any(k in deepest for k in _TAKES):
        if 'convert_to_py' in stack or 'deserialize' in stack.lower():
            return 'take: deserialise (CDR -> Python message)'
        return 'take: DDS (rmw take, copy)'
    if any(k in deepest for k in _WAITSET) or 'rclpy/executors.py' in deepest:
        return 'executor: wait set, readiness (CPU)'
    for key, name in (('mcap/', 'recorder: mcap write'),
                      ('serialization.py', 'recorder: (de)serialise (live copies, stamps)')):
        if key in deepest:
            return name
    if re.search(r'msg/_[a-z_0-9]+\.py', deepest):
        return 'message building (rosidl Python)'
    if 'flm_core/' in deepest:
        return 'our Python: core (law, ZOH step)'
    if 'flm_' in deepest:
        return 'our Python: node plumbing'
    if 'rclpy/' in deepest:
        return 'rclpy other (timers, time, logging)'
    return 'other'


def _threads(pid: int) -> dict:
    """Per thread (``name`` or ``name(main)``): CPU s, run ns, runnable-wait ns, switches."""
    out = {}
    tck = os.sysconf('SC_CLK_TCK')
    for tid in os.listdir(f'/proc/{pid}/task'):
        base = f'/proc/{pid}/task/{tid}'
        try:
            stat = Path(f'{base}/stat').read_text().rsplit(')', 1)[1].split()
            run, queued, _ = map(int, Path(f'{base}/schedstat').read_text().split())
            status = Path(f'{base}/status').read_text()
            name = Path(f'{base}/comm').read_text().strip()
        except (OSError, ValueError):
            continue
        switches = [int(status.split(f'\n{key}:')[1].split()[0])
                    for key in ('voluntary_ctxt_switches', 'nonvoluntary_ctxt_switches')]
        key = name + ('(main)' if int(tid) == pid else f'[{tid}]')
        out[key] = [(int(stat[11]) + int(stat[12])) / tck, run, queued, *switches]
    return out


def _per_sample(before: dict, after: dict, samples: float) -> dict:
    rows = {}
    for key, end in after.items():
        start = before.get(key)
        if start is None or end[1] == start[1]:
            continue
        cpu, run, queued, vol, invol = (e - s for e, s in zip(end, start))
        rows[re.sub(r'\[\d+\]$', '', key)] = {
            'cpu_us': 1e6 * cpu / samples, 'run_us': run / 1e3 / samples,
            'runnable_wait_us': queued / 1e3 / samples, 'voluntary_switches': vol / samples,
            'involuntary_switches': invol / samples}
    return rows


def _profile(stacks: Path, native: bool) -> dict:
    counts = Counter()
    for line in stacks.read_text().splitlines():
        stack, _, n = line.rpartition(' ')
        counts[category(stack.split(';'), native)] += int(n)
    off = counts.pop('wait', 0) + counts.pop('idle', 0)
    busy = sum(counts.values())
    return {'samples_in_wait': off, 'samples_busy': busy,
            'shares': {k: counts[k] / busy for k in CATEGORIES if counts.get(k)}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=30.0, help='profiled window (s)')
    parser.add_argument('--native', action='store_true', help='py-spy --native (stops the rig)')
    parser.add_argument('--json', type=Path, help='also write the result here')
    args = parser.parse_args(argv)
    spy = shutil.which('py-spy') or str(Path(sys.executable).with_name('py-spy'))
    if not Path(spy).exists():
        print('profile_rig: error: py-spy is not installed (pip install -r requirements-dev.txt)',
              file=sys.stderr)
        return 2
    ctx = Context()
    env = ctx.ros_env()
    result = {}
    try:
        with Processes(env, ctx.scratch / 'profile_rig') as procs:
            rig = _start_rig(procs, 'lockstep', ctx.scratch / 'profile_rig.mcap')
            rig['ismc'] = procs.start('ismc', python_module('flm_controller.ismc_node'))
            monitor = Monitor(env, name='bench_profile_rig')
            try:
                monitor.wait_loop_ready(90.0)
                monitor.spin_until(lambda: _recorder_reads_all(monitor), 60.0,
                                   "the recorder did not read the plant's tap")
                monitor.set_paused(False)
                monitor.spin_for(1.5)
                load0 = load_average()
                _, _, r0 = monitor.latest()
                before = {k: _threads(p.pid) for k, p in rig.items()}
                monitor.spin_for(10.0)
                _, _, r1 = monitor.latest()
                after = {k: _threads(p.pid) for k, p in rig.items()}
                samples = (float(r1['sim_time']) - float(r0['sim_time'])) * 1000.0
                spies = {k: subprocess.Popen(
                    [spy, 'record', '--pid', str(p.pid), '--duration', f'{args.seconds:.0f}',
                     '--rate', '100' if args.native else '250', '--format', 'raw',
                     '--output', str(ctx.scratch / f'{k}.txt'),
                     *(['--native'] if args.native else ['--nonblocking'])],
                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE) for k, p in rig.items()}
                _, _, p0 = monitor.latest()
                monitor.spin_for(args.seconds)
                _, _, p1 = monitor.latest()
                for name, spy_proc in spies.items():
                    if spy_proc.wait(60.0) != 0:
                        raise RuntimeError(f'py-spy on {name}: {spy_proc.stderr.read().decode()}')
                monitor.set_paused(True)
            finally:
                monitor.close()
            result = {'samples_per_s': samples / 10.0, 'load_average': [load0, load_average()],
                      'profiled_samples_per_s': (float(p1['sim_time']) - float(p0['sim_time']))
                      * 1000.0 / args.seconds, 'native': args.native, 'processes': {}}
            for name in rig:
                result['processes'][name] = {
                    'threads': _per_sample(before[name], after[name], samples),
                    **_profile(ctx.scratch / f'{name}.txt', args.native)}
    finally:
        ctx.close()
    _print(result)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + '\n')
    return 0


def _print(result: dict) -> None:
    print(f"{result['samples_per_s']:.0f} samples/s unprofiled, "
          f"{result['profiled_samples_per_s']:.0f} under py-spy; load average "
          f"{result['load_average'][0]:.1f} -> {result['load_average'][1]:.1f}")
    for name, proc in result['processes'].items():
        print(f'== {name}: per sample, by thread (CPU, runnable but waiting, switches vol/invol)')
        for thread, t in proc['threads'].items():
            print(f"   {thread:<18}{t['cpu_us']:6.0f} us  {t['runnable_wait_us']:6.0f} us  "
                  f"{t['voluntary_switches']:5.1f} / {t['involuntary_switches']:4.1f}")
        print(f"   py-spy: {proc['samples_busy']} samples busy, {proc['samples_in_wait']} in "
              'the wait call')
        for key, share in proc['shares'].items():
            print(f'   {key:<52}{100 * share:5.1f} %')


if __name__ == '__main__':
    sys.exit(main())
