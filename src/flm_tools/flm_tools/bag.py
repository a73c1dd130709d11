"""MCAP bags as rosbag2 writes them, through the ``mcap`` library, and readers that recover truncated files.

Writing (:class:`BagWriter`) is :class:`mcap.writer.Writer` (profile ``ros2``, zstd or lz4
chunks with CRCs, message indexes, a summary, and the data-section CRC, so every byte of a bag
we wrote is covered by a check) plus what rosbag2's MCAP storage plugin (Jazzy) adds and no pip
package provides:

* one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``, holding the type's ``.msg``
  text followed by every dependency after a line of 80 ``=`` and ``MSG: pkg/Type``
  (:func:`message_definition`, the algorithm of rosbag2's ``LocalMessageDefinitionSource``; the
  files are found through :mod:`ament_index_python`);
* channels with message encoding ``cdr`` and the metadata ``offered_qos_profiles`` (the
  publishers' QoS as a YAML list, :func:`qos_profiles_yaml`) and ``topic_type_hash`` (the graph's
  ``TopicEndpointInfo.topic_type_hash``, which the recorder passes in);
* ``log_time`` = receive time, ``publish_time`` = send time (the caller supplies both);
* at :meth:`BagWriter.close`, rosbag2's ``rosbag2`` metadata record (``serialized_metadata``: the
  bag's ``metadata.yaml``, version 9, ``ros_distro``).

Reading (:class:`BagReader`, :func:`read_bag`) goes through the ``mcap`` library's readers. A
finished file (footer and magic at its end) has its summary CRC and data-section CRC checked
first, then its chunks are read one by one through the summary's chunk indexes
(:class:`mcap.reader.SeekingReader`'s summary, :class:`mcap.stream_reader.StreamReader` for the
records of each chunk), so memory stays one chunk whatever the bag's length. Any other file is
read front to back by :class:`~mcap.stream_reader.StreamReader` (which checks the chunk and
data-section CRCs): a file without summary and footer (a recorder killed mid-run) yields every
message of its whole chunks plus a one-line account of what was recovered. Every other problem
(not MCAP, empty, not a regular file, a chunk or record that fails its check) raises
:class:`BagError`, a :class:`~flm_core.errors.FlmUsageError`, so the ``flm`` commands print one
line and exit 2. :func:`bag_files` resolves a rosbag2-style folder (``metadata.yaml`` and its
``.mcap`` files) or the files of a split recording, which :class:`BagSetReader` reads as one.

Decoding (:func:`decode`) is mcap-ros2-support's public :class:`mcap_ros2.decoder.DecoderFactory`,
built from the bag's own ``ros2msg`` text. The analysis decodes its JointStates with
:class:`JointStateDecoder`, a hand decoder kept because decoding is its bottleneck: on 200 000
``flm/joint_states`` messages (``timeit``, this shared 2-core machine under its usual load) it
took 2.5 us a message, against 30.8 us for ``rclpy.serialization.deserialize_message`` and
25.0 us for mcap-ros2-support's decoder. A 10-minute 1 kHz bag has about 3 M JointStates the
analysis needs: rclpy would add about 85 s to a run that takes about 30 s. ``tests/bag`` checks
it against rclpy's deserialization.

This module has no rclpy import (``rclpy.serialization`` is imported only by
:func:`serialize`).
"""

from __future__ import annotations

