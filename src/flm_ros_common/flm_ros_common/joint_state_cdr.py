"""JointState in CDR, by hand: the bytes the nodes publish and the decoding of the bytes they take.

The decoder was first the bag layer's, kept because decoding is the analysis' bottleneck: on
200 000 ``flm/joint_states`` messages (``timeit``, this shared 2-core machine under its usual load)
:class:`JointStateDecoder` took 2.5 us a message, against 30.8 us for
``rclpy.serialization.deserialize_message`` and 25.0 us for mcap-ros2-support's decoder.
:class:`JointStateEncoder` is the other direction for the loop's publishers: building a
``sensor_msgs/JointState`` in Python and publishing it took 16.3 us a message against 3.0 us for
publishing bytes packed with ``struct`` (20 000 publishes of a 2-joint state with effort, no
subscriber, 2026-12-23): per sample the plant publishes two, the controller one, and the
controller's take of raw bytes skips rclpy's conversion to a Python message as well.
``tests/nodes/test_joint_state_cdr.py`` checks both against rclpy's serialization.

This module imports neither rclpy nor a message package.
"""

from __future__ import annotations

import operator
import struct

__all__ = ['header_stamp_from_cdr', 'stamp_from_cdr', 'joint_state_from_cdr', 'JointStateDecoder',
           'JointStateEncoder']

_CDR_LE = (b'\x00\x01',)  # plain CDR, little endian (what rmw_fastrtps sends)
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')


def header_stamp_from_cdr(data: bytes) -> tuple[int, int] | None:
    """``(sec, nanosec)`` of the header stamp of a CDR message whose first field is a
    ``std_msgs/Header``, as the message holds them.

    Returns None if the bytes are not little-endian CDR or too short.
    """
    if len(data) < 12 or data[:2] not in _CDR_LE:
        return None
    return _STAMP.unpack_from(data, 4)


def stamp_from_cdr(data: bytes) -> int | None:
    """Header stamp (ns) of a CDR message whose first field is a ``std_msgs/Header``.

    Returns None if the bytes are not little-endian CDR or too short.
    """
    stamp = header_stamp_from_cdr(data)
    return None if stamp is None else stamp[0] * 1_000_000_000 + stamp[1]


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


class JointStateEncoder:
    """CDR bytes of ``sensor_msgs/JointState`` messages with fixed names and array lengths.

    Everything but the stamp and the doubles is computed once: the encapsulation, the empty
    ``frame_id``, the names and the sequence lengths with their padding.

    Parameters
    ----------
    names : sequence of str
        ``name``.
    position, velocity, effort : int
        How many doubles each array holds (0: empty).

    Examples
    --------
    >>> encode = JointStateEncoder(['hub', 'link'], 2, 2, 2)
    >>> data = encode(1_000_000, (0.1, 0.0), (0.0, 0.0), (1.5, 0.0))
    """

    def __init__(self, names, position: int = 0, velocity: int = 0, effort: int = 0) -> None:
        self._counts = counts = (position, velocity, effort)
        template = bytearray(b'\x00\x01\x00\x00')  # little-endian CDR, no options
        template += b'\x00' * 8  # the stamp, packed per message
        template += _U32.pack(1) + b'\x00'  # frame_id ''
        _pad(template, 4)
        template += _U32.pack(len(names))
        for name in names:
            _pad(template, 4)
            raw = name.encode('utf-8') + b'\x00'
            template += _U32.pack(len(raw)) + raw
        for count in counts:
            _pad(template, 4)
            template += _U32.pack(count)
            if count:
                _pad(template, 8)
                template += b'\x00' * (8 * count)
        template = bytes(template)
        fmt = ['<4siI']
        fixed = []
        pos = 12
        for start, count in _joint_state_layout(template)[3]:
            if count:
                fixed.append(template[pos:start])
                fmt.append(f'{start - pos}s{count}d')
                pos = start + 8 * count
        fixed.append(template[pos:])
        fmt.append(f'{len(template) - pos}s')
        self._fixed = tuple(fixed)
        self._pack = struct.Struct(''.join(fmt)).pack

    def __call__(self, stamp_ns: int, position=(), velocity=(), effort=()) -> bytes:
        """The message stamped ``stamp_ns`` (``builtin_interfaces/Time``) with these doubles."""
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        fixed = self._fixed
        args = [b'\x00\x01\x00\x00', sec, nanosec]
        piece = 0
        for values, count in zip((position, velocity, effort), self._counts):
            if count:
                args.append(fixed[piece])
                args.extend(values)
                piece += 1
        args.append(fixed[piece])
        return self._pack(*args)


def _pad(buffer: bytearray, alignment: int) -> None:
    # CDR aligns relative to the end of the 4-byte encapsulation header.
    buffer += b'\x00' * (-(len(buffer) - 4) % alignment)
