"""Layer 1 and the real ``flm``: split recordings and rosbag2 folders are one run; FIFOs, foreign bags fail.

A split recording is made as the recorder makes one (``max_size`` / ``max_duration``): the
messages of one run cut into ``run_0.mcap``, ``run_1.mcap``, ... at arbitrary points, each new
file starting with the latest parameter snapshots again. Analysed as a folder, as the files in a
row, or by the name the recording was asked for, it must give exactly the single bag's run.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip('rclpy')

import bagkit  # noqa: E402
import rosutil  # noqa: E402
import yaml  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from flm_core.errors import BagError  # noqa: E402
from flm_core.simulation import simulate  # noqa: E402
from flm_ros_common.interface import (  # noqa: E402
    REFERENCE_NAMES,
    named_values_message,
    stamp_from_nanoseconds,
    voltage_message,
)
from flm_tools.analysis import analyze_bag  # noqa: E402
from flm_tools.bag import (  # noqa: E402
    RECORDER_METADATA,
    BagWriter,
    bag_files,
    decode,
    read_bag,
    recorded_order,
    split_groups,
)

DURATION = 0.3


@pytest.fixture(scope='module')
def whole(tmp_path_factory):
    """One run in one bag, and its analysis."""
    result = simulate('ismc', {'duration': DURATION})
    path = bagkit.write_run_bag(tmp_path_factory.mktemp('whole') / 'run.mcap', result)
    return path, analyze_bag(path)


def split_like_the_recorder(source, directory, cuts, name='run', file_index=False):
    """``source``'s messages cut into ``name_<k>.mcap`` before each message index in ``cuts``;
    with ``file_index`` each file starts with the recorder's metadata record saying its place.
    """
    contents = read_bag(source)
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    snapshots: dict[str, object] = {}
    writer = None
    bounds = [0, *cuts, len(contents.messages)]
    for k in range(len(bounds) - 1):
        if writer is not None:
            writer.close()
        paths.append(directory / f'{name}_{k}.mcap')
        writer = BagWriter(paths[-1], chunk_size=2000)
        if file_index:
            writer.add_metadata(RECORDER_METADATA, {'node': '/recorder', 'file_index': k})
        # Each file of a split bag carries the latest configuration of every node.
        for message in snapshots.values():
            channel = writer.add_topic(message.topic, message.channel.schema_name)
            writer.write(channel, contents.messages[bounds[k]].log_time, message.publish_time,
                         message.data)
        for message in contents.messages[bounds[k]:bounds[k + 1]]:
            channel = writer.add_topic(message.topic, message.channel.schema_name)
            writer.write(channel, message.log_time, message.publish_time, message.data,
                         message.sequence)
            if message.topic.endswith('/node_parameters'):
                snapshots[decode(message).node] = message
    writer.close()
    return paths


def assert_same_record(record, reference) -> None:
    assert len(record.time) == len(reference.time)
    np.testing.assert_array_equal(record.time, reference.time)
    np.testing.assert_array_equal(record.states, reference.states)
    np.testing.assert_array_equal(record.voltage, reference.voltage)
    np.testing.assert_array_equal(record.reference, reference.reference)
    np.testing.assert_array_equal(record.final_state, reference.final_state)
    assert record.metrics == reference.metrics
    assert (record.missing_samples, record.incomplete_samples, record.runs_in_bag) == (0, 0, 1)
    assert record.parameter_changes == [] and record.complete and record.warning is None
    assert record.controller == reference.controller


@pytest.fixture(scope='module')
def split(whole, tmp_path_factory):
    path, _ = whole
    count = len(read_bag(path).messages)
    # Cuts between the messages of one sample (a state without its voltage in the same file).
    cuts = [count // 4 + 3, count // 2 + 1, 3 * count // 4 + 5]
    directory = tmp_path_factory.mktemp('split')
    return split_like_the_recorder(path, directory, cuts)


def test_a_split_recording_is_one_run_without_a_sample_lost(whole, split):
    _, reference = whole
    for files in (split, split[0].with_name('run.mcap')):
        record = analyze_bag(files)
        assert_same_record(record, reference)
    # Each file alone is a fragment: fewer samples than the run.
    assert all(len(analyze_bag(p).time) < len(reference.time) for p in split[1:3])


def test_a_rosbag2_folder_is_one_run_in_its_metadata_order(whole, split, tmp_path):
    _, reference = whole
    folder = tmp_path / 'rosbag2_run'
    folder.mkdir()
    names = [f'rosbag2_run_{k}.mcap' for k in range(len(split))]
    for source, name in zip(split, names):
        (folder / name).write_bytes(source.read_bytes())
    # Without metadata.yaml: the .mcap files in split-index order (10 after 9, not after 1).
    assert bag_files(folder) == [folder / n for n in names]
    assert_same_record(analyze_bag(folder), reference)
    # With rosbag2's metadata.yaml, its relative_file_paths give the files and their order.
    listing = {'rosbag2_bagfile_information': {'version': 9, 'storage_identifier': 'mcap',
                                               'relative_file_paths': names}}
    (folder / 'metadata.yaml').write_text(yaml.safe_dump(listing))
    assert_same_record(analyze_bag(folder), reference)
    listing['rosbag2_bagfile_information']['relative_file_paths'] = [*names, 'gone.mcap']
    (folder / 'metadata.yaml').write_text(yaml.safe_dump(listing))
    with pytest.raises(BagError, match='gone.mcap'):
        analyze_bag(folder)


def test_split_groups_joins_only_consecutive_pieces(tmp_path):
    a = [tmp_path / f'a_{k}.mcap' for k in range(3)]
    other = tmp_path / 'b_1.mcap'
    assert split_groups([*a, other, tmp_path / 'c.mcap']) == [a, [other], [tmp_path / 'c.mcap']]
    assert split_groups([a[0], a[2]]) == [[a[0]], [a[2]]]


@pytest.mark.parametrize('file_index', [True, False], ids=['recorder-file-index', 'first-message-time'])
def test_split_files_in_the_shells_order_are_one_run_in_their_recorded_order(whole, tmp_path,
                                                                            file_index):
    """``flm analyze dir/run_*.mcap`` of 12 files: the shell lists run_0, run_1, run_10, run_11,
    run_2, ...; the files are one run, read in the order the bags say (the recorder's file index,
    or each file's first message time), whatever order they are given in. Through ``flm``.
    """
    path, reference = whole
    count = len(read_bag(path).messages)
    cuts = [count * k // 12 + k for k in range(1, 12)]
    split = split_like_the_recorder(path, tmp_path / 'twelve', cuts, file_index=file_index)
    shell = sorted(split, key=str)
    assert [p.name for p in shell[:4]] == ['run_0.mcap', 'run_1.mcap', 'run_10.mcap', 'run_11.mcap']
    shuffled = [split[k] for k in (7, 2, 11, 0, 5, 9, 1, 10, 3, 8, 6, 4)]
    for order in (shell, shuffled):
        assert split_groups(order) == [split]
        assert recorded_order(order) == split
    result = rosutil.run_script('flm', 'analyze', '--json', *map(str, shell), timeout=120)
    assert result.returncode == 0, result.stderr
    (run,) = json.loads(result.stdout)['runs']
    assert run['samples'] == len(reference.time) and run['runs_in_bag'] == 1
    assert run['rms_error'] == reference.metrics['rms_error'] and run['missing_samples'] == 0
    # A folder without metadata.yaml: the same order.
    assert bag_files(tmp_path / 'twelve') == split


def test_separate_recordings_named_like_pieces_stay_separate(whole, tmp_path):
    """Two whole recordings that happen to be called x_1.mcap and x_2.mcap: the recorder gave
    each file index 0, so they are not the pieces of one recording.
    """
    path, _ = whole
    first = split_like_the_recorder(path, tmp_path / 'a', [], file_index=True)[0]
    second = split_like_the_recorder(path, tmp_path / 'b', [], file_index=True)[0]
    named = [tmp_path / 'x_1.mcap', tmp_path / 'x_2.mcap']
    first.rename(named[0])
    second.rename(named[1])
    assert split_groups(named) == [[named[0]], [named[1]]]


def test_flm_analyze_reads_split_files_and_folders_as_one_run(whole, split, tmp_path):
    """Through the real ``flm`` executable."""
    _, reference = whole
    folder = tmp_path / 'folder'
    folder.mkdir()
    for source in split:
        (folder / source.name).write_bytes(source.read_bytes())
    for args in ([*map(str, split)], [str(folder)], [str(split[0].with_name('run.mcap'))]):
        result = rosutil.run_script('flm', 'analyze', '--json', *args, timeout=120)
        assert result.returncode == 0, result.stderr
        (run,) = json.loads(result.stdout)['runs']
        assert run['samples'] == len(reference.time)
        assert run['rms_error'] == reference.metrics['rms_error']
        assert run['missing_samples'] == 0 and run['runs_in_bag'] == 1


def test_a_fifo_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / 'bag.mcap'
    os.mkfifo(fifo)
    with pytest.raises(BagError, match='is a FIFO'):
        analyze_bag(fifo)
    # A writer that never comes: opening the FIFO would block forever.
    result = rosutil.run_script('flm', 'analyze', str(fifo), timeout=60)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('flm analyze: error: ') and 'FIFO' in lines[0]
    assert result.stdout == ''


def _foreign_bag(path, result):
    """Our topic names, another robot's joints: what the flm plant would never publish."""
    bag = bagkit.RunBag(path)
    bag.write('node_parameters', bagkit.snapshot('/plant_node',
                                                 bagkit.plant_parameters(result.settings)))
    for k in range(len(result.time)):
        stamp = stamp_from_nanoseconds(k * bagkit.PERIOD_NS)
        state = JointState(name=['shoulder', 'elbow'], position=[0.1, 0.2], velocity=[0.0, 0.0])
        state.header.stamp = stamp
        bag.write('joint_states', state)
        bag.write('applied_voltage', voltage_message(stamp, 1.0))
        bag.write('reference', named_values_message(stamp, REFERENCE_NAMES,
                                                    [0.0, 0.0, 0.0]))
    bag.close()
    return path


def test_a_foreign_bag_on_our_topics_is_refused_naming_the_joints(tmp_path):
    result = simulate('ismc', {'duration': 0.05})
    path = _foreign_bag(tmp_path / 'foreign.mcap', result)
    with pytest.raises(BagError, match=r'shoulder, elbow, not hub, link'):
        analyze_bag(path)
    run = rosutil.run_script('flm', 'analyze', str(path), timeout=120)
    assert run.returncode == 2, run.stdout
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('flm analyze: error: ')
    assert 'hub, link' in lines[0] and 'shoulder, elbow' in lines[0]
    assert 'rms_error' not in run.stdout
