"""The sample tap: the plant hands its per-sample messages to the recorder in batches.

Every reader of a per-sample topic is one more delivery inside the loop: with the recorder reading
``flm/joint_states``, ``flm/measured_joint_states`` and ``flm/voltage_command`` the plant and the
controller each sent every sample to one reader more, on the loop's critical path. In a recorded
rig (``sample_tap: true`` on the plant and the recorder, which ``flm_bringup.system.rig_plan``
sets) the recorder reads none of them: the plant appends the bytes it publishes on the first two
and the bytes of every command it receives to a batch, and every :data:`TAP_BATCH` samples (and
before each of its reports, at a pause, a reset and its exit) publishes the batch on the hidden
topic ``flm/_sample_tap`` (``std_msgs/UInt8MultiArray``, reliable). The recorder writes each
message of a batch on its own topic, with the time the plant published or received it as its
log time: the bag is the one a reader of the three topics would write, the same bytes once each.

Measured (2026-12-24, 15:15-15:25 UTC, throw-away prototype beside main, each variant in its own
domain, 4 s lockstep windows interleaved): the recorder reading the topics 1526-2223 samples/s,
the plant batching every 20 samples 2073-2449, no recorder 2306-3057 (12 pairs; the batch faster
than the readers in 11). The recorder's CPU fell from 138-241 to 54-77 us a sample.

A batch is ``uint8[]`` of records ``<index u8><log time i64 ns, system clock><size u32><bytes>``,
``index`` into :data:`TAP_ROLES`. This module imports message packages but not rclpy.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator

from flm_core.parameters import ParameterSpec
from flm_ros_common.interface import TAP_BATCH, TOPIC_SPECS

__all__ = ['TAP_ROLES', 'TAP_BATCH', 'SAMPLE_TAP_SPEC', 'TapBatch', 'tap_records']

#: The contract topics a batch carries, by a record's index.
TAP_ROLES = ('joint_states', 'measured', 'voltage_command')

#: The parameter the plant and the recorder declare.
SAMPLE_TAP_SPEC = ParameterSpec(
    'sample_tap', False, f'per-sample messages to the recorder in batches on '
    f"{TOPIC_SPECS['sample_tap'].name} instead of the recorder reading "
    f"{', '.join(TOPIC_SPECS[role].name for role in TAP_ROLES)} (a recorded rig sets it on both)",
    read_only=True)

_RECORD = struct.Struct('<BqI')
# The CDR of std_msgs/UInt8MultiArray up to its data: encapsulation (little endian), an empty
# layout.dim, layout.data_offset 0, then data's length.
_HEAD = b'\x00\x01\x00\x00' + bytes(8)
_LENGTH = struct.Struct('<I')
_DATA = len(_HEAD) + _LENGTH.size


class TapBatch:
    """The records of one batch as they are added, and their message once taken."""

    __slots__ = ('_buffer', 'records')

    def __init__(self) -> None:
        self._buffer = bytearray()
        #: Records added since the last :meth:`take`.
        self.records = 0

    def add(self, index: int, log_time_ns: int, data: bytes) -> None:
        """Add a message of ``TAP_ROLES[index]`` published or received at ``log_time_ns``."""
        self._buffer += _RECORD.pack(index, log_time_ns, len(data))
        self._buffer += data
        self.records += 1

    def take(self) -> bytes | None:
        """The batch as a serialized ``std_msgs/UInt8MultiArray`` (None if empty); empties it."""
        if not self.records:
            return None
        data = b''.join((_HEAD, _LENGTH.pack(len(self._buffer)), self._buffer))
        self._buffer.clear()
        self.records = 0
        return data


def tap_records(data: bytes) -> Iterator[tuple[int, int, bytes]]:
    """``(index, log time ns, bytes)`` of each record of a serialized batch, in order.

    Raises
    ------
    ValueError
        If ``data`` is no batch (not little-endian CDR, a layout, cut short, a record's index
        outside :data:`TAP_ROLES`).
    """
    if len(data) < _DATA or data[:len(_HEAD)] != _HEAD:
        raise ValueError('not a sample-tap batch (little-endian UInt8MultiArray, no layout)')
    (size,) = _LENGTH.unpack_from(data, len(_HEAD))
    end = _DATA + size
    if end > len(data):
        raise ValueError(f'sample-tap batch cut short: {len(data) - _DATA} of {size} bytes')
    view = memoryview(data)
    position = _DATA
    while position < end:
        if position + _RECORD.size > end:
            raise ValueError('sample-tap batch ends inside a record header')
        index, log_time, length = _RECORD.unpack_from(data, position)
        position += _RECORD.size
        if index >= len(TAP_ROLES) or position + length > end:
            raise ValueError(f'sample-tap record {index} of {length} bytes does not fit the batch')
        yield index, log_time, bytes(view[position:position + length])
        position += length