import heapq
import io
import operator
import os
import re
import stat
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from mcap.exceptions import EndOfFile, InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.reader import SeekingReader
from mcap.records import (
    AttachmentIndex,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.records import Channel as McapChannel
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from flm_core.errors import BagError
from flm_ros_common.ament_prefix import MARKER_DIR, installed_prefixes

__all__ = [
    'PROFILE',
    'RECORDER_METADATA',
    'SCHEMA_ENCODING',
    'MESSAGE_ENCODING',
    'METADATA_VERSION',
    'BagError',
    'Channel',
    'BagMessage',
    'Bag',
    'BagWriter',
    'BagReader',
    'BagSetReader',
    'bag_files',
    'recorded_order',
    'split_groups',
    'open_bag',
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
#: Name of the metadata record the recorder writes when it opens a file: ``node``, ``started``,
#: ``file_index`` (the file's place in a split recording, 0 for the first), ``topics``, ...
RECORDER_METADATA = 'flm_recorder'
#: rosbag2's metadata.yaml version in Jazzy (offered_qos_profiles as a YAML list, string policies).
METADATA_VERSION = 9

_MAGIC = b'\x89MCAP0\r\n'
_SEPARATOR = '=' * 80
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
# rosbag2's MSG_FIELD_TYPE_REGEX: the type at the start of a line, before an optional [..] and a name.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_INFINITE_NS = 9223372036854775807
_FOOTER_OPCODE, _DATA_END_OPCODE = 0x02, 0x0F
#: Footer record (opcode, length, 20-byte body) plus the closing magic.
_FOOTER_TAIL = 9 + 20 + 8
#: A chunk that claims more than this uncompressed is treated as corrupt, not allocated.
_MAX_CHUNK_BYTES = 1 << 31
_CRC_BLOCK = 1 << 20


# --------------------------------------------------------------------------------------------
# Message definitions, type hashes and QoS, as rosbag2 records them


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f'type name {type_name!r} is not pkg/Type or pkg/msg/Type')


def _share_directory(package: str) -> Path | None:
    """``share/<package>`` from the ament index (this install's too, if AMENT_PREFIX_PATH lacks it)."""
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError:
        pass
    except (OSError, ValueError):
        pass  # no AMENT_PREFIX_PATH: a library call outside an flm executable
    # The ROS wheels install their share/ into the prefix our packages are installed in.
    for prefix in installed_prefixes():
        if (Path(prefix) / MARKER_DIR / package).is_file():
            return Path(prefix) / 'share' / package
    return None


def _interface_file(type_name: str, extension: str) -> Path | None:
    package, kind, name = _split_type(type_name)
    share = _share_directory(package)
    if share is None:
        return None
    path = share / kind / f'{name}{extension}'
    return path if path.is_file() else None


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
    """``RIHS01_...`` hash of an installed type, for writers without a ROS graph; ``''`` if unknown.

    The recorder takes the hash from the graph (``TopicEndpointInfo.topic_type_hash`` of the
    publishers); a bag written offline (tests, benchmarks) has no graph, so this reads the one
    rosidl generates next to the ``.msg`` file (``share/<pkg>/msg/<Type>.json``).
    """
    import json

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


def _type_name_of(message_or_class) -> str:
    cls = message_or_class if isinstance(message_or_class, type) else type(message_or_class)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'



# --------------------------------------------------------------------------------------------
# Writing


_COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                 'none': CompressionType.NONE}
#: Opcode, length and the message record's fixed fields: what a message adds to a chunk.
_MESSAGE_OVERHEAD = 9 + 22
_NO_TIME_FIRST, _NO_TIME_LAST = 1 << 64, -1


@dataclass
class _Topic:
    channel_id: int
    type_name: str
    qos: list
    type_hash: str


