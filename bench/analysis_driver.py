"""The timed processes of figures 6 and 7: ``flm analyze`` of a bag, its baselines.

    python -m bench.analysis_driver analyze BAG              # flm analyze --json BAG
    python -m bench.analysis_driver bare BAG [START END]     # make_reader + iter_messages
    python -m bench.analysis_driver arrays SAMPLES           # imports + the returned arrays only

Each prints one JSON line: ``wall`` and ``cpu`` seconds of the measured call (after the
interpreter started), ``messages`` it went through, and ``peak_kib``, the process's peak resident
set size (``VmHWM``: unlike ``ru_maxrss`` it does not start from the size of the process that
forked this one). Running each in its own process gives every one its own peak.

``bare`` is the plain ``mcap`` iteration a user would write, decoding nothing: file order
(``log_time_order=False``, as ``flm analyze`` reads; the library's default log-time order costs
about 2.5 times as much); ``START END`` (ns) restrict it to the chunks of that log-time range.
``arrays`` imports what ``flm analyze`` imports and fills arrays of the size ``analyze_bag``
returns: the memory an analyzer that kept nothing else would need.
"""

from __future__ import annotations

import contextlib
import io
import json
import resource
import sys
import time

__all__ = ['main']


def _peak_kib() -> int:
    with open('/proc/self/status') as stream:
        for line in stream:
            if line.startswith('VmHWM:'):
                return int(line.split()[1])
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # not Linux: the best we have


def _analyze(bag: str) -> dict:
    from flm_tools import cli

    out = io.StringIO()
    wall, cpu = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(out):
        code = cli.main(['analyze', '--json', bag])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    if code != 0:
        return {'error': f'flm analyze exited {code}'}
    run = json.loads(out.getvalue())['runs'][0]
    return {'wall': wall, 'cpu': cpu, 'samples': run['samples'], 'rms_error': run['rms_error'],
            'counters': run['counters']}


def _bare(bag: str, start: int | None, end: int | None) -> dict:
    from mcap.reader import make_reader

    wall, cpu = time.perf_counter(), time.process_time()
    count = 0
    with open(bag, 'rb') as stream:
        for _ in make_reader(stream).iter_messages(start_time=start, end_time=end,
                                                   log_time_order=False):
            count += 1
    return {'wall': time.perf_counter() - wall, 'cpu': time.process_time() - cpu,
            'messages': count}


def _arrays(samples: int) -> dict:
    import numpy as np

    import flm_tools.analysis  # noqa: F401  (what flm analyze imports)
    import flm_tools.commands.analyze  # noqa: F401

    wall, cpu = time.perf_counter(), time.process_time()
    # time, voltage, command, error, sliding; states (N x 4); reference (N x 3): touched pages.
    arrays = [np.ones(samples) for _ in range(5)] + [np.ones((samples, 4)), np.ones((samples, 3))]
    nbytes = sum(a.nbytes for a in arrays)
    return {'wall': time.perf_counter() - wall, 'cpu': time.process_time() - cpu,
            'array_bytes': nbytes}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    mode = argv[0]
    if mode == 'analyze':
        answer = _analyze(argv[1])
    elif mode == 'bare':
        start = int(argv[2]) if len(argv) > 2 else None
        end = int(argv[3]) if len(argv) > 3 else None
        answer = _bare(argv[1], start, end)
    elif mode == 'arrays':
        answer = _arrays(int(argv[1]))
    else:
        print(f'unknown mode {mode!r}', file=sys.stderr)
        return 2
    answer['peak_kib'] = _peak_kib()
    print(json.dumps(answer), flush=True)
    return 0 if 'error' not in answer else 1


if __name__ == '__main__':
    sys.exit(main())
