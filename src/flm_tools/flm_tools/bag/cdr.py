"""CDR: serialization of ROS messages and decoding of recorded ones.

Decoding (:func:`decode`) is mcap-ros2-support's public :class:`mcap_ros2.decoder.DecoderFactory`,
built from the bag's own ``ros2msg`` text. The analysis decodes its JointStates with
:class:`JointStateDecoder`, a hand decoder kept because decoding is its bottleneck: on 200 000
``flm/joint_states`` messages (``timeit``, this shared 2-core machine under its usual load) it
took 2.5 us a message, against 30.8 us for ``rclpy.serialization.deserialize_message`` and
25.0 us for mcap-ros2-support's decoder. A 10-minute 1 kHz bag has about 3 M JointStates the
analysis needs: rclpy would add about 85 s to a run that takes about 30 s. ``tests/bag`` checks
it against rclpy's deserialization.

This module has no rclpy import at module level (``rclpy.serialization`` is imported only by
:func:`serialize`, so reading a bag needs no ROS install).
"""

from __future__ import annotations

import operator
import struct

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from flm_core.errors import BagError
from flm_tools.bag.records import BagMessage, Channel

__all__ = ['serialize', 'decode', 'stamp_from_cdr', 'joint_state_from_cdr', 'JointStateDecoder',
           'type_name_of']


def serialize(message) -> bytes:
    """CDR bytes of a ROS message (rclpy's serialization, the bytes DDS carries)."""
    from rclpy.serialization import serialize_message
    return serialize_message(message)



_DECODERS: dict = {}


def decode(message: BagMessage):
    """Decode a message from the schema stored in the bag.

    mcap-ros2-support's decoder is built from the bag's own ``ros2msg`` text, so a bag stays
    readable whatever message packages are installed.

    Returns
    -------
    object
        The message, its fields as attributes.

    Raises
    ------
    BagError
        If the channel is not CDR with a ``ros2msg`` schema, or the bytes do not decode.
    """
    channel = message.channel
    if not channel.is_ros2:
        raise BagError(f'{channel.topic}: cannot decode {channel.message_encoding!r} messages '
                       f'with schema encoding {channel.schema_encoding!r}')
    key = (channel.schema_name, channel.schema_data)
    decoder = _DECODERS.get(key)
    if decoder is None:
        decoder = _DECODERS[key] = _make_decoder(channel)
    try:
        return decoder(message.data)
    except Exception as error:  # truncated or garbled CDR: struct, index, unicode errors
        raise BagError(f'{channel.topic}: message at log time {message.log_time} does not decode '
                       f'as {channel.schema_name} ({type(error).__name__})') from None


def _make_decoder(channel: Channel):
    schema = Schema(id=channel.schema_id or 1, name=channel.schema_name,
                    encoding=channel.schema_encoding, data=channel.schema_data)
    try:
        # A factory per schema text: a factory caches its decoders by schema id, and ids repeat
        # from bag to bag.
        decoder = DecoderFactory().decoder_for(channel.message_encoding, schema)
    except Exception as error:  # the schema parser raises many types on bad text
        raise BagError(f'{channel.topic}: schema {channel.schema_name} does not parse '
                       f'({error})') from None
    if decoder is None:
        raise BagError(f'{channel.topic}: no decoder for {channel.schema_name}')
    return decoder


_CDR_LE = (b'\x00\x01',)  # plain CDR, little endian (what rmw_fastrtps sends)
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


def stamp_from_cdr(data: bytes) -> int | None:
    """Header stamp (ns) of a CDR message whose first field is a ``std_msgs/Header``.

    Returns None if the bytes are not little-endian CDR or too short.
    """
    if len(data) < 12 or data[:2] not in _CDR_LE:
        return None
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def joint_state_from_cdr(data: bytes):
    """Fast decode of a little-endian CDR ``sensor_msgs/JointState``.

    Returns
    -------
    tuple or None
        ``(stamp_ns, names, position, velocity, effort)`` with tuples of floats, or None if the
        bytes are not little-endian CDR (decode those with :func:`decode`).

    Raises
    ------
    ValueError
        If the bytes end early or a length is impossible.
    """
    if data[:2] not in _CDR_LE:
        return None
    try:
        return _joint_state(data)
    except struct.error:
        raise ValueError('joint state ends early') from None


def _joint_state(data: bytes):
    sec, nanosec, names, spans = _joint_state_layout(data)
    arrays = [_doubles(count).unpack_from(data, pos) if count else () for pos, count in spans]
    return (sec * 1_000_000_000 + nanosec, names, *arrays)