class BagWriter:
    """Write one rosbag2-compatible MCAP file with :class:`mcap.writer.Writer`; never overwrites.

    Parameters
    ----------
    path : str or Path
        File to create (parent directories are created). It must not exist.
    chunk_size : int
        A chunk is closed once it holds this many bytes of message records (uncompressed);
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
    The chunks are closed here (the mcap ``Writer`` is given no size limit of its own), so the
    counts the recorder reports (:attr:`chunks_flushed`, :attr:`unflushed_messages`,
    :attr:`size`) are exact. Data reach the file only when a chunk is closed: what a killed
    writer loses is the open chunk.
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
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, 'xb')
        except FileExistsError:
            raise BagError(f'{self.path} already exists (bags are never overwritten)') from None
        except OSError as error:
            raise BagError(f'cannot create {self.path}: {error.strerror or error}') from None
        self._writer = Writer(self._file, chunk_size=1 << 62,
                              compression=_COMPRESSIONS[compression], enable_crcs=True,
                              enable_data_crcs=True)
        self._add = self._writer.add_message
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._counts: dict[int, int] = {}
        self._closed = False
        self.chunks_flushed = 0
        self._chunk_messages = 0
        self._chunk_bytes = 0
        self._chunk_size = self.chunk_size
        # Sentinels that any time replaces, so a message costs two comparisons, no None test.
        self._first = _NO_TIME_FIRST
        self._last = _NO_TIME_LAST
        self._writer.start(profile=PROFILE, library=library or _library())
        self._file.flush()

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
            ``RIHS01_...`` as the graph reports it; by default :func:`type_description_hash`.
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
            schema_id = self._writer.register_schema(type_name, encoding, definition.encode())
            self._schemas[type_name] = schema_id
        qos = [dict(p) for p in offered_qos_profiles]
        if type_hash is None:
            type_hash = type_description_hash(type_name)
        channel_id = self._writer.register_channel(
            topic, MESSAGE_ENCODING, schema_id,
            {'offered_qos_profiles': qos_profiles_yaml(qos), 'topic_type_hash': type_hash})
        self._topics[topic] = _Topic(channel_id, type_name, qos, type_hash)
        self._counts[channel_id] = 0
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
        try:
            self._counts[channel_id] += 1
        except KeyError:
            raise ValueError(f'channel {channel_id} is not registered') from None
        self._add(channel_id, log_time, data, publish_time, sequence & 0xFFFFFFFF)
        if log_time > self._last:
            self._last = log_time
        if log_time < self._first:
            self._first = log_time
        self._chunk_messages += 1
        self._chunk_bytes += _MESSAGE_OVERHEAD + len(data)
        if self._chunk_bytes >= self._chunk_size:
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
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self._counts.values())

    @property
    def unflushed_messages(self) -> int:
        """Messages in the open chunk (in memory only)."""
        return self._chunk_messages

    def flush(self) -> None:
        """Close the open chunk and hand everything written so far to the operating system."""
        if self._chunk_messages:
            self.chunks_flushed += 1
        self._writer.flush()
        self._chunk_messages = 0
        self._chunk_bytes = 0

    @property
    def size(self) -> int:
        """Bytes in the file plus the open chunk (uncompressed)."""
        return self._file.tell() + self._chunk_bytes

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    # -- finishing

    def rosbag2_metadata(self) -> str:
        """rosbag2's ``metadata.yaml`` content for this file so far (version 9)."""
        start, end = self._log_span()
        duration = end - start
        count = self.message_count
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
            'message_count': count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.path.name],
            'files': [{'path': self.path.name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': count}],
            'custom_data': None,
            'ros_distro': self.ros_distro,
        }
        return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)

    @property
    def first_log_time(self) -> int | None:
        """Earliest log time written so far (ns), None before the first message."""
        return None if self._first == _NO_TIME_FIRST else self._first

    @property
    def last_log_time(self) -> int | None:
        """Latest log time written so far (ns), None before the first message."""
        return None if self._last == _NO_TIME_LAST else self._last

    def _log_span(self) -> tuple[int, int]:
        first = self.first_log_time
        return (0, 0) if first is None else (first, self.last_log_time)

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, the summary and the footer; close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
            self.add_metadata('rosbag2', {'serialized_metadata': self.rosbag2_metadata()})
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _library() -> str:
    try:
        from importlib.metadata import version
        mcap_version = version('mcap')
    except Exception:
        mcap_version = '?'
    return f'flm_tools; mcap-python/{mcap_version}'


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


class _WholeReads:
    """A file whose ``read(n)`` returns ``n`` bytes or raises :class:`EndOfFile`.

    The mcap stream reader accepts a short read inside a record (a truncated file would then be
    parsed from a partial chunk); this turns it into the end of file it is.
    """

    __slots__ = ('_read',)

    def __init__(self, stream) -> None:
        self._read = stream.read

    def read(self, size: int = -1) -> bytes:
        data = self._read(size)
        if size >= 0 and len(data) != size:
            raise EndOfFile()
        return data


_SUMMARY_RECORDS = (Schema, McapChannel, ChunkIndex, AttachmentIndex, Statistics, MetadataIndex,
                    SummaryOffset)
_EXCEPTIONS = (McapError, struct.error, UnicodeDecodeError, ValueError, IndexError, KeyError,
               OverflowError, MemoryError, TypeError)


