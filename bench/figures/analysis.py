"""Figure 6: ``flm analyze`` of a 10-minute 1 kHz bag against a bare mcap iteration of the same file."""

from __future__ import annotations

import math

from bench.harness import Row, load_average, median
from bench.procs import Processes, python_module, run_json
from bench.synthetic_bag import cached_bag

NAME = 'analysis'
TITLE = 'Analysis, flm analyze of a 10-minute 1 kHz bag'
GOAL = '>= 0.5x bare mcap iteration'
METHOD = ('The bag: `bench/synthetic_bag.py` writes, with `flm_tools.bag.BagWriter`, what the '
          'recorder writes for a 10-minute realtime I-SMC run at 1 kHz with the nodes\' defaults '
          '(600 000 samples on each of the 3 per-sample topics, the state and the sensors with '
          'the applied voltage in their effort and the command, /clock every 10th sample: 1.86 M '
          'messages; no reference or controller internals, which flm analyze recomputes by '
          'replaying the law; latched parameter snapshots, 1 Hz '
          'diagnostics, zstd chunks of 0.75 s); it is cached under `bench/_work/` (gitignored), '
          'so only the first run on a clone writes it (about a minute). Ours: `flm analyze --json '
          'BAG` in its own process (`bench/analysis_driver.py analyze`, timed from the call, after '
          'the interpreter started), its metrics checked against the offline run the bag holds. '
          'Baseline: the plain `mcap` iteration a user would write, `make_reader(f)` + '
          '`iter_messages()`, decoding nothing, in file order (`log_time_order=False`, as we '
          'read; the library\'s default log-time order costs ~2.5x more), in its own process. '
          'One run of ours per figure (about a minute of CPU: five would not fit the suite\'s '
          '15 minutes); the baseline\'s rate is the median of 5 windows of 30 s spread over '
          'the same file (`iter_messages(start_time, end_time)`, which decompresses only the '
          'chunks of the window; the file\'s minutes are alike, so a window\'s rate is the '
          'file\'s), run around ours. Under --quick: a 1-minute bag, 3 windows of 10 s.')


def _run(procs, name: str, *args: str) -> dict:
    return run_json(procs, name, python_module('bench.analysis_driver', *args))


def measure(ctx) -> list[Row]:
    seconds = 60.0 if ctx.quick else 600.0
    window_s = 10.0 if ctx.quick else 30.0
    windows = 3 if ctx.quick else max(5, ctx.repeats)
    load0 = load_average()
    path, info = cached_bag(seconds)
    start_ns, end_ns = info['log_time_span_ns']
    span = end_ns - start_ns
    step = span // windows
    ranges = [(start_ns + i * step, start_ns + i * step + round(window_s * 1e9))
              for i in range(windows)]
    messages = info['messages']
    with Processes(ctx.ros_env(), ctx.scratch / 'analysis') as procs:
        bare = []
        before = (windows + 1) // 2
        for i, (lo, hi) in enumerate(ranges[:before]):
            bare.append(_run(procs, f'bare_{i}', 'bare', str(path), str(lo), str(hi)))
        ours = _run(procs, 'analyze', 'analyze', str(path))
        for i, (lo, hi) in enumerate(ranges[before:], start=before):
            bare.append(_run(procs, f'bare_{i}', 'bare', str(path), str(lo), str(hi)))
    load1 = load_average()
    ctx.cache['analyze'] = {'seconds': seconds, 'samples': ours['samples'], **ours}
    ours_rate = messages / ours['wall']
    bare_rates = [b['messages'] / b['wall'] for b in bare]
    bare_rate = median(bare_rates)
    ratio = ours_rate / bare_rate
    rms_ok = math.isclose(ours['rms_error'], info['metrics']['rms_error'], rel_tol=1e-12)
    print(f"   flm analyze: {ours['wall']:.1f} s ({ours['cpu']:.1f} s CPU) for {messages} "
          f"messages = {ours_rate:.0f} msg/s; bare windows " + ', '.join(f'{r:.0f}' for r in bare_rates)
          + f' msg/s; rms_error as simulated: {rms_ok}', flush=True)
    bare_cpu = median(b['cpu'] / b['messages'] for b in bare) * 1e6
    bound = (f"Ours: {1e6 * ours['wall'] / messages:.1f} us per message of the bag "
             f"({1e6 * ours['cpu'] / messages:.1f} us of CPU), {ours['samples']} samples out, "
             f"rms_error {'equal to' if rms_ok else 'DIFFERENT from'} the simulated run's. "
             'flm_tools.bag.BagReader checks the summary and data-section CRCs (zlib over the '
             'file in 1 MB blocks), then reads the chunks through the summary\'s chunk indexes '
             '(mcap\'s SeekingReader summary, one chunk in memory at a time), parses each '
             'chunk\'s records with mcap\'s StreamReader, skips the topics analysis does not '
             'use without building a BagMessage, and decodes each JointState with one struct '
             'call for a layout it has seen (`JointStateDecoder`, kept: rclpy\'s '
             'deserialize_message costs about 12x more a message) straight into per-topic '
             'arrays; deduplication and alignment by stamp are numpy (`np.unique`, '
             '`searchsorted`) at the end. The bare iteration costs '
             f'{bare_cpu:.1f} us of CPU per message: the same mcap record parsing, plus its '
             'message queue. '
             f"Peak RSS of flm analyze {ours['peak_kib'] / 1024:.0f} MB: see the memory figure. "
             f'Load average {load0:.1f} -> {load1:.1f}.')
    details = {'bag': str(path), 'bag_bytes': info['bytes'], 'messages': messages,
               'samples': info['samples'], 'ours': ours, 'bare_windows': bare,
               'bare_window_s': window_s, 'bare_msg_per_s': bare_rates,
               'ours_wall_s': [ours['wall']], 'ours_cpu_s': [ours['cpu']],
               'rms_error_matches_simulation': rms_ok, 'load_average': [load0, load1]}
    title = TITLE if not ctx.quick else 'Analysis, flm analyze of a 1-minute 1 kHz bag'
    return [Row(title, ours_rate, bare_rate, 'msg/s', ratio, GOAL, ratio >= 0.5 and rms_ok,
                bound, details)]
