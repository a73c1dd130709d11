"""Figure 5: the recorder, sustained rate without drops, and bag writing against a bare mcap Writer."""

from __future__ import annotations

import json
import math
from collections import Counter

from bench.harness import Row, interleaved, load_average, median
from bench.procs import Processes, python_module

NAME = 'recorder'
TITLE = 'Recorder'
GOAL_WRITE = '>= 0.8x bare mcap Writer'
GOAL_RATE = 'no drops at 7 k msg/s (over twice the graph at 1 kHz)'
METHOD = ('Drops: the `recorder` executable (defaults: zstd, 4 MB chunks, subscriptions of depth '
          '10000) records `bench/loadgen.py`, a separate process publishing the per-sample '
          'topics of the graph with the nodes\' defaults (TOPIC_SPECS: flm/joint_states and '
          'flm/measured_joint_states with the applied voltage in their effort, '
          'flm/voltage_command, and /clock every 10th sample: 3.1 messages a sample; the '
          'nodes\' shapes and QoS) in steps of increasing sample rate, 3 s each (1.5 s under '
          '--quick), 1 s apart; '
          'the bag is then read back and every published message of every step looked for by '
          'topic and stamp. Ramp run once (each step is thousands of samples; its verdict is a '
          'count, not a timing). Write throughput: the per-sample messages of a 20 s run (5 s '
          'under --quick) of the synthetic bag\'s content (`bench/synthetic_bag.py`), '
          'serialized once, written by `flm_tools.bag.BagWriter` (`add_topic` + `write`, what '
          'the recorder calls) and by `mcap.writer.Writer` (`register_schema`, '
          '`register_channel`, `add_message`) with the same chunk size (4 MB) and zstd, each '
          'into a new file, close included; interleaved repeats.')


def _ramp(ctx, env, rates: list[float], seconds: float):
    scratch = ctx.scratch / 'recorder'
    bag = scratch / 'ramp.mcap'
    with Processes(env, scratch) as procs:
        recorder = procs.start('recorder', python_module(
            'flm_tools.recorder', '--ros-args', '-p', f'bag:={bag}'))
        gen = procs.start('loadgen', python_module(
            'bench.loadgen', '--rates', ','.join(f'{r:g}' for r in rates), '--seconds',
            f'{seconds:g}'), stdout_pipe=True)
        steps = []
        for line in gen.popen.stdout:
            answer = json.loads(line)
            if 'error' in answer:
                raise RuntimeError(f"loadgen: {answer['error']}")
            if 'step' in answer:
                steps.append(answer)
                print(f"   offered {answer['offered']:.0f} msg/s ({answer['rate']:g} samples/s "
                      f"asked, {answer['samples']} samples)", flush=True)
        if not gen.wait(30.0):
            raise RuntimeError('loadgen did not finish')
        if gen.returncode != 0:
            raise RuntimeError(f'loadgen exited {gen.returncode}: {gen.output()}')
        recorder.stop(grace=15.0)
        if recorder.returncode != 0:
            raise RuntimeError(f'recorder exited {recorder.returncode}: {recorder.output()}')
    return steps, _count(bag), recorder


def _count(bag):
    """``{(step, topic): messages}`` of the loadgen's stamps, and the recorder's summary."""
    from bench.loadgen import STEP_STAMP_S
    from flm_tools.bag import BagReader, stamp_from_cdr

    reader = BagReader(bag)
    counts = Counter()
    distinct = {}
    for message in reader.messages():
        stamp = stamp_from_cdr(message.data)
        if stamp is None:
            continue
        step = stamp // (STEP_STAMP_S * 1_000_000_000) - 1
        if step < 0:
            continue
        counts[(step, message.topic)] += 1
        distinct.setdefault((step, message.topic), set()).add(stamp)
    summary = dict(next((v for n, v in reader.metadata if n == 'flm_recorder_summary'), {}))
    return counts, {k: len(v) for k, v in distinct.items()}, summary