class BagReader:
    """Reader of one MCAP file through the mcap library.

    Opening checks that the path is a readable, non-empty, regular MCAP file; :meth:`messages`
    then reads it. After a full read, :attr:`complete` tells whether the data section ended
    properly and :attr:`warning` says, for a truncated file, how much was recovered.

    Parameters
    ----------
    path : str or Path
        The bag.

    Raises
    ------
    BagError
        If the file is missing, unreadable, not a regular file, empty or not MCAP.
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        try:
            info = os.stat(self.path)
        except OSError as error:
            raise BagError(f'cannot read {self.path}: {error.strerror or error}') from None
        if stat.S_ISDIR(info.st_mode):
            raise BagError(f'{self.path} is a directory, not an MCAP file') from None
        if not stat.S_ISREG(info.st_mode):
            kind = 'a FIFO' if stat.S_ISFIFO(info.st_mode) else 'not a regular file'
            raise BagError(f'{self.path} is {kind}: a bag must be a regular file (it is read '
                           'twice, its end first)')
        self.size = info.st_size
        if self.size == 0:
            raise BagError(f'{self.path} is empty (0 bytes)')
        try:
            with open(self.path, 'rb') as stream:
                head = stream.read(8)
                stream.seek(max(0, self.size - _FOOTER_TAIL))
                tail = stream.read(_FOOTER_TAIL)
        except OSError as error:
            raise BagError(f'cannot read {self.path}: {error.strerror or error}') from None
        if head != _MAGIC:
            if _MAGIC.startswith(head):
                raise BagError(f'{self.path} is truncated inside the MCAP magic ({self.size} bytes)')
            raise BagError(f'{self.path} is not an MCAP file (no MCAP magic at the start)')
        # A file that ends in a footer and the magic was finished: nothing in it may run short.
        self._finished = (len(tail) == _FOOTER_TAIL and tail.endswith(_MAGIC)
                          and tail[0] == _FOOTER_OPCODE
                          and struct.unpack_from('<Q', tail, 1)[0] == 20
                          and self.size >= 8 + _FOOTER_TAIL)
        self._tail = tail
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
        self._offset = 0

    # -- public API

    def messages(self, topics: Iterable[str] | None = None,
                 log_time_order: bool = False, window_ns: int = 5_000_000_000,
                 ) -> Iterator[BagMessage]:
        """Yield the messages of the data section.

        Parameters
        ----------
        topics : iterable of str or callable, optional
            Only these topics, or the topics for which ``topics(name)`` is true (others are
            counted, not copied into :class:`BagMessage`).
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
        """``(first, last)`` log time of the messages read so far (ns)."""
        if self._first_log is None:
            return None
        return self._first_log, self._last_log

    # -- reading

    def _scan(self, wanted) -> Iterator[BagMessage]:
        try:
            with open(self.path, 'rb') as stream:
                indexed = self._summary(stream) if self._finished else None
                if indexed is not None:
                    yield from self._scan_indexed(stream, indexed, wanted)
                else:
                    stream.seek(0)
                    yield from self._scan_stream(stream, wanted)
        except _CorruptError as error:
            raise BagError(f'{self.path} is corrupt at byte {self._offset} of {self.size}: '
                           f'{error}') from None
        except CRCValidationError as error:
            what = 'chunk' if isinstance(error.record, Chunk) else 'data section'
            raise BagError(f'{self.path} is corrupt at byte {self._offset} of {self.size}: the '
                           f'{what} fails its CRC check') from None
        except _EXCEPTIONS as error:
            raise BagError(f'{self.path} is corrupt at byte {self._offset} of {self.size}: '
                           f'malformed record ({type(error).__name__}: {error})') from None
        except OSError as error:
            raise BagError(f'cannot read {self.path}: {error.strerror or error}') from None

    def _summary(self, stream):
        """Check a finished file's summary and data-section CRCs; its summary, or None.

        None sends the reader down the sequential path (no chunk index, or a layout other than
        the mcap Writer's).
        """
        footer_offset = self.size - _FOOTER_TAIL
        self._offset = footer_offset
        summary_start, _, summary_crc = struct.unpack_from('<QQI', self._tail, 9)
        if summary_start > footer_offset or (summary_start and summary_start < 8 + 13):
            raise _CorruptError('the footer points outside the file')
        if summary_crc:
            stream.seek(summary_start)
            covered = stream.read(footer_offset - summary_start) if summary_start else b''
            if zlib.crc32(self._tail[:9 + 16], zlib.crc32(covered)) != summary_crc:
                raise _CorruptError('the summary section fails its CRC check')
        data_end = summary_start or footer_offset
        stream.seek(data_end - 13)
        record = stream.read(13)
        if record[0] != _DATA_END_OPCODE or struct.unpack_from('<Q', record, 1)[0] != 4:
            return None
        (data_crc,) = struct.unpack_from('<I', record, 9)
        if data_crc:
            self._offset = data_end - 13
            stream.seek(0)
            crc, left = 0, data_end - 13
            while left:
                block = stream.read(min(left, _CRC_BLOCK))
                if not block:
                    raise _CorruptError('the file ends inside its data section')
                crc = zlib.crc32(block, crc)
                left -= len(block)
            if crc != data_crc:
                raise _CorruptError('the data section fails its CRC check')
        self._offset = summary_start
        stream.seek(0)
        reader = SeekingReader(stream, record_size_limit=self.size)
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            return None
        header = reader.get_header()
        self.profile, self.library = header.profile, header.library
        self.metadata.extend((m.name, dict(m.metadata)) for m in reader.iter_metadata())
        return summary

    def _scan_indexed(self, stream, summary, wanted) -> Iterator[BagMessage]:
        for schema in summary.schemas.values():
            self._definition(schema)
        for channel in summary.channels.values():
            self._definition(channel)
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            self._offset = index.chunk_start_offset
            if index.chunk_start_offset + index.chunk_length > self.size:
                raise _CorruptError('a chunk index points past the end of the file')
            stream.seek(index.chunk_start_offset)
            chunk = next(StreamReader(stream, skip_magic=True, emit_chunks=True,
                                      record_size_limit=index.chunk_length).records)
            if not isinstance(chunk, Chunk):
                raise _CorruptError('a chunk index does not point at a chunk')
            yield from self._chunk(chunk, wanted)
            self.chunks += 1
        self.complete = True

    def _scan_stream(self, stream, wanted) -> Iterator[BagMessage]:
        records = StreamReader(_WholeReads(stream), emit_chunks=True, validate_crcs=True,
                               record_size_limit=self.size).records
        first = True
        data_end = None
        footer = False
        while True:
            self._offset = stream.tell()
            try:
                record = next(records)
            except StopIteration:
                break
            except (EndOfFile, RecordLengthLimitExceeded):
                self._ended(first, data_end, footer)
                return
            except InvalidMagic:
                if footer:
                    raise _CorruptError('the file does not end with the MCAP magic after its '
                                        'footer') from None
                raise
            kind = type(record)
            if first:
                if kind is not Header:
                    raise _CorruptError(f'first record is a {kind.__name__}, not a header')
                self.profile, self.library = record.profile, record.library
                first = False
            elif data_end is None:
                if kind is Chunk:
                    yield from self._chunk(record, wanted)
                    self.chunks += 1
                elif kind is Message:
                    message = self._message(record, wanted)
                    if message is not None:
                        yield message
                elif kind is Schema or kind is McapChannel:
                    self._definition(record)
                elif kind is Metadata:
                    self.metadata.append((record.name, dict(record.metadata)))
                elif kind is DataEnd:
                    data_end = self._offset + 13
                    self.complete = True
                elif kind in _SUMMARY_RECORDS or kind is Footer or kind is Header:
                    raise _CorruptError(f'a {kind.__name__} record is not allowed in the data '
                                        'section')
            elif kind is Footer:
                footer = True
                self._check_summary_crc(stream, record, data_end)
            elif kind in _SUMMARY_RECORDS:
                if kind is Schema or kind is McapChannel:
                    self._definition(record)
            else:
                raise _CorruptError(f'a {kind.__name__} record is not allowed in the summary')
        if stream.tell() != self.size:
            raise _CorruptError('bytes follow the closing magic')

    def _check_summary_crc(self, stream, footer, data_end: int) -> None:
        footer_offset = self._offset
        if footer.summary_crc:
            position = stream.tell()
            start = footer.summary_start
            if start and not data_end <= start <= footer_offset:
                raise _CorruptError('the footer points outside the summary')
            stream.seek(start if start else footer_offset)
            covered = stream.read(footer_offset - start) if start else b''
            head = struct.pack('<BQQQ', _FOOTER_OPCODE, 20, footer.summary_start,
                               footer.summary_offset_start)
            stream.seek(position)
            if zlib.crc32(head, zlib.crc32(covered)) != footer.summary_crc:
                raise _CorruptError('the summary section fails its CRC check')

    def _ended(self, before_header: bool, data_end: int | None, footer: bool) -> None:
        """The file ends inside a record (or its length runs past the end)."""
        offset = self._offset
        if before_header:
            raise _CorruptError('truncated or garbled before the end of its header record')
        if footer:
            with open(self.path, 'rb') as stream:
                stream.seek(offset)
                rest = stream.read()
            if _MAGIC.startswith(rest):
                self.warning = (f'{self.path} is truncated in its closing magic, but its data '
                                f'section is complete: all {self.message_count} messages read')
                return
            raise _CorruptError('the file does not end with the MCAP magic after its footer')
        if self._finished or (data_end is not None and self._tail.endswith(_MAGIC)):
            raise _CorruptError('a record runs past the footer' if data_end is None
                                else 'the summary section is malformed')
        if data_end is not None:
            self.warning = (f'{self.path} lacks its summary or footer after byte {data_end}, '
                            f'but its data section is complete: all {self.message_count} '
                            'messages read')
            return
        self.truncated_at = offset
        span = self.log_time_span
        covered = f', {(span[1] - span[0]) * 1e-9:.3f} s of log time' if span else ''
        torn = self.size - offset
        tail = (f'the last {torn} of {self.size} bytes (an unfinished record) were dropped' if torn
                else 'the file ends after its last whole chunk')
        self.warning = (
            f'{self.path} is truncated (no summary or footer; a killed recorder?): recovered '
            f'{self.message_count} messages in {self.chunks} whole chunks{covered}; {tail}')

    def _definition(self, record) -> None:
        if isinstance(record, Schema):
            if record.id == 0:
                raise _CorruptError('schema id 0 is reserved')
            self._schemas.setdefault(record.id, (record.name, record.encoding, record.data))
            return
        if record.id in self.channels:
            return
        if record.schema_id == 0:
            schema = ('', '', b'')
        elif record.schema_id in self._schemas:
            schema = self._schemas[record.schema_id]
        else:
            raise _CorruptError(f'channel {record.topic!r} refers to undefined schema '
                                f'{record.schema_id}')
        self.channels[record.id] = Channel(record.id, record.topic, record.message_encoding,
                                           dict(record.metadata), record.schema_id, *schema)

    def _message(self, record, wanted) -> BagMessage | None:
        channel = self.channels.get(record.channel_id)
        if channel is None:
            raise _CorruptError(f'message on undefined channel {record.channel_id}')
        self.message_count += 1
        log_time = record.log_time
        if self._first_log is None or log_time < self._first_log:
            self._first_log = log_time
        if self._last_log is None or log_time > self._last_log:
            self._last_log = log_time
        if wanted is not None and not wanted(channel.topic):
            return None
        return BagMessage(channel, log_time, record.publish_time, record.sequence, record.data)

    def _chunk(self, chunk, wanted) -> list[BagMessage]:
        """The messages of one chunk, once all of it has checked out."""
        if chunk.uncompressed_size > _MAX_CHUNK_BYTES:
            raise _CorruptError(f'chunk claims {chunk.uncompressed_size} bytes uncompressed')
        data = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
        if len(data) != chunk.uncompressed_size:
            raise _CorruptError(f'chunk decompresses to {len(data)} bytes, not '
                                f'{chunk.uncompressed_size}')
        if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
            raise _CorruptError('chunk fails its CRC check')
        out = []
        channels = self.channels
        first, last = self._first_log, self._last_log
        count = 0
        keep: dict[int, bool] = {}
        buffer = io.BytesIO(data)
        records = StreamReader(buffer, skip_magic=True, record_size_limit=len(data)).records
        end = 0
        try:
            for record in records:
                end = buffer.tell()
                if type(record) is Message:
                    channel_id = record.channel_id
                    wanted_here = keep.get(channel_id)
                    if wanted_here is None:
                        channel = channels.get(channel_id)
                        if channel is None:
                            raise _CorruptError(f'message on undefined channel {channel_id}')
                        wanted_here = keep[channel_id] = wanted is None or bool(
                            wanted(channel.topic))
                    count += 1
                    log_time = record.log_time
                    if first is None or log_time < first:
                        first = log_time
                    if last is None or log_time > last:
                        last = log_time
                    if wanted_here:
                        out.append(BagMessage(channels[channel_id], log_time, record.publish_time,
                                              record.sequence, record.data))
                elif isinstance(record, (Schema, McapChannel)):
                    self._definition(record)
                else:
                    raise _CorruptError(f'a {type(record).__name__} record is not allowed in a '
                                        'chunk')
        except EndOfFile:
            # The records of a chunk end with its data: that is where the stream reader stops.
            if end != len(data):
                raise _CorruptError('a record runs past the end of its chunk') from None
        self.message_count += count
        self._first_log, self._last_log = first, last
        return out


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


