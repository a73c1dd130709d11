"""Writing: :class:`BagWriter`, :class:`mcap.writer.Writer` plus rosbag2's records.

:class:`mcap.writer.Writer` (profile ``ros2``, zstd or lz4 chunks with CRCs, message indexes, a
summary, and the data-section CRC, so every byte of a bag we wrote is covered by a check) plus
what rosbag2's MCAP storage plugin adds (:mod:`flm_tools.bag.rosbag2`); ``log_time`` = receive
time, ``publish_time`` = send time (the caller supplies both).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType, Writer

from flm_core.errors import BagError
from flm_tools.bag.cdr import serialize, type_name_of
from flm_tools.bag.rosbag2 import (
    MESSAGE_ENCODING,
    PROFILE,
    SCHEMA_ENCODING,
    bagfile_information,
    message_definition,
    qos_profiles_yaml,
    type_description_hash,
)

__all__ = ['BagWriter']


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
            channel = self.add_topic(topic, type_name_of(message))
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
        """rosbag2's ``metadata.yaml`` content for this file so far (:func:`bagfile_information`)."""
        start, end = self._log_span()
        topics = [{'name': name, 'type': t.type_name, 'offered_qos_profiles': t.qos,
                   'type_description_hash': t.type_hash,
                   'message_count': self._counts.get(t.channel_id, 0)}
                  for name, t in self._topics.items()]
        return bagfile_information(self.path.name, topics, start, end, self.ros_distro)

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