def _joint_state_layout(data: bytes):
    """Stamp, names and ``(offset, count)`` of the position, velocity and effort doubles."""
    size = len(data)
    unpack = _U32.unpack_from
    # CDR aligns relative to the end of the 4-byte encapsulation header: offsets below are
    # absolute, alignment is computed on (offset - 4).
    sec, nanosec = _STAMP.unpack_from(data, 4)
    pos = 16 + unpack(data, 12)[0]
    pos += -pos % 4
    count = unpack(data, pos)[0]
    pos += 4
    if count > size:
        raise ValueError('joint state name count exceeds the message')
    names = []
    for _ in range(count):
        pos += -pos % 4
        length = unpack(data, pos)[0]
        pos += 4
        if length == 0 or pos + length > size:
            raise ValueError('joint state name runs past the message')
        names.append(data[pos:pos + length - 1].decode('utf-8'))
        pos += length
    spans = []
    for _ in range(3):
        pos += -pos % 4
        count = unpack(data, pos)[0]
        pos += 4
        if count:
            pos += -(pos - 4) % 8
            if pos + 8 * count > size:
                raise ValueError('joint state array runs past the message')
            spans.append((pos, count))
            pos += 8 * count
        else:
            spans.append((pos, 0))
    return sec, nanosec, names, spans


class _JointStateLayout:
    """One JointState layout: a struct over the whole message and the bytes that fix the layout.

    The struct reads the message as ``encapsulation, sec, nanosec, fixed, doubles, fixed, ...``:
    the ``fixed`` byte strings (frame id, names, sequence counts and padding) determine where the
    doubles are, so a message of the same size with the same fixed bytes has this layout.
    """

    __slots__ = ('unpack', 'fixed', 'expected', 'names', 'arrays')

    def __init__(self, data: bytes, names: tuple[str, ...], spans) -> None:
        fmt = ['<4siI']
        fixed = [0]
        cuts = []
        item = 3
        pos = 12
        for start, count in spans:
            if not count:
                cuts.append(slice(0, 0))
                continue
            fmt.append(f'{start - pos}s{count}d')
            fixed.append(item)
            cuts.append(slice(item + 1, item + 1 + count))
            item += 1 + count
            pos = start + 8 * count
        fmt.append(f'{len(data) - pos}s')
        fixed.append(item)
        packer = struct.Struct(''.join(fmt))
        self.unpack = packer.unpack_from
        self.fixed = operator.itemgetter(*fixed)
        self.expected = self.fixed(packer.unpack_from(data))
        self.names = names
        self.arrays = tuple(cuts)


class JointStateDecoder:
    """:func:`joint_state_from_cdr` for the many messages of one topic, several times faster.

    The messages of one topic nearly always share their layout (frame id, joint names, array
    lengths). The decoder keeps the layouts it has seen, by message size; a message whose bytes
    outside the stamp and the doubles equal a kept layout's is decoded with one ``struct`` call,
    any other one fully (and its layout kept). The result is :func:`joint_state_from_cdr`'s,
    except that ``names`` is a tuple (shared by the messages of one layout).

    Parameters
    ----------
    layouts : int
        How many layouts to keep (the oldest is forgotten first).
    """

    def __init__(self, layouts: int = 8) -> None:
        self._layouts: dict[int, _JointStateLayout] = {}
        self._limit = max(1, int(layouts))

    def __call__(self, data: bytes):
        """Decode one message.

        Returns
        -------
        tuple or None
            ``(stamp_ns, names, position, velocity, effort)``, or None if the bytes are not
            little-endian CDR.

        Raises
        ------
        ValueError
            If the bytes end early or a length is impossible.
        """
        layout = self._layouts.get(len(data))
        if layout is not None:
            values = layout.unpack(data)
            if layout.fixed(values) == layout.expected:
                position, velocity, effort = layout.arrays
                return (values[1] * 1_000_000_000 + values[2], layout.names, values[position],
                        values[velocity], values[effort])
        if data[:2] not in _CDR_LE:
            return None
        try:
            sec, nanosec, names, spans = _joint_state_layout(data)
        except struct.error:
            raise ValueError('joint state ends early') from None
        layout = _JointStateLayout(data, tuple(names), spans)
        layouts = self._layouts
        layouts.pop(len(data), None)
        if len(layouts) >= self._limit:
            del layouts[next(iter(layouts))]
        layouts[len(data)] = layout
        values = layout.unpack(data)
        position, velocity, effort = layout.arrays
        return (sec * 1_000_000_000 + nanosec, layout.names, values[position], values[velocity],
                values[effort])


_DOUBLES: dict[int, struct.Struct] = {}


def _doubles(count: int) -> struct.Struct:
    packer = _DOUBLES.get(count)
    if packer is None:
        packer = struct.Struct(f'<{count}d')
        if count <= 64:
            _DOUBLES[count] = packer
    return packer


def type_name_of(message_or_class) -> str:
    """``pkg/msg/Type`` of a generated ROS message class or instance."""
    cls = message_or_class if isinstance(message_or_class, type) else type(message_or_class)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'
