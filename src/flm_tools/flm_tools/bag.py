"""MCAP bags as rosbag2 writes them, and a reader that recovers truncated files and refuses corrupt ones.

Writing follows rosbag2's MCAP storage plugin (Jazzy), so ``ros2 bag info``/``play``, Foxglove and
the ``mcap`` tools open our bags:

* profile ``ros2``; one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``, holding the
  type's ``.msg`` text followed by every dependency after a line of 80 ``=`` and ``MSG: pkg/Type``
  (:func:`message_definition`, the algorithm of rosbag2's ``LocalMessageDefinitionSource``);
* channels with message encoding ``cdr`` (the bytes rclpy serializes) and the metadata
  ``offered_qos_profiles`` (the publishers' QoS as a YAML list, :func:`qos_profiles_yaml`) and
  ``topic_type_hash``;
* ``log_time`` = receive time, ``publish_time`` = send time (the caller supplies both);
* zstd-compressed chunks with CRCs, message indexes, a summary and, at :meth:`BagWriter.close`,
  rosbag2's ``rosbag2`` metadata record (``serialized_metadata``: the bag's ``metadata.yaml``,
  version 9, ``ros_distro``).

We also fill the data-section CRC, so with the chunk and summary CRCs every byte of a bag we wrote
is covered: :class:`BagReader` reports any flipped byte as corruption instead of guessing.

Reading (:class:`BagReader`, :func:`read_bag`) scans the file sequentially as the MCAP stream reader
does, so a file without summary and footer (a recorder killed mid-run) yields every message of its
whole chunks plus a one-line account of what was recovered. Every other problem (not MCAP, empty,
unreadable, a chunk or record that fails its check) raises :class:`BagError`, a
:class:`~flm_tools.cli.FlmUsageError`, so the ``flm`` commands print one line and exit 2.

This module has no rclpy import (``rclpy.serialization`` is imported only by
:func:`serialize`).
"""

from __future__ import annotations

import heapq
import json
import mmap
import operator
import os
import re
import struct
import sys
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap import records
from mcap.data_stream import RecordBuilder

from flm_core.errors import BagError

__all__ = [
    'PROFILE',
    'SCHEMA_ENCODING',
    'MESSAGE_ENCODING',
    'METADATA_VERSION',
    'BagError',
    'Channel',
    'BagMessage',
    'Bag',
    'BagWriter',
    'BagReader',
    'read_bag',
    'message_definition',
    'type_description_hash',
    'qos_profile_dict',
    'qos_profiles_yaml',
    'parse_qos_profiles',
    'serialize',
    'decode',
    'joint_state_from_cdr',
    'JointStateDecoder',
    'stamp_from_cdr',
]

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
#: rosbag2's metadata.yaml version in Jazzy (offered_qos_profiles as a YAML list, string policies).
METADATA_VERSION = 9

_MAGIC = b'\x89MCAP0\r\n'
_SEPARATOR = '=' * 80
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
# rosbag2's MSG_FIELD_TYPE_REGEX: the type at the start of a line, before an optional [..] and a name.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_INFINITE_NS = 9223372036854775807

# MCAP opcodes (https://mcap.dev/spec).
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
_MESSAGE_INDEX, _CHUNK_INDEX, _ATTACHMENT, _ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
_STATISTICS, _METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
_DATA_SECTION = frozenset({_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX, _ATTACHMENT,
                           _METADATA})
_SUMMARY_SECTION = frozenset({_SCHEMA, _CHANNEL, _CHUNK_INDEX, _ATTACHMENT_INDEX, _STATISTICS,
                              _METADATA_INDEX, _SUMMARY_OFFSET})
#: A chunk that claims more than this uncompressed is treated as corrupt, not allocated.
_MAX_CHUNK_BYTES = 1 << 31
#: The scan releases the mapped pages it has read every this many bytes (see BagReader._release).
_RELEASE_BYTES = 1 << 20
_MADV_DONTNEED = getattr(mmap, 'MADV_DONTNEED', None)
_RECORD_HEAD = struct.Struct('<BQ')
_MESSAGE_HEAD = struct.Struct('<HIQQ')


# --------------------------------------------------------------------------------------------
# Message definitions, type hashes and QoS, as rosbag2 records them


def _share_directories(package: str) -> list[Path]:
    """Candidate ``share/<package>`` directories: ament prefixes, this interpreter, the module."""
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    try:
        module = __import__(package)
        # <prefix>/lib/pythonX.Y/site-packages/<package>/__init__.py -> <prefix>
        prefixes.append(str(Path(module.__file__).resolve().parents[4]))
    except (ImportError, AttributeError, IndexError, TypeError):
        pass
    seen, out = set(), []
    for prefix in prefixes:
        candidate = Path(prefix) / 'share' / package
        if candidate not in seen:
            seen.add(candidate)
            out.append(candidate)
    return out


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f'type name {type_name!r} is not pkg/Type or pkg/msg/Type')


def _interface_file(type_name: str, extension: str) -> Path | None:
    package, kind, name = _split_type(type_name)
    for share in _share_directories(package):
        path = share / kind / f'{name}{extension}'
        if path.is_file():
            return path
    return None