def bag_files(path) -> list[Path]:
    """The MCAP files of one recording, in order.

    ``path`` may be one file; a rosbag2-style folder (its ``metadata.yaml`` lists the files in
    ``relative_file_paths``; without one, the folder's ``*.mcap`` files in their recorded order,
    :func:`recorded_order`); or the name a split recording was asked for (``run.mcap`` recorded
    as ``run_0.mcap``, ``run_1.mcap``, ...) when that file does not exist.

    Raises
    ------
    BagError
        If a folder holds no ``.mcap`` file or its ``metadata.yaml`` does not parse or lists a
        missing file.
    """
    path = Path(path)
    if path.is_dir():
        listing = path / 'metadata.yaml'
        if listing.is_file():
            try:
                info = yaml.safe_load(listing.read_text(encoding='utf-8'))
                names = info['rosbag2_bagfile_information']['relative_file_paths']
                files = [path / str(name) for name in names]
            except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
                raise BagError(f'{listing} is not a rosbag2 metadata file ({error})') from None
            missing = [str(f) for f in files if not f.exists()]
            if missing:
                raise BagError(f"{listing} lists {', '.join(missing)}, which do not exist")
        else:
            files = recorded_order(sorted(path.glob('*.mcap'), key=_split_order))
        if not files:
            raise BagError(f'{path} is a directory without .mcap files (nor a rosbag2 metadata.yaml '
                           'listing them)')
        return files
    if not path.exists() and path.suffix:
        pieces = []
        while (piece := path.with_name(f'{path.stem}_{len(pieces)}{path.suffix}')).exists():
            pieces.append(piece)
        if pieces:
            return recorded_order(pieces)
    return [path]


