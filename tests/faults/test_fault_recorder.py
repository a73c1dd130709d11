"""Fault: the recorder is stopped in the middle of a run, by SIGKILL, SIGINT or SIGTERM.

Three recorders (node names recorder_kill, recorder_int, recorder_term) record the same lockstep run
from before its first sample; a probe node records flm/joint_states too, with the wall time each
sample arrived. Mid-run each recorder gets its signal. Promise (recorder module docstring):

* SIGKILL: the bag opens with ``flm analyze`` (one warning line: truncated, what was recovered) and
  with an independent reader (the mcap library's stream reader and mcap-ros2-support's decoder);
  it holds an unbroken run of samples from t = 0, and it lost at most what arrived in the last
  ``chunk_interval`` of wall time before the kill (plus what the middleware still held);
* SIGINT and SIGTERM: a complete file (summary and footer), with every sample up to the signal.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
import rosutil
from faultkit import Probe, assert_grid, ros_args, start_controller, start_plant
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap_ros2.decoder import DecoderFactory

from flm_bringup.bag import read_bag, stamp_from_cdr

pytestmark = pytest.mark.slow

CHUNK_INTERVAL = 1.0  # s, the recorder's default
#: Extra wall time a sample may take to reach the recorder after it reached the probe (both take
#: it from the same middleware; under load one of them may be scheduled later).
DELIVERY_SLACK = 1.0
SIGNALS = {'kill': signal.SIGKILL, 'int': signal.SIGINT, 'term': signal.SIGTERM}


def independent_stamps(path: Path) -> tuple[list[int], bool]:
    """flm/joint_states stamps (ns) read without our code; and whether the file ended with a footer."""
    factory = DecoderFactory()
    schemas, channels, stamps, footer = {}, {}, [], False
    with open(path, 'rb') as stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message) and channels[record.channel_id].topic == '/flm/joint_states':
                    channel = channels[record.channel_id]
                    decode = factory.decoder_for(channel.message_encoding, schemas[channel.schema_id])
                    msg = decode(record.data)
                    stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
                elif isinstance(record, Footer):
                    footer = True
        except EndOfFile:
            pass  # a killed recorder's unfinished last chunk
    return stamps, footer


def test_recorder_stopped_by_each_signal_keeps_the_run(ros_context, processes, tmp_path):
    probe = Probe(ros_context, topics=('joint_states',))
    bags = {name: tmp_path / f'{name}.mcap' for name in SIGNALS}
    recorders = {name: processes.start('recorder', *ros_args(bag=str(path), chunk_interval=CHUNK_INTERVAL),
                                       '-r', f'__node:=recorder_{name}', name=f'recorder_{name}')
                 for name, path in bags.items()}
    probe.wait_subscribers('flm/joint_states', 1 + len(recorders), timeout=60)
    start_plant(processes, stop_time=60.0, start_paused=True)
    start_controller(processes, 'ismc')
    probe.wait_connected(timeout=60)
    ros_context.spin_for(1.0)  # the recorders match the plant's publishers as the probe did
    probe.set_paused(False)
    probe.wait(lambda: len(probe['joint_states'].first_arrival) > 10, timeout=60)
    started = time.monotonic()
    probe.wait(lambda: time.monotonic() - started > 3 * CHUNK_INTERVAL, timeout=30)

    signalled = {}
    for name, recorder in recorders.items():
        signalled[name] = time.monotonic()
        recorder.send_signal(SIGNALS[name])
    for name, recorder in recorders.items():
        status = recorder.wait(timeout=30)
        assert status == (-signal.SIGKILL if name == 'kill' else 0), recorder.describe()
        assert 'Traceback' not in recorder.stderr(), recorder.describe()
    arrived = dict(probe['joint_states'].first_arrival)

    for name, path in bags.items():
        contents = read_bag(path)
        ours = {stamp_from_cdr(m.data) for m in contents.messages if m.topic == '/flm/joint_states'}
        stamps, footer = independent_stamps(path)
        recovered = np.array(sorted(set(stamps)), dtype=np.int64)
        assert_grid(recovered)  # from t = 0, no hole
        assert set(ours) == set(recovered.tolist()), f'{name}: our reader and mcap disagree'
        # Everything that reached the probe early enough is in the bag.
        deadline = signalled[name] - (CHUNK_INTERVAL if name == 'kill' else 0.0) - DELIVERY_SLACK
        must_have = sorted(s for s, t in arrived.items() if t <= deadline)
        assert must_have, 'the run must have been long enough to test anything'
        assert recovered[-1] >= must_have[-1], (
            f'{name}: the bag ends at {recovered[-1] * 1e-9:.3f} s, but samples up to '
            f'{must_have[-1] * 1e-9:.3f} s had arrived more than the bound before the signal')
        if name == 'kill':
            assert not contents.complete and not footer
            assert contents.warning and 'truncated' in contents.warning
        else:
            assert contents.complete and footer, f'{name}: the file is not complete'
            with open(path, 'rb') as stream:
                assert make_reader(stream).get_summary() is not None
        result = rosutil.run_script('flm', 'analyze', path, timeout=120)
        assert result.returncode == 0, f'{name}: {result.stderr}'
        warnings = [line for line in result.stderr.splitlines() if 'warning' in line]
        assert len(warnings) == (1 if name == 'kill' else 0), result.stderr
        assert 'samples' in result.stdout and 'error' not in result.stderr, result.stdout