def _msg_dependencies(text: str, package: str) -> list[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    # rosbag2 keeps them in a std::set: sorted byte-wise.
    return sorted(found)


def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` definition text of a message type, as rosbag2 stores it.

    The type's ``.msg`` text, then each dependency not yet written (depth first, dependencies of
    one type in sorted order), each introduced by a line of 80 ``=`` and ``MSG: pkg/Type``.

    Parameters
    ----------
    type_name : str
        ``'sensor_msgs/msg/JointState'`` (or ``'sensor_msgs/JointState'``).

    Returns
    -------
    str

    Raises
    ------
    FileNotFoundError
        If a ``.msg`` file is not installed under any ``share/<pkg>/msg`` directory.
    ValueError
        If the type name is malformed.
    """
    seen: set[str] = set()

    def text_of(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f'message definition of {type_name} nests too deeply')
        package, _, short = _split_type(name)
        path = _interface_file(name, '.msg')
        if path is None:
            raise FileNotFoundError(f'no {package}/msg/{short}.msg under any share/ directory')
        text = path.read_text(encoding='utf-8')
        for dependency in _msg_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                text += f'\n{_SEPARATOR}\nMSG: {dependency}\n' + text_of(dependency, depth - 1)
        return text

    return text_of(type_name, 50)


def type_description_hash(type_name: str) -> str:
    """``RIHS01_...`` hash of a type from its installed ``.json`` description, or ``''``."""
    try:
        path = _interface_file(type_name, '.json')
        if path is None:
            return ''
        package, kind, name = _split_type(type_name)
        full = f'{package}/{kind}/{name}'
        for entry in json.loads(path.read_text(encoding='utf-8')).get('type_hashes', []):
            if entry.get('type_name') == full:
                return str(entry.get('hash_string', ''))
    except (OSError, ValueError, AttributeError):
        pass
    return ''


def _duration_dict(duration) -> dict[str, int]:
    nanoseconds = getattr(duration, 'nanoseconds', duration)
    nanoseconds = _INFINITE_NS if nanoseconds is None else int(nanoseconds)
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_profile_dict(profile) -> dict:
    """rosbag2's description of one QoS profile (an rclpy ``QoSProfile``, duck-typed).

    Policies are the rmw short names (``keep_last``, ``reliable``, ``transient_local``, ...,
    ``unknown``), durations ``{sec, nsec}`` with rmw's infinity ``{9223372036, 854775807}``.
    """
    def name(policy) -> str:
        key = getattr(policy, 'short_key', None)
        return str(key) if key else str(policy).lower()

    return {
        'history': name(profile.history),
        'depth': int(profile.depth),
        'reliability': name(profile.reliability),
        'durability': name(profile.durability),
        'deadline': _duration_dict(profile.deadline),
        'lifespan': _duration_dict(profile.lifespan),
        'liveliness': name(profile.liveliness),
        'liveliness_lease_duration': _duration_dict(profile.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles: Sequence[Mapping]) -> str:
    """The channel metadata ``offered_qos_profiles``: a YAML list laid out as yaml-cpp dumps it.

    An empty list (no publisher known) is ``[]``.
    """
    if not profiles:
        return '[]'
    lines = []
    for profile in profiles:
        prefix = '- '
        for key, value in profile.items():
            if isinstance(value, Mapping):
                lines.append(f'{prefix}{key}:')
                lines.extend(f'    {k}: {_yaml_scalar(v)}' for k, v in value.items())
            else:
                lines.append(f'{prefix}{key}: {_yaml_scalar(value)}')
            prefix = '  '
    return '\n'.join(lines)


def _yaml_scalar(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def parse_qos_profiles(text: str) -> list[dict]:
    """Parse ``offered_qos_profiles`` (ours, rosbag2's of any version); ``[]`` if unusable."""
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    if isinstance(value, list):
        return [v for v in value if isinstance(v, dict)]
    return []


def serialize(message) -> bytes:
    """CDR bytes of a ROS message (rclpy's serialization, the bytes DDS carries)."""
    from rclpy.serialization import serialize_message
    return serialize_message(message)


_DECODERS: dict = {}


def decode(message: BagMessage):
    """Decode a message from the schema stored in the bag.

    ``mcap-ros2-support``'s decoder builds it from the bag's own ``ros2msg`` text, so a bag stays
    readable whatever message packages are installed; without that package, rclpy's
    deserialization with the installed type is used instead.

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
    try:
        from mcap_ros2._dynamic import generate_dynamic
    except ImportError:
        generate_dynamic = None
    if generate_dynamic is not None:
        try:
            return generate_dynamic(channel.schema_name, channel.schema_data.decode())[
                channel.schema_name]
        except Exception as error:  # the vendored parser raises many types on bad text
            raise BagError(f'{channel.topic}: schema {channel.schema_name} does not parse '
                           f'({error})') from None
    try:
        import importlib

        from rclpy.serialization import deserialize_message
        package, kind, name = _split_type(channel.schema_name)
        cls = getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ImportError, AttributeError, ValueError):
        raise BagError(f'{channel.topic}: no decoder for {channel.schema_name} (install '
                       'mcap-ros2-support or the message package)') from None
    return lambda data: deserialize_message(data, cls)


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


def _type_name_of(message_or_class) -> str:
    cls = message_or_class if isinstance(message_or_class, type) else type(message_or_class)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'


# --------------------------------------------------------------------------------------------
# Writing


_COMPRESSIONS = ('zstd', 'lz4', 'none')
_MESSAGE_RECORD = struct.Struct('<BQHIQQ')


@dataclass
class _Topic:
    channel_id: int
    type_name: str
    qos: list
    type_hash: str
    count: int = 0


class BagWriter:
    """Write one rosbag2-compatible MCAP file; never overwrites an existing one.

    Parameters
    ----------
    path : str or Path
        File to create (parent directories are created). It must not exist.
    chunk_size : int
        A chunk is closed once it holds this many bytes of records (uncompressed);
        :meth:`flush` closes it earlier.
    compression : {'zstd', 'lz4', 'none'}
        Chunk compression.
    library : str, optional
        The header's writer identification.
    ros_distro : str, optional
        For rosbag2's metadata; ``$ROS_DISTRO`` or ``jazzy`` by default.

    Raises
    ------
    BagError
        If the file exists or cannot be created.

    Notes
    -----
    Records are built with :mod:`mcap.records` (the ``mcap`` library's own encoders) except the
    message record, packed directly: the library's general path costs about 20 us a message,
    several times the rest of the recorder's work. The layout (chunks with CRCs followed by their
    message indexes, summary with repeated schemas and channels, statistics, chunk and metadata
    indexes, summary offsets) is that of :class:`mcap.writer.Writer`. Data reach the file only
    when a chunk is closed: what a killed writer loses is the open chunk.
    """

    def __init__(self, path, *, chunk_size: int = 4 << 20, compression: str = 'zstd',
                 library: str | None = None, ros_distro: str | None = None) -> None:
        if compression not in _COMPRESSIONS:
            raise ValueError(f"compression {compression!r} must be one of {', '.join(_COMPRESSIONS)}")
        if chunk_size < 1:
            raise ValueError(f'chunk_size {chunk_size!r} must be positive')
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.compression = compression
        self.ros_distro = ros_distro or os.environ.get('ROS_DISTRO') or 'jazzy'
        if compression == 'zstd':
            import zstandard
            self._compress = zstandard.ZstdCompressor(level=3).compress
        elif compression == 'lz4':
            import lz4.frame
            self._compress = lz4.frame.compress
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, 'xb')
        except FileExistsError:
            raise BagError(f'{self.path} already exists (bags are never overwritten)') from None
        except OSError as error:
            raise BagError(f'cannot create {self.path}: {error.strerror or error}') from None
        self._offset = 0
        self._crc = 0
        self._schemas: dict[str, int] = {}
        self._schema_records: list[records.Schema] = []
        self._channel_records: list[records.Channel] = []
        self._topics: dict[str, _Topic] = {}
        self._counts: dict[int, int] = {}
        self._chunk_indexes: list[records.ChunkIndex] = []
        self._metadata_indexes: list[records.MetadataIndex] = []
        self._closed = False
        self.message_count = 0
        self.chunks_flushed = 0
        self._written_start: int | None = None
        self._written_end: int | None = None
        self._new_chunk()
        self._emit(_MAGIC)
        self._emit(_encode(records.Header(profile=PROFILE, library=library or _library())))
        self._file.flush()

    # -- low level

    def _emit(self, data: bytes) -> None:
        self._file.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._offset += len(data)

    def _new_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = None
        self._chunk_end = None
        self._chunk_index: dict[int, list] = {}

    def _close_chunk(self) -> None:
        if not self._chunk_messages:
            return  # schemas and channels stay pending until a message joins them
        data = bytes(self._chunk)
        compressed = data if self.compression == 'none' else self._compress(data)
        chunk = records.Chunk(
            compression='' if self.compression == 'none' else self.compression,
            data=compressed, message_start_time=self._chunk_start,
            message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data))
        chunk_bytes = _encode(chunk)
        chunk_offset = self._offset
        self._emit(chunk_bytes)
        index_offsets = {}
        index_bytes = bytearray()
        for channel_id, entries in self._chunk_index.items():
            index_offsets[channel_id] = self._offset + len(index_bytes)
            index_bytes += _encode(records.MessageIndex(channel_id=channel_id, records=entries))
        self._emit(bytes(index_bytes))
        self._chunk_indexes.append(records.ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_offset, chunk_length=len(chunk_bytes),
            message_index_offsets=index_offsets, message_index_length=len(index_bytes),
            compression=chunk.compression, compressed_size=len(compressed),
            uncompressed_size=len(data)))
        self.chunks_flushed += 1
        if self._written_start is None:
            self._written_start, self._written_end = self._chunk_start, self._chunk_end
        else:
            self._written_start = min(self._written_start, self._chunk_start)
            self._written_end = max(self._written_end, self._chunk_end)
        self._new_chunk()

    # -- topics and messages

    def add_topic(self, topic: str, type_name: str, offered_qos_profiles: Sequence[Mapping] = (),
                  definition: str | None = None, type_hash: str | None = None) -> int:
        """Register a topic (schema once per type, one channel per topic); return its channel id.

        Parameters
        ----------
        topic : str
            Absolute topic name, e.g. ``'/flm/joint_states'``.
        type_name : str
            ``'sensor_msgs/msg/JointState'``.
        offered_qos_profiles : sequence of dict
            The publishers' QoS (:func:`qos_profile_dict`).
        definition : str, optional
            The ``ros2msg`` text; by default :func:`message_definition` of the type. If the
            ``.msg`` files are not installed, the schema is left empty with encoding ``''``
            rather than failing the recording.
        type_hash : str, optional
            ``RIHS01_...``; by default from the installed type description.
        """
        existing = self._topics.get(topic)
        if existing is not None:
            if existing.type_name != type_name:
                raise ValueError(f'topic {topic} already registered as {existing.type_name}')
            return existing.channel_id
        schema_id = self._schemas.get(type_name)
        if schema_id is None:
            encoding = SCHEMA_ENCODING
            if definition is None:
                try:
                    definition = message_definition(type_name)
                except (OSError, ValueError):
                    definition, encoding = '', ''
            schema_id = len(self._schema_records) + 1
            schema = records.Schema(id=schema_id, name=type_name, encoding=encoding,
                                    data=definition.encode())
            self._schema_records.append(schema)
            self._schemas[type_name] = schema_id
            self._chunk += _encode(schema)
        qos = [dict(p) for p in offered_qos_profiles]
        if type_hash is None:
            type_hash = type_description_hash(type_name)
        channel_id = len(self._channel_records) + 1
        channel = records.Channel(
            id=channel_id, schema_id=schema_id, topic=topic, message_encoding=MESSAGE_ENCODING,
            metadata={'offered_qos_profiles': qos_profiles_yaml(qos), 'topic_type_hash': type_hash})
        self._channel_records.append(channel)
        self._chunk += _encode(channel)
        self._topics[topic] = _Topic(channel_id, type_name, qos, type_hash)
        return channel_id

    def channel_id(self, topic: str) -> int | None:
        """Channel id of a registered topic, or None."""
        entry = self._topics.get(topic)
        return None if entry is None else entry.channel_id

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: type}`` registered so far."""
        return {name: t.type_name for name, t in self._topics.items()}

    def write(self, channel_id: int, log_time: int, publish_time: int, data: bytes,
              sequence: int = 0) -> None:
        """Append one serialized message (times in integer nanoseconds)."""
        chunk = self._chunk
        entries = self._chunk_index.get(channel_id)
        if entries is None:
            if not 0 < channel_id <= len(self._channel_records):
                raise ValueError(f'channel {channel_id} is not registered')
            entries = self._chunk_index[channel_id] = []
        entries.append((log_time, len(chunk)))
        chunk += _MESSAGE_RECORD.pack(_MESSAGE, 22 + len(data), channel_id, sequence & 0xFFFFFFFF,
                                      log_time, publish_time)
        chunk += data
        self._chunk_messages += 1
        if self._chunk_start is None:
            self._chunk_start = self._chunk_end = log_time
        elif log_time < self._chunk_start:
            self._chunk_start = log_time
        elif log_time > self._chunk_end:
            self._chunk_end = log_time
        self.message_count += 1
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        if len(chunk) >= self.chunk_size:
            self.flush()

    def write_message(self, topic: str, message, log_time: int, publish_time: int | None = None,
                      sequence: int = 0) -> None:
        """Serialize a ROS message and write it, registering the topic on first use."""
        channel = self.channel_id(topic)
        if channel is None:
            channel = self.add_topic(topic, _type_name_of(message))
        self.write(channel, log_time, log_time if publish_time is None else publish_time,
                   serialize(message), sequence)

    def add_metadata(self, name: str, data: Mapping[str, object]) -> None:
        """Write a metadata record now (values converted to strings)."""
        record = _encode(records.Metadata(name=name,
                                          metadata={str(k): str(v) for k, v in data.items()}))
        self._metadata_indexes.append(records.MetadataIndex(offset=self._offset,
                                                            length=len(record), name=name))
        self._emit(record)

    @property
    def unflushed_messages(self) -> int:
        """Messages in the open chunk (in memory only)."""
        return self._chunk_messages

    def flush(self) -> None:
        """Close the open chunk and hand everything written so far to the operating system."""
        self._close_chunk()
        self._file.flush()

    @property
    def size(self) -> int:
        """Bytes in the file plus the open chunk (uncompressed)."""
        return self._offset + len(self._chunk)

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    # -- finishing

    def rosbag2_metadata(self) -> str:
        """rosbag2's ``metadata.yaml`` content for this file so far (version 9)."""
        start, end = self._log_span()
        duration = end - start
        topics = [{
            'topic_metadata': {
                'name': name,
                'type': t.type_name,
                'serialization_format': MESSAGE_ENCODING,
                'offered_qos_profiles': t.qos,
                'type_description_hash': t.type_hash,
            },
            'message_count': self._counts.get(t.channel_id, 0),
        } for name, t in self._topics.items()]
        info = {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.path.name],
            'files': [{'path': self.path.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': self.message_count}],
            'custom_data': None,
            'ros_distro': self.ros_distro,
        }
        return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)

    @property
    def first_log_time(self) -> int | None:
        """Earliest log time written so far (ns), None before the first message."""
        candidates = [t for t in (self._written_start, self._chunk_start) if t is not None]
        return min(candidates) if candidates else None

    @property
    def last_log_time(self) -> int | None:
        """Latest log time written so far (ns), None before the first message."""
        candidates = [t for t in (self._written_end, self._chunk_end) if t is not None]
        return max(candidates) if candidates else None

    def _log_span(self) -> tuple[int, int]:
        first = self.first_log_time
        return (0, 0) if first is None else (first, self.last_log_time)

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, the summary and the footer; close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self._close_chunk()
            if self._chunk:
                # Schemas and channels no message followed: written as they are, outside chunks.
                self._emit(bytes(self._chunk))
                self._chunk = bytearray()
            self.add_metadata('rosbag2', {'serialized_metadata': self.rosbag2_metadata()})
            self._emit(_encode(records.DataEnd(data_section_crc=self._crc)))
            self._write_summary()
        finally:
            self._file.close()

    def _write_summary(self) -> None:
        summary_start = self._offset
        groups = [
            (_SCHEMA, self._schema_records),
            (_CHANNEL, self._channel_records),
            (_STATISTICS, [self._statistics()]),
            (_CHUNK_INDEX, self._chunk_indexes),
            (_METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = []
        for opcode, group in groups:
            if not group:
                continue
            start = len(summary)
            for record in group:
                summary += _encode(record)
            offsets.append(records.SummaryOffset(group_opcode=opcode,
                                                 group_start=summary_start + start,
                                                 group_length=len(summary) - start))
        summary_offset_start = summary_start + len(summary)
        for offset in offsets:
            summary += _encode(offset)
        footer_head = struct.pack('<BQQQ', _FOOTER, 20, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._emit(bytes(summary))
        self._emit(_encode(records.Footer(summary_start=summary_start,
                                          summary_offset_start=summary_offset_start,
                                          summary_crc=summary_crc)))
        self._emit(_MAGIC)

    def _statistics(self) -> records.Statistics:
        start, end = self._log_span()
        return records.Statistics(
            message_count=self.message_count, schema_count=len(self._schema_records),
            channel_count=len(self._channel_records), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=start, message_end_time=end,
            channel_message_counts=dict(self._counts))

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _encode(record) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return builder.end()


def _library() -> str:
    try:
        from importlib.metadata import version
        mcap_version = version('mcap')
    except Exception:
        mcap_version = '?'
    return f'flm_bringup; mcap-python/{mcap_version}'


# --------------------------------------------------------------------------------------------
# Reading


@dataclass(frozen=True)
class Channel:
    """A channel and its schema."""

    id: int
    topic: str
    message_encoding: str
    metadata: dict
    schema_id: int
    schema_name: str
    schema_encoding: str
    schema_data: bytes

    @property
    def type_name(self) -> str:
        """The ROS type, e.g. ``'sensor_msgs/msg/JointState'``."""
        return self.schema_name

    @property
    def is_ros2(self) -> bool:
        """True for CDR messages with a ``ros2msg`` schema (the only kind we decode)."""
        return self.message_encoding == MESSAGE_ENCODING and self.schema_encoding == SCHEMA_ENCODING

    @property
    def offered_qos_profiles(self) -> list[dict]:
        """The recorded publishers' QoS, parsed."""
        return parse_qos_profiles(self.metadata.get('offered_qos_profiles', ''))


class BagMessage:
    """One recorded message: its channel, times (ns), publisher sequence and CDR bytes."""

    __slots__ = ('channel', 'log_time', 'publish_time', 'sequence', 'data')

    def __init__(self, channel: Channel, log_time: int, publish_time: int, sequence: int,
                 data: bytes) -> None:
        self.channel = channel
        self.log_time = log_time
        self.publish_time = publish_time
        self.sequence = sequence
        self.data = data

    @property
    def topic(self) -> str:
        """The channel's topic."""
        return self.channel.topic

    def __repr__(self) -> str:
        return (f'BagMessage({self.channel.topic!r}, log_time={self.log_time}, '
                f'{len(self.data)} bytes)')


class _CorruptError(Exception):
    pass


class BagReader:
    """Sequential reader of one MCAP file.

    Opening checks that the path is a readable, non-empty MCAP file; :meth:`messages` then scans
    it. After a full scan, :attr:`complete` tells whether the data section ended properly and
    :attr:`warning` says, for a truncated file, how much was recovered.

    Parameters
    ----------
    path : str or Path
        The bag.

    Raises
    ------
    BagError
        If the file is missing, unreadable, empty or not MCAP.
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        try:
            with open(self.path, 'rb') as stream:
                self.size = os.fstat(stream.fileno()).st_size
                if self.size == 0:
                    raise BagError(f'{self.path} is empty (0 bytes)')
                # A mapping, not a copy: a long bag costs address space, not memory.
                self._data = mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ)
        except IsADirectoryError:
            raise BagError(f'{self.path} is a directory, not an MCAP file') from None
        except (OSError, ValueError) as error:
            reason = getattr(error, 'strerror', None) or error
            raise BagError(f'cannot read {self.path}: {reason}') from None
        if self._data[:8] != _MAGIC:
            if _MAGIC.startswith(self._data[:8]):
                raise BagError(f'{self.path} is truncated inside the MCAP magic ({self.size} bytes)')
            raise BagError(f'{self.path} is not an MCAP file (no MCAP magic at the start)')
        # A file that ends in a footer and the magic was finished: nothing in it may run short.
        tail = self._data[-(8 + 29):]
        self._finished = (len(tail) == 37 and tail.endswith(_MAGIC) and tail[0] == _FOOTER
                          and struct.unpack_from('<Q', tail, 1)[0] == 20)
        self.profile = ''
        self.library = ''
        self.channels: dict[int, Channel] = {}
        self.metadata: list[tuple[str, dict]] = []
        self.complete = False
        self.truncated_at: int | None = None
        self.chunks = 0
        self.message_count = 0
        self.warning: str | None = None
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._first_log: int | None = None
        self._last_log: int | None = None

    # -- public API

    def messages(self, topics: Iterable[str] | None = None,
                 log_time_order: bool = False, window_ns: int = 5_000_000_000,
                 ) -> Iterator[BagMessage]:
        """Yield the messages of the data section.

        Parameters
        ----------
        topics : iterable of str or callable, optional
            Only these topics, or the topics for which ``topics(name)`` is true (others are
            skipped without copying).
        log_time_order : bool
            Yield in ``log_time`` order using a reordering window of ``window_ns`` instead of
            file order (exact unless a message was written more than the window late).
        window_ns : int
            Reordering window (ns).

        Raises
        ------
        BagError
            At the first corrupt record, with its offset.
        """
        if topics is None or callable(topics):
            wanted = topics
        else:
            names = frozenset(topics)
            wanted = names.__contains__
        stream = self._scan(wanted)
        if not log_time_order:
            yield from stream
            return
        heap: list = []
        counter = 0
        newest = None
        for message in stream:
            heapq.heappush(heap, (message.log_time, counter, message))
            counter += 1
            if newest is None or message.log_time > newest:
                newest = message.log_time
            while heap and heap[0][0] <= newest - window_ns:
                yield heapq.heappop(heap)[2]
        while heap:
            yield heapq.heappop(heap)[2]

    @property
    def log_time_span(self) -> tuple[int, int] | None:
        """``(first, last)`` log time of the messages scanned so far (ns)."""
        if self._first_log is None:
            return None
        return self._first_log, self._last_log

    # -- scanning

    def _scan(self, wanted) -> Iterator[BagMessage]:
        data = self._data
        size = self.size
        view = memoryview(data)
        offset = 8
        crc = zlib.crc32(_MAGIC)
        first = True
        released = 0
        try:
            while True:
                if offset - released >= _RELEASE_BYTES:
                    released = self._release(released, offset)
                if offset + 9 > size:
                    self._truncated(offset, first)
                    return
                opcode, length = _RECORD_HEAD.unpack_from(data, offset)
                body_start = offset + 9
                body_end = body_start + length
                if body_end > size:
                    self._truncated(offset, first)
                    return
                body = view[body_start:body_end]
                if first:
                    if opcode != _HEADER:
                        raise _CorruptError(f'first record has opcode 0x{opcode:02x}, not a header')
                    self.profile, pos = _string(body, 0)
                    self.library, pos = _string(body, pos)
                    first = False
                elif opcode == _DATA_END:
                    if length < 4:
                        raise _CorruptError('data end record is too short')
                    expected = struct.unpack_from('<I', body, 0)[0]
                    if expected and expected != crc:
                        raise _CorruptError('the data section fails its CRC check')
                    self._check_summary(body_end)
                    self.complete = True
                    return
                elif opcode == _CHUNK:
                    yield from self._chunk(body, wanted)
                    self.chunks += 1
                elif opcode in (_SCHEMA, _CHANNEL):
                    self._definition(opcode, body)
                elif opcode == _MESSAGE:
                    message = self._message(body, wanted)
                    if message is not None:
                        yield message
                elif opcode == _METADATA:
                    name, pos = _string(body, 0)
                    values, pos = _string_map(body, pos)
                    self.metadata.append((name, values))
                elif opcode in _DATA_SECTION or opcode >= 0x80:
                    pass  # message indexes, attachments, private records: nothing we need
                else:
                    # Summary records or a footer before the data end, reserved opcodes: the
                    # spec allows none of them here.
                    raise _CorruptError(f'record opcode 0x{opcode:02x} is not allowed in the data '
                                        'section')
                crc = zlib.crc32(view[offset:body_end], crc)
                offset = body_end
        except _CorruptError as error:
            raise BagError(f'{self.path} is corrupt at byte {offset} of {self.size}: {error}') from None
        except (struct.error, UnicodeDecodeError, ValueError, IndexError, OverflowError,
                MemoryError) as error:
            raise BagError(f'{self.path} is corrupt at byte {offset} of {self.size}: '
                           f'malformed record ({error})') from None

    def _release(self, start: int, end: int) -> int:
        """Drop the mapped pages of ``[start, end)`` from this process; return the new start.

        The scan reads the file once, front to back: without this every page read stays in the
        process's resident set (a long bag's whole size). The pages stay in the page cache, and
        reading them again (the summary, another scan) maps them back in.
        """
        end -= end % mmap.PAGESIZE
        if end > start and _MADV_DONTNEED is not None:
            try:
                self._data.madvise(_MADV_DONTNEED, start, end - start)
            except (OSError, ValueError):
                return end  # only a hint
        return max(start, end)

    def _truncated(self, offset: int, before_header: bool) -> None:
        if self._finished:
            raise _CorruptError('a record runs past the footer')
        if before_header:
            raise _CorruptError('truncated or garbled before the end of its header record')
        self.truncated_at = offset
        span = self.log_time_span
        covered = f', {(span[1] - span[0]) * 1e-9:.3f} s of log time' if span else ''
        torn = self.size - offset
        tail = (f'the last {torn} of {self.size} bytes (an unfinished record) were dropped' if torn
                else 'the file ends after its last whole chunk')
        self.warning = (
            f'{self.path} is truncated (no summary or footer; a killed recorder?): recovered '
            f'{self.message_count} messages in {self.chunks} whole chunks{covered}; {tail}')

    def _check_summary(self, offset: int) -> None:
        """Check the summary and footer after the data end; a truncated summary is only noted."""
        data, size = self._data, self.size
        summary_start = offset
        while offset + 9 <= size:
            opcode, length = _RECORD_HEAD.unpack_from(data, offset)
            end = offset + 9 + length
            if end > size:
                if opcode == _FOOTER and size - offset == 9 + 20 + 8:
                    raise _CorruptError('the footer record has a wrong length')
                break
            if opcode == _FOOTER:
                if length < 20:
                    raise _CorruptError('footer record is too short')
                start, offsets_start, summary_crc = struct.unpack_from('<QQI', data, offset + 9)
                if summary_crc:
                    covered = data[start:offset] if start else b''
                    actual = zlib.crc32(data[offset:offset + 9 + 16], zlib.crc32(covered))
                    if actual != summary_crc:
                        raise _CorruptError('the summary section fails its CRC check')
                tail = bytes(data[end:])
                if tail == _MAGIC:
                    return
                if len(tail) < 8 and _MAGIC.startswith(tail):
                    self.warning = (f'{self.path} is truncated in its closing magic, but its data '
                                    f'section is complete: all {self.message_count} messages read')
                    return
                raise _CorruptError('the file does not end with the MCAP magic after its footer')
            if opcode not in _SUMMARY_SECTION and opcode < 0x80:
                raise _CorruptError(f'invalid record opcode 0x{opcode:02x} in the summary')
            offset = end
        if self._finished or (size - offset == 8 and data[offset:] == _MAGIC):
            raise _CorruptError('the summary section is malformed')
        self.warning = (f'{self.path} lacks its summary or footer after byte {summary_start}, '
                        f'but its data section is complete: all {self.message_count} messages read')

    def _definition(self, opcode: int, body) -> None:
        if opcode == _SCHEMA:
            schema_id = struct.unpack_from('<H', body, 0)[0]
            name, pos = _string(body, 2)
            encoding, pos = _string(body, pos)
            data, pos = _bytes(body, pos)
            if schema_id == 0:
                raise _CorruptError('schema id 0 is reserved')
            self._schemas[schema_id] = (name, encoding, data)
            return
        channel_id, schema_id = struct.unpack_from('<HH', body, 0)
        topic, pos = _string(body, 4)
        encoding, pos = _string(body, pos)
        metadata, pos = _string_map(body, pos)
        if schema_id == 0:
            schema = ('', '', b'')
        elif schema_id in self._schemas:
            schema = self._schemas[schema_id]
        else:
            raise _CorruptError(f'channel {topic!r} refers to undefined schema {schema_id}')
        self.channels[channel_id] = Channel(channel_id, topic, encoding, metadata, schema_id,
                                            *schema)

    def _message(self, record, wanted) -> BagMessage | None:
        if len(record) < 22:
            raise _CorruptError('message record is too short')
        channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(record, 0)
        channel = self.channels.get(channel_id)
        if channel is None:
            raise _CorruptError(f'message on undefined channel {channel_id}')
        self.message_count += 1
        if self._first_log is None or log_time < self._first_log:
            self._first_log = log_time
        if self._last_log is None or log_time > self._last_log:
            self._last_log = log_time
        if wanted is not None and not wanted(channel.topic):
            return None
        return BagMessage(channel, log_time, publish_time, sequence, bytes(record[22:]))

    def _chunk(self, body, wanted) -> Iterator[BagMessage]:
        uncompressed_size, uncompressed_crc = struct.unpack_from('<QI', body, 16)
        compression, pos = _string(body, 28)
        (records_length,) = struct.unpack_from('<Q', body, pos)
        pos += 8
        if pos + records_length > len(body):
            raise _CorruptError('chunk records run past the chunk')
        if uncompressed_size > _MAX_CHUNK_BYTES:
            raise _CorruptError(f'chunk claims {uncompressed_size} bytes uncompressed')
        compressed = body[pos:pos + records_length]
        records = _decompress(compression, compressed, uncompressed_size)
        if len(records) != uncompressed_size:
            raise _CorruptError(f'chunk decompresses to {len(records)} bytes, not {uncompressed_size}')
        if uncompressed_crc and zlib.crc32(records) != uncompressed_crc:
            raise _CorruptError('chunk fails its CRC check')
        pending = []
        view = memoryview(records)
        inner = 0
        total = len(records)
        while inner < total:
            if inner + 9 > total:
                raise _CorruptError('chunk ends inside a record header')
            opcode, length = _RECORD_HEAD.unpack_from(records, inner)
            start = inner + 9
            end = start + length
            if end > total:
                raise _CorruptError('a record runs past the end of its chunk')
            if opcode == _MESSAGE:
                message = self._message(view[start:end], wanted)
                if message is not None:
                    pending.append(message)
            elif opcode in (_SCHEMA, _CHANNEL):
                self._definition(opcode, view[start:end])
            elif opcode < 0x80:
                raise _CorruptError(f'record opcode 0x{opcode:02x} is not allowed in a chunk')
            inner = end
        # Messages of a chunk are released only once the whole chunk has checked out.
        yield from pending


def _decompress(compression: str, data, size: int) -> bytes:
    if compression == '':
        return bytes(data)
    if compression == 'zstd':
        import zstandard
        try:
            return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
        except zstandard.ZstdError as error:
            raise _CorruptError(f'zstd chunk does not decompress ({error})') from None
    if compression == 'lz4':
        import lz4.frame
        try:
            return lz4.frame.decompress(bytes(data))
        except RuntimeError as error:
            raise _CorruptError(f'lz4 chunk does not decompress ({error})') from None
    raise _CorruptError(f'unknown chunk compression {compression!r}')


def _string(buffer, pos: int) -> tuple[str, int]:
    (length,) = struct.unpack_from('<I', buffer, pos)
    pos += 4
    if pos + length > len(buffer):
        raise _CorruptError('a string runs past its record')
    return bytes(buffer[pos:pos + length]).decode('utf-8'), pos + length


def _bytes(buffer, pos: int) -> tuple[bytes, int]:
    (length,) = struct.unpack_from('<I', buffer, pos)
    pos += 4
    if pos + length > len(buffer):
        raise _CorruptError('a byte array runs past its record')
    return bytes(buffer[pos:pos + length]), pos + length


def _string_map(buffer, pos: int) -> tuple[dict, int]:
    (length,) = struct.unpack_from('<I', buffer, pos)
    pos += 4
    end = pos + length
    if end > len(buffer):
        raise _CorruptError('a string map runs past its record')
    out = {}
    while pos < end:
        key, pos = _string(buffer, pos)
        value, pos = _string(buffer, pos)
        out[key] = value
    if pos != end:
        raise _CorruptError('a string map overruns its length')
    return out, pos


@dataclass
class Bag:
    """Everything in one bag, loaded (see :func:`read_bag`)."""

    path: Path
    size: int
    profile: str
    library: str
    channels: dict[int, Channel]
    messages: list[BagMessage]
    metadata: list[tuple[str, dict]] = field(default_factory=list)
    complete: bool = True
    chunks: int = 0
    warning: str | None = None

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: type}`` of every channel."""
        return {c.topic: c.schema_name for c in self.channels.values()}

    def by_topic(self, topic: str) -> list[BagMessage]:
        """The messages of one topic, in file order."""
        return [m for m in self.messages if m.channel.topic == topic]


def read_bag(path, topics: Iterable[str] | None = None, log_time_order: bool = False) -> Bag:
    """Read a whole bag into memory.

    Parameters
    ----------
    path : str or Path
        The bag.
    topics : iterable of str or callable, optional
        Keep only these topics' messages (channels of all topics are still listed).
    log_time_order : bool
        Sort messages by log time (see :meth:`BagReader.messages`).

    Returns
    -------
    Bag
        ``warning`` is set if the file was truncated.

    Raises
    ------
    BagError
        If the file is missing, unreadable, empty, not MCAP or corrupt.
    """
    reader = BagReader(path)
    messages = list(reader.messages(topics, log_time_order=log_time_order))
    return Bag(reader.path, reader.size, reader.profile, reader.library, dict(reader.channels),
               messages, list(reader.metadata), reader.complete, reader.chunks, reader.warning)