def _split_order(path: Path):
    stem, _, index = path.stem.rpartition('_')
    return (stem, int(index), '') if stem and index.isdigit() else (path.stem, -1, path.name)


#: Records read from a file's start for its place in a recording: the recorder's metadata is the
#: second record; a bag of another writer shows its first chunk or message within a few dozen.
_PLACE_RECORDS = 1000


def _recorded_place(path: Path) -> tuple[int | None, int | None]:
    """``(file index, first log time)`` of one file of a recording, from its first records.

    The file index is the ``file_index`` of the recorder's :data:`RECORDER_METADATA` record
    (written when it opens the file); the first log time that of the first chunk or message
    (ns). Either is None where the file does not say, or cannot be read (the reader reports
    that when the file is read).
    """
    index = None
    try:
        with open(path, 'rb') as stream:
            for count, record in enumerate(StreamReader(stream, emit_chunks=True).records):
                if isinstance(record, Metadata) and record.name == RECORDER_METADATA:
                    text = str(record.metadata.get('file_index', ''))
                    index = int(text) if text.isdigit() else None
                elif isinstance(record, Chunk):
                    return index, record.message_start_time
                elif isinstance(record, Message):
                    return index, record.log_time
                if count >= _PLACE_RECORDS:
                    break
    except (OSError, EndOfFile, *_EXCEPTIONS):
        pass
    return index, None