def _writers(ctx):
    from mcap.writer import CompressionType, Writer

    from bench.synthetic_bag import PER_SAMPLE_TOPICS, per_sample_messages, run_result
    from flm_tools.bag import BagWriter, message_definition, type_description_hash

    result = run_result(5.0 if ctx.quick else 20.0)
    messages = list(per_sample_messages(result))
    payload = sum(len(m[2]) for m in messages)
    qos = [{'history': 'keep_last', 'depth': 1000, 'reliability': 'reliable'}]
    definitions = {t: message_definition(t) for _, t in PER_SAMPLE_TOPICS}
    directory = ctx.scratch / 'recorder' / 'writers'
    directory.mkdir(parents=True, exist_ok=True)
    counter = [0]

    def fresh(name):
        counter[0] += 1
        path = directory / f'{name}_{counter[0]}.mcap'
        return path

    def ours():
        path = fresh('ours')
        writer = BagWriter(path, chunk_size=4 << 20, compression='zstd')
        channels = [writer.add_topic(topic, type_name, qos) for topic, type_name in PER_SAMPLE_TOPICS]
        write = writer.write
        for index, log, data, seq in messages:
            write(channels[index], log, log - 30_000, data, seq)
        writer.close()
        size = path.stat().st_size
        path.unlink()
        return size

    def bare():
        path = fresh('bare')
        with open(path, 'wb') as stream:
            writer = Writer(stream, chunk_size=4 << 20, compression=CompressionType.ZSTD)
            writer.start(profile='ros2', library='bench')
            schemas = {}
            channels = []
            for topic, type_name in PER_SAMPLE_TOPICS:
                if type_name not in schemas:
                    schemas[type_name] = writer.register_schema(
                        type_name, 'ros2msg', definitions[type_name].encode())
                channels.append(writer.register_channel(
                    topic, 'cdr', schemas[type_name],
                    {'offered_qos_profiles': '', 'topic_type_hash': type_description_hash(type_name)}))
            add = writer.add_message
            for index, log, data, seq in messages:
                add(channels[index], log, data, log - 30_000, seq)
            writer.finish()
        size = path.stat().st_size
        path.unlink()
        return size

    mine, theirs = interleaved(ctx.repeats, ours, bare)
    n = len(messages)
    return {'messages': n, 'payload_bytes': payload,
            'ours_msg_per_s': [n / t.wall for t in mine], 'bare_msg_per_s': [n / t.wall for t in theirs],
            'ours_wall_s': [t.wall for t in mine], 'ours_cpu_s': [t.cpu for t in mine],
            'bare_wall_s': [t.wall for t in theirs], 'bare_cpu_s': [t.cpu for t in theirs],
            'cpu_ratios': [b.cpu / a.cpu for a, b in zip(mine, theirs)],
            'ours_bytes': mine[0].value, 'bare_bytes': theirs[0].value,
            'ratios': [b.wall / a.wall for a, b in zip(mine, theirs)]}


def _rate_met(table: list[dict]) -> bool | None:
    """Met if a step asked for >= 7 k msg/s, got 95 % of it offered and lost nothing (nor did any
    step before it); not met if a loss came at or below 7 k msg/s; else unknown (the generator
    never offered 7 k msg/s)."""
    for step in table:
        if step['missing']:
            return False if step['offered'] <= 7350.0 else None
        asked = step['rate'] * step['per_sample']
        if asked >= 7000.0 and step['offered'] >= 0.95 * asked:
            return True
    return None


