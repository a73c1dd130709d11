"""Layer 1: hostile bags. Truncated, flipped, empty, foreign: read what is whole, refuse the rest in one line.

Every fault here goes through the reader (:mod:`flm_tools.bag`), the analysis and the ``flm
analyze`` / ``flm replay`` commands (in-process ``cli.main``: a bad bag is refused before ROS starts).
"""

from __future__ import annotations

import random
import zlib

import pytest

pytest.importorskip('rclpy')

import bagkit  # noqa: E402
from mcap.exceptions import McapError  # noqa: E402
from mcap.stream_reader import StreamReader  # noqa: E402
from mcap.writer import Writer  # noqa: E402
from mcap_ros2.decoder import DecoderFactory  # noqa: E402

from flm_core.simulation import simulate  # noqa: E402
from flm_tools import (
    bag,  # noqa: E402
    cli,  # noqa: E402
)
from flm_tools.analysis import analyze_bag  # noqa: E402


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory):
    """A complete bag of a short run, written in many small chunks."""
    result = simulate('ismc', {'duration': 0.05})
    path = tmp_path_factory.mktemp('faults') / 'run.mcap'
    bagkit.write_run_bag(path, result, chunk_size=4000)
    contents = bag.read_bag(path)
    assert contents.complete and contents.chunks >= 10
    return path, path.read_bytes(), contents


def _cli(args, capsys):
    code = cli.main(args)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _assert_one_line_error(code, err, command):
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f'flm {command}: error: ')
    assert 'Traceback' not in err


def _independent_messages(data: bytes):
    """Messages the mcap library's stream reader yields before it fails on the torn end."""
    import io

    out = []
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if type(record).__name__ == 'Message':
                out.append((record.log_time, record.data))
    except (McapError, Exception):  # the torn end: EndOfFile, struct or zstd errors
        pass
    return out


def test_truncation_anywhere_recovers_whole_chunks_and_never_crashes(run_bag, tmp_path, capsys):
    path, data, full = run_bag
    rng = random.Random(4)
    offsets = sorted(set(list(range(0, 40)) + rng.sample(range(40, len(data)), 150)
                         + [len(data) - k for k in range(1, 60)]))
    full_messages = [(m.log_time, m.data) for m in full.messages]
    header_end = 17 + int.from_bytes(data[9:17], 'little')
    for offset in offsets:
        cut = tmp_path / f'cut_{offset}.mcap'
        cut.write_bytes(data[:offset])
        if offset < 8:
            with pytest.raises(bag.BagError, match='empty|truncated inside the MCAP magic'):
                bag.read_bag(cut)
            continue
        if offset < header_end:
            with pytest.raises(bag.BagError, match='before the end of its header record'):
                bag.read_bag(cut)
            continue
        contents = bag.read_bag(cut)
        recovered = [(m.log_time, m.data) for m in contents.messages]
        assert recovered == full_messages[:len(recovered)], offset
        if contents.complete:
            assert recovered == full_messages
        else:
            assert 'truncated' in contents.warning
            assert f'recovered {len(recovered)} messages in {contents.chunks} whole chunks' in \
                contents.warning
            # The mcap library's own stream reader gets the same messages out of the same bytes.
            assert recovered == _independent_messages(data[:offset]), offset
        try:
            record = analyze_bag(cut)
        except bag.BagError:
            continue
        assert len(record.time) <= 50
        assert record.warning == contents.warning