def recorded_order(files: Sequence) -> list[Path]:
    """The files of one recording in the order they were recorded, whatever order they come in.

    By the recorder's file index (its :data:`RECORDER_METADATA` record) when every file has one, else by
    the log time of each file's first message when every file has one, else as given. The name
    (``run_10.mcap`` after ``run_9.mcap``) is not what decides: the shell lists ``run_10`` before
    ``run_2``.
    """
    files = [Path(f) for f in files]
    return _by_place(files, [_recorded_place(f) for f in files])


def _by_place(files: list[Path], places: list[tuple]) -> list[Path]:
    for which in (0, 1):
        if all(place[which] is not None for place in places):
            ranked = sorted(range(len(files)), key=lambda k: places[k][which])
            return [files[k] for k in ranked]
    return files


def split_groups(paths: Iterable) -> list[list[Path]]:
    """Group command-line bags: the files ``X_<k>.mcap`` of one folder whose indices ``k`` run
    without a gap (``X_0 .. X_11`` in whatever order, the shell's ``X_0 X_1 X_10 X_11 X_2 ...``
    included) are one recording, in its recorded order (:func:`recorded_order`), at the place of
    its first file; every other path is a recording of its own (see :func:`bag_files` for
    folders). Files the recorder numbered alike (each ``file_index`` 0: separate recordings that
    happen to be named ``X_1``, ``X_2``) are not one recording.
    """
    paths = [Path(p) for p in paths]
    pieces: dict[tuple, list[Path]] = {}
    for path in paths:
        stem, _, index = path.stem.rpartition('_')
        if stem and index.isdigit():
            pieces.setdefault((path.parent, stem, path.suffix), []).append(path)
    joined: dict[Path, list[Path]] = {}
    for files in pieces.values():
        indices = sorted(int(f.stem.rpartition('_')[2]) for f in files)
        if len(files) < 2 or indices != list(range(indices[0], indices[0] + len(files))):
            continue
        places = [_recorded_place(f) for f in files]
        indexed = [place[0] for place in places]
        if None not in indexed and len(set(indexed)) < len(indexed):
            continue
        ordered = _by_place(files, places)
        for path in files:
            joined[path] = ordered
    groups: list[list[Path]] = []
    placed: set[int] = set()
    for path in paths:
        group = joined.get(path, [path])
        if id(group) not in placed:
            placed.add(id(group))
            groups.append(group)
    return groups