def measure(ctx) -> list[Row]:
    from flm_ros_common.interface import DATA_QOS_DEPTH

    # (--quick: a step past 7 k msg/s too, 3.1 messages a sample)
    rates = [500.0, 2500.0] if ctx.quick else [500.0, 1000.0, 2000.0, 4000.0, 8000.0]
    seconds = 1.5 if ctx.quick else 3.0
    env = ctx.ros_env()
    load0 = load_average()
    steps, (counts, distinct, summary), recorder = _ramp(ctx, env, rates, seconds)
    ctx.cache['recorder_ramp_peak_kib'] = recorder.peak_kib
    table = []
    sustained = 0.0
    all_clean = True
    for step in steps:
        i = step['step']
        # each topic's messages of the step, /clock's every clock_decimation samples
        missing = sum(max(0, sent - distinct.get((i, t), 0)) for t, sent in step['published'].items())
        duplicates = sum(counts.get((i, t), 0) - distinct.get((i, t), 0) for t in step['published'])
        table.append({**step, 'missing': missing, 'duplicates': duplicates})
        print(f"   step {i}: offered {step['offered']:.0f} msg/s, {missing} missing in the bag",
              flush=True)
        if missing == 0 and all_clean:
            sustained = max(sustained, step['offered'])
        else:
            all_clean = False
    writers = _writers(ctx)
    load1 = load_average()
    top = max(s['offered'] for s in steps)
    first_loss = next((s for s in table if s['missing']), None)
    asked_top = steps[-1]['rate'] * steps[-1]['per_sample']
    if first_loss is None:
        ramp_bound = (f'No message lost at any step, up to {top:.0f} msg/s offered (asked '
                      f'{asked_top:.0f}): the load generator, one Python process publishing '
                      'through rclpy, is the limit here, so this is a lower bound of what the '
                      'recorder sustains.' if top < 0.95 * asked_top else
                      f'No message lost at any step, up to {top:.0f} msg/s.')
    else:
        ramp_bound = (f"The first loss: {first_loss['missing']} of {first_loss['messages']} "
                      f"messages at {first_loss['offered']:.0f} msg/s offered. The recorder takes "
                      'each topic\'s queue in bulk after a 2 ms pause (one wake-up per burst) and '
                      'writes with BagWriter (a few us per message); beyond its rate the '
                      f'publishers\' keep-last history (depth {DATA_QOS_DEPTH}) overwrites what '
                      'it has not taken yet.')
    ramp_bound += (f" The recorder's own count of messages the middleware reported lost: "
                   f"{summary.get('lost_events', '?')}; its peak RSS "
                   f"{(recorder.peak_kib or 0) / 1024:.0f} MB. Load average {load0:.1f} -> "
                   f'{load1:.1f}.')
    ours_rate = median(writers['ours_msg_per_s'])
    bare_rate = median(writers['bare_msg_per_s'])
    ratio = median(writers['ratios'])
    payload = writers['payload_bytes'] / writers['messages']
    write_bound = (f"{writers['messages']} messages ({payload:.0f} bytes each on average): ours "
                   f"{1e6 / ours_rate:.1f} us per message, the bare Writer {1e6 / bare_rate:.1f} "
                   'us. BagWriter is mcap.writer.Writer (add_message) plus its own per-message '
                   'counts (per channel, first and last log time, bytes of the open chunk, '
                   'which it closes itself) and, unlike the bare Writer here, the '
                   'data-section CRC. '
                   f"Of CPU (both single-threaded, so load from other processes does not count): "
                   f"ours {1e6 * median(writers['ours_cpu_s']) / writers['messages']:.1f} us, the "
                   f"bare Writer {1e6 * median(writers['bare_cpu_s']) / writers['messages']:.1f} us "
                   f"a message, ratio {median(writers['cpu_ratios']):.2f}x. "
                   f"File sizes {writers['ours_bytes']} and {writers['bare_bytes']} bytes (ours "
                   'adds the rosbag2 metadata record and QoS channel metadata).')
    rows = [
        Row(f'{TITLE}: sustained rate with zero drops', sustained, top, 'msg/s',
            sustained / top if top else None, GOAL_RATE, _rate_met(table),
            ramp_bound, {'steps': table, 'recorder_summary': summary,
                         'load_average': [load0, load1], 'domain_id': env['ROS_DOMAIN_ID']}),
        Row(f'{TITLE}: bag write throughput', ours_rate, bare_rate, 'msg/s', ratio, GOAL_WRITE,
            ratio >= 0.8, write_bound, writers),
    ]
    if math.isnan(ratio):
        rows[1].met = None
    return rows
