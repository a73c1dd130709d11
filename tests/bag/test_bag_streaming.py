"""Layer 1: ``analyze_bag`` streams: the per-stamp results of the whole-bag algorithm, in bounded memory.

The analysis decodes each message to its few numbers as it is read (``flm_tools.bag.JointStateDecoder``
for the JointStates of one topic) and aligns the topics at the end with numpy. Here its results are
checked against a plain re-statement of the rules (every message kept, per-stamp dicts, the last
received wins) on bags with re-sends, lost and malformed messages, messages out of order and a plant
reset; its memory is bounded per sample with tracemalloc (deterministic, no timing); and the reader
does not keep the mapped file resident.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

pytest.importorskip('rclpy')

import bagkit  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_core.simulation import simulate  # noqa: E402
from flm_ros_common.interface import (  # noqa: E402
    CONTROLLER_STATE_NAMES,
    REFERENCE_NAMES,
    named_values_message,
    stamp_from_nanoseconds,
    state_message,
    voltage_message,
)
from flm_tools.analysis import analyze_bag  # noqa: E402
from flm_tools.bag import (  # noqa: E402
    BagReader,
    BagWriter,
    JointStateDecoder,
    joint_state_from_cdr,
    read_bag,
)

ALIGNED = ('applied_voltage', 'voltage_command', 'reference', 'controller_state')


# --------------------------------------------------------------------------------------------
# JointStateDecoder


def _joint_state(stamp_ns, names, position=(), velocity=(), effort=(), frame=''):
    msg = JointState(name=list(names), position=list(position), velocity=list(velocity),
                     effort=list(effort))
    msg.header.stamp = stamp_from_nanoseconds(stamp_ns)
    msg.header.frame_id = frame
    return serialize_message(msg)


def _assert_decodes_alike(decoder, data):
    expected = joint_state_from_cdr(data)
    got = decoder(data)
    stamp, names, position, velocity, effort = expected
    assert got == (stamp, tuple(names), position, velocity, effort)
    # The hand decoders against rclpy's own deserialization, which they stand in for.
    msg = deserialize_message(data, JointState)
    assert stamp == msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    assert (list(names), list(position), list(velocity), list(effort)) == (
        list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort))


#: A few layouts (frame id, names, array lengths), as the topics of a run have.
_LAYOUTS = [('', ('hub', 'link'), 2, 2, 0), ('', ('hub_motor',), 0, 0, 1),
            ('', tuple(REFERENCE_NAMES), 3, 0, 0), ('base', ('hub', 'link'), 2, 0, 0),
            ('', ('hub', 'lnk'), 2, 2, 0), ('', ('a', 'b'), 0, 2, 2), ('', ('a', 'b'), 2, 0, 2)]
_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.integers(0, len(_LAYOUTS) - 1), st.integers(0, 2 ** 40),
                          st.lists(_finite, min_size=3, max_size=3)), max_size=40))
def test_decoder_agrees_with_the_full_decode_over_a_stream(stream):
    """Many messages of a few layouts (some of equal size) through one decoder: each as decoded alone."""
    decoder = JointStateDecoder(layouts=3)
    for layout, stamp, values in stream:
        frame, names, *lengths = _LAYOUTS[layout]
        arrays = [values[:n] if n <= 3 else values for n in lengths]
        _assert_decodes_alike(decoder, _joint_state(stamp, names, *arrays, frame=frame))


def test_decoder_tells_layouts_of_the_same_size_apart():
    decoder = JointStateDecoder()
    a = _joint_state(5, ['hub', 'link'], [1.0, 2.0], [3.0, 4.0])
    b = _joint_state(6, ['hub', 'lnkk'], [1.5, 2.5], [3.5, 4.5])  # same size, other name
    c = _joint_state(7, ['hub', 'link'], [1.0, 2.0], [], [3.0, 4.0])  # velocity -> effort
    d = _joint_state(8, ['hub', 'link'], [9.0, 8.0], [7.0, 6.0])
    assert len(a) == len(b)
    for data in (a, b, c, d, a, c):
        _assert_decodes_alike(decoder, data)
    assert decoder(d)[1:] == (('hub', 'link'), (9.0, 8.0), (7.0, 6.0), ())


def test_decoder_refuses_short_or_foreign_bytes_after_a_layout_is_known():
    decoder = JointStateDecoder()
    data = _joint_state(1, ['hub', 'link'], [1.0, 2.0], [3.0, 4.0])
    _assert_decodes_alike(decoder, data)
    assert decoder(b'\x00\x00' + data[2:]) is None  # big endian, same size: not the known layout
    for cut in (len(data) - 5, len(data) - 9, 30, 13, 5):
        with pytest.raises(ValueError):
            decoder(data[:cut])
    _assert_decodes_alike(decoder, data)


# --------------------------------------------------------------------------------------------
# Results: the rules restated over the whole bag


def _decoded(message):
    try:
        return joint_state_from_cdr(message.data)
    except ValueError:
        return None


def _restated(path, stop_time: float, rate: float) -> dict:
    """The samples of the last run of a bag by the rules of the module docstring, dicts all along."""
    messages = read_bag(path).messages
    runs, last, bad = [], None, 0
    kept = {role: [] for role in ALIGNED}
    for message in messages:
        role = message.channel.topic.rsplit('/', 1)[-1]
        if role == 'joint_states':
            state = _decoded(message)
            if state is None or len(state[2]) < 2:
                bad += 1
                continue
            if last is None or state[0] < last:
                runs.append({'start': message.log_time, 'states': {}, 'duplicates': 0})
            last = state[0]
            velocity = state[3] if len(state[3]) >= 2 else (math.nan, math.nan)
            run = runs[-1]
            run['duplicates'] += state[0] in run['states']
            run['states'][state[0]] = (*state[2][:2], *velocity[:2])
        elif role in kept:
            kept[role].append(message)
    run = runs[-1]
    duplicates = run['duplicates']
    by_stamp = {}
    for role, found in kept.items():
        values = {}
        for message in found:
            if len(runs) > 1 and message.log_time < run['start']:
                continue
            state = _decoded(message)
            if state is None:
                continue
            duplicates += state[0] in values
            if role in ('applied_voltage', 'voltage_command'):
                values[state[0]] = state[4][0] if state[4] else math.nan
            else:
                values[state[0]] = dict(zip(state[1], state[2]))
        by_stamp[role] = values
    states, applied = run['states'], by_stamp['applied_voltage']
    reference, internals = by_stamp['reference'], by_stamp['controller_state']
    stamps = sorted(states)
    final_state = None
    if stop_time > 0:
        stop_ns = round(stop_time * 1e9)
        final_state = states.get(stop_ns)
        stamps = [s for s in stamps if s < stop_ns]
    chosen = [s for s in stamps
              if s in applied and (s in reference or 'error' in internals.get(s, {}))]
    references = [[reference[s].get(name, math.nan) for name in REFERENCE_NAMES]
                  if s in reference else [math.nan] * 3 for s in chosen]
    error = [states[s][0] - references[i][0] if s in reference else internals[s]['error']
             for i, s in enumerate(chosen)]
    if final_state is None:
        later = [s for s in states if s > chosen[-1]]
        final_state = states[min(later)] if later else states[chosen[-1]]
    grid = round((chosen[-1] - chosen[0]) * 1e-9 * rate) + 1
    seen = sum(1 for s in stamps if chosen[0] <= s <= chosen[-1])
    return {
        'time': np.array(chosen, dtype=np.int64) / 1e9,
        'states': np.array([states[s] for s in chosen], dtype=float),
        'voltage': np.array([applied[s] for s in chosen]),
        'command': np.array([by_stamp['voltage_command'].get(s, math.nan) for s in chosen]),
        'reference': np.array(references, dtype=float),
        'error': np.array(error, dtype=float),
        'sliding': np.array([internals.get(s, {}).get('sliding', math.nan) for s in chosen]),
        'final_state': np.array(final_state, dtype=float),
        'duplicate_samples': duplicates,
        'incomplete_samples': len(stamps) - len(chosen),
        'missing_samples': max(0, grid - seen),
        'runs_in_bag': len(runs),
        'malformed_states': bad,
    }


def _quirky_bag(path, seed: int, samples: int = 400, reset: bool = False) -> tuple[float, float]:
    """A run's messages with re-sends, losses, malformed and foreign-layout messages, out of order.

    Returns ``(stop_time, rate)`` as the plant's parameters say.
    """
    rng = np.random.default_rng(seed)
    rate, period = 1000.0, 1_000_000
    result = simulate('ismc', {'duration': 0.05, 'disturbance.enabled': True})
    stop_time = samples / rate if seed % 2 else 0.0
    plant = bagkit.plant_parameters(result.settings, stop_time=stop_time)
    events = []  # (log_time, topic, data); log time = order of sending

    def send(topic, data):
        events.append((len(events) * 10_000, topic, data))

    def sometimes(p):
        return rng.random() < p

    send('/flm/node_parameters', serialize_message(bagkit.snapshot('/plant_node', plant)))
    send('/flm/node_parameters', serialize_message(bagkit.snapshot(
        '/ismc_node', bagkit.controller_parameters(result.settings))))
    runs = [(0, samples)] if not reset else [(0, samples // 3), (0, samples)]
    for first, end in runs:
        for k in range(first, end + 1):
            stamp = stamp_from_nanoseconds(k * period)
            x = rng.normal(size=4)
            if sometimes(0.05):
                continue  # the state is lost
            if sometimes(0.1):
                send('/flm/joint_states', serialize_message(state_message(stamp, x + 9.0)))
            if sometimes(0.02):  # positions missing: malformed, not a sample
                send('/flm/joint_states', serialize_message(JointState(
                    header=state_message(stamp, x).header, name=['hub'], position=[1.0])))
            send('/flm/joint_states', serialize_message(state_message(
                stamp, x, frame_id='rig' if sometimes(0.05) else '')))
            if sometimes(0.03):
                send('/flm/joint_states', serialize_message(state_message(stamp, x))[:-9])
            if k == end:
                break
            u = float(rng.normal())
            for role, data in (
                    ('voltage_command', serialize_message(voltage_message(stamp, u))),
                    ('reference', _reference(stamp, rng)),
                    ('controller_state', _internals(stamp, rng)),
                    ('applied_voltage', serialize_message(voltage_message(stamp, u / 2)))):
                if data is None or sometimes(0.08):
                    continue  # lost
                if sometimes(0.1):  # a different message of the same stamp first
                    send(f'/flm/{role}', serialize_message(voltage_message(stamp, 99.0)))
                send(f'/flm/{role}', data)
                if sometimes(0.1):  # a re-send
                    send(f'/flm/{role}', data)
                if sometimes(0.02):
                    send(f'/flm/{role}', data[:-5])  # truncated: skipped
                if sometimes(0.02):
                    send(f'/flm/{role}', b'\x00\x01\x00\x00\x01')
    # File order is not log time order: the other topics' messages are shuffled within windows
    # of six (a re-send may now come before the message it repeats: the last in the file is the
    # last received). The states keep their order, or each going back would be a plant reset.
    order = list(range(len(events)))
    for i in range(0, len(order) - 6, 5):
        window = order[i:i + 6]
        others = [j for j in window if events[j][1] != '/flm/joint_states']
        rng.shuffle(others)
        slots = iter(others)
        order[i:i + 6] = [j if events[j][1] == '/flm/joint_states' else next(slots)
                          for j in window]
    with BagWriter(path, chunk_size=4096) as writer:
        for j in order:
            log_time, topic, data = events[j]
            channel = writer.channel_id(topic) or writer.add_topic(
                topic, 'rcl_interfaces/msg/ParameterEvent' if topic.endswith('parameters')
                else 'sensor_msgs/msg/JointState')
            writer.write(channel, bagkit.WALL0 + log_time, bagkit.WALL0 + log_time, data)
    return stop_time, rate


def _reference(stamp, rng) -> bytes:
    values = rng.normal(size=3)
    names = list(REFERENCE_NAMES)
    pick = rng.integers(0, 10)
    if pick == 0:  # other order
        names, values = names[::-1], values[::-1]
    elif pick == 1:  # y_d only: the rates are NaN
        names, values = names[:1], values[:1]
    elif pick == 2:  # a repeated name: the last one counts
        names, values = [*names, 'y_d'], [*values, 42.0]
    elif pick == 3:  # more names than values
        names, values = [*names, 'extra'], values
    elif pick == 4:  # no reference at all: the controller's error stands in
        return None
    return serialize_message(named_values_message(stamp, names, values))


def _internals(stamp, rng) -> bytes:
    names = list(CONTROLLER_STATE_NAMES)
    values = list(rng.normal(size=len(names)))
    pick = rng.integers(0, 10)
    if pick == 0:
        names, values = names[1:], values[1:]  # no error
    elif pick == 1:
        values[0] = math.nan  # an error that is NaN is still an error
    elif pick == 2:
        names, values = ['error'], values[:1]  # no sliding
    return serialize_message(named_values_message(stamp, names, values))


@pytest.mark.parametrize(('seed', 'reset'), [(1, False), (2, False), (3, True), (4, True)],
                         ids=['stop-time', 'forever', 'reset-stop-time', 'reset-forever'])
def test_streamed_analysis_gives_the_whole_bag_results(tmp_path, seed, reset):
    path = tmp_path / 'quirky.mcap'
    stop_time, rate = _quirky_bag(path, seed, reset=reset)
    expected = _restated(path, stop_time, rate)
    record = analyze_bag(path)
    assert expected['duplicate_samples'] > 50 and expected['incomplete_samples'] > 10
    assert expected['missing_samples'] > 5 and expected['malformed_states'] > 3
    assert np.isnan(expected['reference']).any() and np.isnan(expected['sliding']).any()
    for name in ('time', 'states', 'voltage', 'command', 'reference', 'error', 'sliding',
                 'final_state'):
        got = getattr(record, name)
        assert got.dtype == np.float64 and got.shape == expected[name].shape, name
        np.testing.assert_array_equal(got, expected[name], err_msg=name)
    for name in ('duplicate_samples', 'incomplete_samples', 'missing_samples', 'runs_in_bag'):
        assert getattr(record, name) == expected[name], name
    assert record.counters['malformed_states'] == expected['malformed_states']
    assert record.runs_in_bag == (2 if reset else 1)


# --------------------------------------------------------------------------------------------
# Memory


def _traced_peak(path) -> tuple[int, int]:
    """Peak traced bytes during ``analyze_bag(path)`` above the start, and the samples it returned."""
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        record = analyze_bag(path)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    return peak, len(record.time)


@pytest.mark.parametrize('contract', ['old', 'new'])
def test_memory_grows_with_the_samples_not_the_messages(tmp_path, contract):
    """Each further sample costs at most a few times the bytes the analysis returns for it.

    A sample here is 7 messages (with a re-send of each state, 9): an analysis that kept every
    message until the end (about 4 kB a sample) fails this by an order of magnitude. In a bag of
    the three-message contract the reference and internals are recomputed (law_replay): that
    must not cost more per sample either.
    """
    # time, voltage, command, error, sliding; states; reference; the seven internals
    returned = 8 * (5 + 4 + 3 + 7)
    peaks = {}
    for seconds in (1.0, 4.0):
        result = simulate('ismc', {'duration': seconds, 'disturbance.enabled': True})
        # Small chunks: the reader holds one chunk's messages at a time (the recorder closes
        # a chunk every second), so that is a constant, not a per-sample cost.
        path = bagkit.write_run_bag(tmp_path / f'{seconds:g}.mcap', result, resend=2,
                                    chunk_size=1 << 16, contract=contract)
        analyze_bag(path)  # decoders and caches built once: not per sample
        peaks[seconds] = _traced_peak(path)
    (small, n_small), (large, n_large) = peaks[1.0], peaks[4.0]
    assert (n_small, n_large) == (1000, 4000)
    per_sample = (large - small) / (n_large - n_small)
    print(f'{per_sample:.0f} bytes per sample; {large / n_large:.0f} per sample at {n_large}')
    assert per_sample < 4 * returned, f'{per_sample:.0f} bytes per sample'


def _rss_file_kib() -> int | None:
    try:
        with open('/proc/self/status') as stream:
            for line in stream:
                if line.startswith('RssFile:'):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def test_the_scan_does_not_keep_the_file_resident(tmp_path):
    """The reader holds one chunk at a time: the file it has read does not stay resident."""
    if _rss_file_kib() is None:
        pytest.skip('no RssFile in /proc/self/status (not Linux)')
    path = tmp_path / 'large.mcap'
    rng = np.random.default_rng(7)
    payload = rng.bytes(32 << 10)
    with BagWriter(path, compression='none', chunk_size=1 << 20) as writer:
        channel = writer.add_topic('/other/blob', 'sensor_msgs/msg/JointState')
        for k in range(1024):  # 32 MiB
            writer.write(channel, k, k, payload)
    reader = BagReader(path)
    before = _rss_file_kib()
    assert sum(1 for _ in reader.messages(topics=())) == 0 and reader.complete
    grown = _rss_file_kib() - before
    assert reader.message_count == 1024
    assert grown < 16 << 10, f'{grown} KiB of the 32 MiB file still resident'


def test_indexed_and_sequential_reads_agree(tmp_path):
    """A finished bag is read through its chunk indexes, a torn one front to back: same messages."""
    result = simulate('csmc', {'duration': 0.2})
    path = bagkit.write_run_bag(tmp_path / 'run.mcap', result, chunk_size=4096)
    indexed = read_bag(path)
    assert indexed.complete and indexed.warning is None and indexed.chunks > 10
    torn = tmp_path / 'torn.mcap'
    torn.write_bytes(path.read_bytes()[:-3])  # the closing magic cut: read sequentially
    sequential = read_bag(torn)
    assert 'closing magic' in sequential.warning and sequential.complete
    assert [(m.channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for m in sequential.messages] == [
        (m.channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
        for m in indexed.messages]
    assert sequential.metadata == indexed.metadata and sequential.chunks == indexed.chunks
    assert sequential.topics == indexed.topics
    for bag_path in (path, torn):
        record = analyze_bag(bag_path)
        np.testing.assert_array_equal(record.states, result.states)
        np.testing.assert_array_equal(record.voltage, result.voltage)