class BagSetReader:
    """The files of one recording (a folder, a split bag) read as one bag, file after file.

    The interface of :class:`BagReader`: :meth:`messages`, then the union of the files'
    :attr:`channels` (by topic), their metadata, counts, and the warnings of all files.

    Parameters
    ----------
    paths : sequence of path
        The files, in recording order.
    path : path, optional
        What to call the set (the folder); the first file by default.
    """

    def __init__(self, paths: Sequence, path=None) -> None:
        self.readers = [BagReader(p) for p in paths]
        self.path = Path(path) if path is not None else self.readers[0].path
        self.size = sum(r.size for r in self.readers)

    def messages(self, topics=None, log_time_order: bool = False,
                 window_ns: int = 5_000_000_000) -> Iterator[BagMessage]:
        """:meth:`BagReader.messages` of each file in turn."""
        for reader in self.readers:
            yield from reader.messages(topics, log_time_order=log_time_order,
                                       window_ns=window_ns)

    @property
    def channels(self) -> dict[int, Channel]:
        """One channel per topic (of the first file that has it), numbered from 1 in file order."""
        first: dict[str, Channel] = {}
        for reader in self.readers:
            for channel in reader.channels.values():
                first.setdefault(channel.topic, channel)
        return {key: channel for key, channel in enumerate(first.values(), start=1)}

    @property
    def metadata(self) -> list[tuple[str, dict]]:
        """The files' metadata records, in order."""
        return [entry for reader in self.readers for entry in reader.metadata]

    @property
    def message_count(self) -> int:
        """Messages read so far (all files)."""
        return sum(r.message_count for r in self.readers)

    @property
    def chunks(self) -> int:
        """Whole chunks read so far (all files)."""
        return sum(r.chunks for r in self.readers)

    @property
    def complete(self) -> bool:
        """True if every file's data section ended properly."""
        return all(r.complete for r in self.readers)

    @property
    def warning(self) -> str | None:
        """The files' warnings, joined (None if none)."""
        warnings = [r.warning for r in self.readers if r.warning]
        return '; '.join(warnings) if warnings else None

    @property
    def profile(self) -> str:
        """The first file's profile."""
        return self.readers[0].profile

    @property
    def library(self) -> str:
        """The first file's writer."""
        return self.readers[0].library


def open_bag(path):
    """A reader of the recording at ``path``: :class:`BagReader` of one file, else :class:`BagSetReader`.

    ``path`` is a file, a folder or a split recording's name (see :func:`bag_files`), or a
    list of files of one recording.
    """
    if isinstance(path, (list, tuple)):
        files = [Path(p) for p in path]
        return BagReader(files[0]) if len(files) == 1 else BagSetReader(files)
    files = bag_files(path)
    if len(files) == 1 and files[0] == Path(path):
        return BagReader(files[0])
    return BagSetReader(files, path)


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
    """Read a whole bag (a file, a folder or a split recording, see :func:`open_bag`) into memory.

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
    reader = open_bag(path)
    messages = list(reader.messages(topics, log_time_order=log_time_order))
    return Bag(reader.path, reader.size, reader.profile, reader.library, dict(reader.channels),
               messages, list(reader.metadata), reader.complete, reader.chunks, reader.warning)