def test_truncated_bag_through_flm_analyze(run_bag, tmp_path, capsys):
    path, data, full = run_bag
    for offset in range(len(data) // 3, len(data), len(data) // 7):
        cut = tmp_path / f'cut_{offset}.mcap'
        cut.write_bytes(data[:offset])
        code, out, err = _cli(['analyze', str(cut)], capsys)
        assert code == 0, err
        assert err.startswith('flm analyze: warning: ') and 'truncated' in err
        assert 'rms_error' in out
    code, out, err = _cli(['analyze', str(tmp_path / f'cut_{len(data) // 3}.mcap'), '--json'], capsys)
    assert code == 0 and '"complete": false' in out


def test_truncated_header_only_is_a_one_line_error(run_bag, tmp_path, capsys):
    path, data, full = run_bag
    cut = tmp_path / 'header_only.mcap'
    cut.write_bytes(data[:40])
    for command in ('analyze', 'replay'):
        code, out, err = _cli([command, str(cut)], capsys)
        _assert_one_line_error(code, err, command)


def _flip_positions(size: int) -> list[int]:
    rng = random.Random(7)
    return sorted(set(list(range(0, 200)) + list(range(size - 700, size))
                      + rng.sample(range(200, size - 700), 600)))


@pytest.mark.slow
def test_every_flipped_byte_is_reported_as_corruption(run_bag, tmp_path):
    """The chunk, data-section and summary CRCs cover every byte of a bag we wrote."""
    path, data, full = run_bag
    target = tmp_path / 'flipped.mcap'
    for position in _flip_positions(len(data)):
        for mask in (0x01, 0xFF):
            flipped = bytearray(data)
            flipped[position] ^= mask
            target.write_bytes(flipped)
            with pytest.raises(bag.BagError):
                bag.read_bag(target)
                pytest.fail(f'byte {position} ^ {mask:#x} went unnoticed')


def test_every_bit_of_the_footer_is_checked(run_bag, tmp_path, capsys):
    """Each single-bit flip of the footer and the closing magic is refused.

    The summary CRC covers the footer's opcode and length as the file holds them: a length of 20
    flipped to 16 or 4 (a footer the library still parses) was once read as a whole bag.
    """
    path, data, full = run_bag
    footer = len(data) - 37  # footer record (9 + 20 bytes) and the magic
    assert data[footer] == 0x02 and data[footer + 1:footer + 9] == (20).to_bytes(8, 'little')
    target = tmp_path / 'footer.mcap'
    for position in range(footer, len(data)):
        for bit in range(8):
            flipped = bytearray(data)
            flipped[position] ^= 1 << bit
            target.write_bytes(flipped)
            with pytest.raises(bag.BagError, match='corrupt at byte'):
                bag.read_bag(target)
                pytest.fail(f'byte {position} bit {bit} of the footer went unnoticed')
    flipped = bytearray(data)
    flipped[footer + 1] = 16
    target.write_bytes(flipped)
    for command in ('analyze', 'replay'):
        code, out, err = _cli([command, str(target)], capsys)
        _assert_one_line_error(code, err, command)
        assert 'the summary section fails its CRC check' in err


def test_flipped_bytes_through_the_commands(run_bag, tmp_path, capsys):
    path, data, full = run_bag
    rng = random.Random(11)
    for position in rng.sample(range(len(data)), 12):
        flipped = bytearray(data)
        flipped[position] ^= 0x5A
        target = tmp_path / f'flipped_{position}.mcap'
        target.write_bytes(flipped)
        for command in ('analyze', 'replay'):
            code, out, err = _cli([command, str(target)], capsys)
            _assert_one_line_error(code, err, command)


def test_corrupt_chunk_names_the_problem(run_bag, tmp_path):
    path, data, full = run_bag
    start = data.index(b'zstd')  # the first chunk's compression field; its data follows
    flipped = bytearray(data)
    flipped[start + 40] ^= 0xFF
    target = tmp_path / 'chunk.mcap'
    target.write_bytes(flipped)
    with pytest.raises(bag.BagError, match=r'corrupt at byte \d+ .*(chunk|CRC)'):
        bag.read_bag(target)


def _cdr_bag_without_flm_topics(path):
    writer = bag.BagWriter(path)
    writer.write_message('/chatter', bagkit.joint_states(1)[0], 1)
    writer.close()


def _json_bag(path, topic='/flm/joint_states'):
    with open(path, 'wb') as stream:
        writer = Writer(stream)
        writer.start(profile='', library='another program')
        schema = writer.register_schema('State', 'jsonschema', b'{"type": "object"}')
        channel = writer.register_channel(topic, 'json', schema)
        for k in range(5):
            writer.add_message(channel, k, f'{{"theta": {k}}}'.encode(), k)
        writer.finish()


def _empty_bag(path):
    bag.BagWriter(path).close()


def _channels_only_bag(path):
    writer = bag.BagWriter(path)
    writer.add_topic('/flm/joint_states', 'sensor_msgs/msg/JointState')
    writer.close()


def _not_mcap(path):
    path.write_bytes(b'\x89PNG\r\n\x1a\n' + bytes(range(256)) * 8)


def _text(path):
    path.write_text('theta,alpha\n0.1,0.0\n')


def _zero(path):
    path.write_bytes(b'')


def _random_after_magic(path):
    path.write_bytes(b'\x89MCAP0\r\n' + random.Random(3).randbytes(5000))


def _huge_record(path):
    # A record that claims 2^62 bytes: refused at once, nothing allocated, no hang.
    path.write_bytes(b'\x89MCAP0\r\n' + bytes([0x01]) + (1 << 62).to_bytes(8, 'little') + b'x' * 64)


def _huge_chunk(path):
    body = bytearray()
    body += (0).to_bytes(8, 'little') * 2 + (1 << 40).to_bytes(8, 'little') + bytes(4)
    body += (4).to_bytes(4, 'little') + b'zstd' + (8).to_bytes(8, 'little') + bytes(8)
    header = bytes([0x01]) + (8).to_bytes(8, 'little') + bytes(8)
    chunk = bytes([0x06]) + len(body).to_bytes(8, 'little') + bytes(body)
    path.write_bytes(b'\x89MCAP0\r\n' + header + chunk)


#: kind -> (writer, {command: words one of which the error must contain}).
BAD_BAGS = {
    'zero-length': (_zero, {'analyze': 'empty', 'replay': 'empty'}),
    'not MCAP (binary)': (_not_mcap, {'analyze': 'not an MCAP file', 'replay': 'not an MCAP file'}),
    'not MCAP (text)': (_text, {'analyze': 'not an MCAP file', 'replay': 'not an MCAP file'}),
    'garbage after the magic': (_random_after_magic, {'analyze': 'corrupt', 'replay': 'corrupt'}),
    'record claims 2^62 bytes': (_huge_record, {'analyze': 'corrupt', 'replay': 'corrupt'}),
    'chunk claims 1 TiB': (_huge_chunk, {'analyze': 'corrupt', 'replay': 'corrupt'}),
    'empty MCAP': (_empty_bag, {'analyze': 'none of the flm topics', 'replay': 'no ROS 2'}),
    'channels, no messages': (_channels_only_bag, {'analyze': 'no messages',
                                                   'replay': 'no messages'}),
    # A valid ROS 2 bag of someone else's topics: nothing to analyse, but replay plays it.
    'CDR, no flm topics': (_cdr_bag_without_flm_topics, {'analyze': 'none of the flm topics'}),
    'JSON channels (another program)': (lambda p: _json_bag(p, '/other'),
                                        {'analyze': 'none of the flm topics', 'replay': 'no ROS 2'}),
    'JSON on our topic name': (_json_bag, {'analyze': 'not CDR', 'replay': 'no ROS 2'}),
}
CASES = [(kind, command) for kind, (_, expected) in BAD_BAGS.items() for command in expected]


@pytest.mark.parametrize(('kind', 'command'), CASES, ids=[f'{c}-{k}' for k, c in CASES])
def test_bad_bag_is_one_line_and_exit_2(tmp_path, capsys, kind, command):
    make, expected = BAD_BAGS[kind]
    path = tmp_path / 'bad.mcap'
    make(path)
    code, out, err = _cli([command, str(path)], capsys)
    _assert_one_line_error(code, err, command)
    assert expected[command] in err, err


@pytest.mark.parametrize('command', ['analyze', 'replay'])
def test_unreadable_paths(tmp_path, capsys, command):
    missing = tmp_path / 'missing.mcap'
    code, _, err = _cli([command, str(missing)], capsys)
    _assert_one_line_error(code, err, command)
    assert 'No such file' in err
    code, _, err = _cli([command, str(tmp_path)], capsys)
    _assert_one_line_error(code, err, command)
    assert 'is a directory' in err
    link = tmp_path / 'dangling.mcap'
    link.symlink_to(tmp_path / 'nowhere')
    code, _, err = _cli([command, str(link)], capsys)
    _assert_one_line_error(code, err, command)


def test_permission_denied(tmp_path, capsys):
    import os

    if os.geteuid() == 0:
        pytest.skip('running as root: file permissions do not stop reads')
    path = tmp_path / 'locked.mcap'
    path.write_bytes(b'\x89MCAP0\r\n')
    path.chmod(0)
    code, _, err = _cli(['analyze', str(path)], capsys)
    _assert_one_line_error(code, err, 'analyze')
    assert 'Permission denied' in err


def test_foreign_bag_still_readable_by_the_reader(tmp_path):
    """Another program's valid MCAP is not corrupt: the reader lists it, analysis refuses it."""
    path = tmp_path / 'json.mcap'
    _json_bag(path)
    contents = bag.read_bag(path)
    assert contents.complete and len(contents.messages) == 5
    channel = contents.messages[0].channel
    assert (channel.message_encoding, channel.schema_encoding, channel.is_ros2) == (
        'json', 'jsonschema', False)
    with pytest.raises(bag.BagError, match='not CDR'):
        analyze_bag(path)


def test_summary_truncation_keeps_every_message(run_bag, tmp_path):
    """Cut inside the summary: the data section ended properly, so nothing is lost."""
    path, data, full = run_bag
    data_end = data.rindex(bytes([0x0F]) + (4).to_bytes(8, 'little'))
    for cut in (data_end + 13, data_end + 13 + 50, len(data) - 30):
        target = tmp_path / f'summary_{cut}.mcap'
        target.write_bytes(data[:cut])
        contents = bag.read_bag(target)
        assert contents.complete
        assert len(contents.messages) == len(full.messages)
        assert 'data section is complete' in contents.warning


def test_independent_decoder_reads_a_truncated_bag(run_bag, tmp_path):
    """mcap-ros2-support decodes what survives a kill: the values the run published."""
    import io

    path, data, full = run_bag
    torn = data[:len(data) // 2]
    decoder = DecoderFactory()
    schemas, channels, states = {}, {}, []
    try:
        for record in StreamReader(io.BytesIO(torn)).records:
            kind = type(record).__name__
            if kind == 'Schema':
                schemas[record.id] = record
            elif kind == 'Channel':
                channels[record.id] = record
            elif kind == 'Message' and channels[record.channel_id].topic == '/flm/joint_states':
                channel = channels[record.channel_id]
                decode = decoder.decoder_for(channel.message_encoding, schemas[channel.schema_id])
                states.append(decode(record.data))
    except (McapError, Exception):
        pass
    ours = [m for m in bag.read_bag(_write(tmp_path / 'torn.mcap', torn)).messages
            if m.topic == '/flm/joint_states']
    assert len(states) == len(ours) > 0
    for decoded, message in zip(states, ours):
        stamp, _, position, velocity, _ = bag.joint_state_from_cdr(message.data)
        assert decoded.header.stamp.sec * 10 ** 9 + decoded.header.stamp.nanosec == stamp
        assert list(decoded.position) == list(position)
        assert list(decoded.velocity) == list(velocity)


def _write(path, data):
    path.write_bytes(data)
    return path


def test_crc_helpers_agree_with_zlib(run_bag):
    """The bag's data-section CRC is zlib's CRC-32 of every byte before the data end record."""
    path, data, full = run_bag
    data_end = data.rindex(bytes([0x0F]) + (4).to_bytes(8, 'little'))
    stored = int.from_bytes(data[data_end + 9:data_end + 13], 'little')
    assert stored == zlib.crc32(data[:data_end])


@pytest.mark.parametrize('kind', ['zero-length', 'garbage after the magic', 'JSON on our topic name'])
@pytest.mark.parametrize('command', ['analyze', 'replay'])
def test_the_flm_executable_exits_2_with_one_line(tmp_path, kind, command):
    """The same through the installed ``flm`` script: a fresh interpreter, no traceback."""
    import rosutil

    make, expected = BAD_BAGS[kind]
    path = tmp_path / 'bad.mcap'
    make(path)
    try:
        result = rosutil.run_script('flm', command, str(path), timeout=120)
    except FileNotFoundError as error:
        pytest.skip(str(error))
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'flm {command}: error: '), result.stderr
    assert expected[command] in lines[0]
