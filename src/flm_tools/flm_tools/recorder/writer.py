"""The recorder's write path: received messages into the bag's files, counted as they go.

:class:`RecordingWriter` owns the open :class:`~flm_tools.bag.BagWriter` and the files of a split
bag, and writes each received message as it comes: ``log_time`` = the middleware's receive time
(the node's ROS clock under ``use_sim_time``), ``publish_time`` = the publisher's source
timestamp, the DDS publication sequence number as the MCAP sequence. On the way it asks the
:class:`~flm_tools.recorder.accounting.RecorderLedger`'s entries whether a message is a re-sent
copy (then it is counted, not written), counts samples and stamp gaps, keeps the parameter
snapshots and the ``/diagnostics`` reports' sim times, and writes the rig's drawings that
:class:`~flm_tools.recorder.scene.RecorderScene` says are due.

What a kill can lose
    The open chunk is closed (compressed and handed to the operating system) once its oldest
    message is ``0.75 * chunk_interval`` old, checked on every write and by the node's timer
    (:meth:`RecordingWriter.flush_if_due`): at any moment at most ``chunk_interval`` seconds of
    received messages, one chunk, are held only in memory.

Each file of a split bag carries the latest configuration of every node and its own
``flm_recorder`` and ``flm_recorder_summary`` metadata.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.serialization import deserialize_message

from flm_tools.bag import RECORDER_METADATA, BagWriter, qos_profile_dict
from flm_tools.recorder.accounting import RecorderLedger, TopicEntry
from flm_tools.recorder.scene import RecorderScene
from flm_tools.recorder.topics import DIAGNOSTICS_TOPIC, RecordedTopics, graph_type_hash
from flm_tools.recorder_status import split_path
from flm_tools.scene_markers import SCENE_TYPE

__all__ = ['RecordingWriter']


class RecordingWriter:
    """The bag being written, file by file, and the write path of every received message.

    Parameters
    ----------
    config : dict
        The recorder's checked parameters (:func:`flm_tools.recorder.parameters.recorder_config`).
    ledger : RecorderLedger
        The counters, updated as messages are written.
    topics : RecordedTopics
        The recorder's topic names.
    scene : RecorderScene or None
        The rig's drawing; None: none.
    metadata : callable
        ``() -> dict``: the node's part of each file's ``flm_recorder`` record (``node``,
        ``use_sim_time``).
    publishers_of : callable
        ``(topic) -> publishers info``: the graph's publishers of a topic, whose QoS and type hash
        its channel carries ([] once the context is shut down).
    now : callable
        ``() -> int``: the node's clock (ns), the log time of a file's replayed configuration.
    on_new_node : callable
        ``() -> None``: called when the first parameter snapshot of a node is written.

    Raises
    ------
    BagError
        If the first file cannot be created (exists, unwritable).
    """

    def __init__(self, config: dict, ledger: RecorderLedger, topics: RecordedTopics,
                 scene: RecorderScene | None, metadata: Callable[[], dict],
                 publishers_of: Callable[[str], list], now: Callable[[], int],
                 on_new_node: Callable[[], None]) -> None:
        self._config = config
        self._ledger = ledger
        self._topics = topics
        self._scene = scene
        self._metadata = metadata
        self._publishers_of = publishers_of
        self._now = now
        self._on_new_node = on_new_node
        self._writer: BagWriter | None = None
        self._file_index = 0
        self._unflushed_since: float | None = None
        self._chunks_closed_files = 0
        self._scene_channel: int | None = None
        self.paths: list[Path] = []
        self.open_file()

    @property
    def path(self) -> Path:
        """The file being written now."""
        return self._writer.path if self._writer is not None else self._config['path']

    @property
    def closed(self) -> bool:
        """Whether no file is open (the bag is finished)."""
        return self._writer is None or self._writer.closed

    @property
    def size(self) -> int:
        """Bytes of the file being written."""
        return self._writer.size if self._writer is not None else 0

    def chunks(self) -> int:
        """Chunks written so far, all files."""
        stats = self._ledger.stats
        if not self.closed:
            stats.chunks = self._chunks_closed_files + self._writer.chunks_flushed
        return stats.chunks

    # -- files

    def open_file(self) -> None:
        """Start the next file: its metadata, then the latest configuration of every node."""
        config = self._config
        path = (split_path(config['path'], self._file_index) if config['split'] else config['path'])
        self._writer = BagWriter(path, chunk_size=config['chunk_size'],
                                 compression=config['compression'])
        self.paths.append(path)
        self._ledger.stats.files += 1
        self._unflushed_since = None
        node = self._metadata()
        self._writer.add_metadata(RECORDER_METADATA, {
            'node': node['node'],
            'started': datetime.now().astimezone().isoformat(timespec='seconds'),
            'file_index': self._file_index,
            'topics': ','.join(config['topics']) or f'{self._topics.flm_prefix}*',
            'chunk_interval': config['chunk_interval'],
            'use_sim_time': node['use_sim_time'],
        })
        for entry in self._ledger.entries.values():
            entry.channel = None
        self._scene_channel = None
        # Each file of a split bag carries the latest configuration of every node.
        entry = self._ledger.entries.get(self._topics.node_parameters)
        if entry is not None and self._ledger.parameters:
            now = self._now()
            for data, publish_time in self._ledger.parameters.values():
                self._writer.write(self._channel_for(entry), now, publish_time, data)

    def _channel_for(self, entry: TopicEntry) -> int:
        """The topic's channel in the current file, registered at its first message.

        Registering late (not at subscription) lets the channel carry the QoS its publishers
        offer, which only exist once a message has arrived.
        """
        if entry.channel is None:
            publishers = self._publishers_of(entry.topic)
            offers = [qos_profile_dict(info.qos_profile) for info in publishers]
            entry.channel = self._writer.add_topic(entry.topic, entry.type_name, offers,
                                                   type_hash=graph_type_hash(publishers))
        return entry.channel

    def rotate(self) -> None:
        """Close this file and open the next of the split bag."""
        self.close_file()
        self._file_index += 1
        self.open_file()

    def close_file(self) -> None:
        """Finish the open file (the held drawing, the summary, the footer); idempotent."""
        writer = self._writer
        if writer is None or writer.closed:
            return
        if self._scene is not None:
            self._write_drawings(self._scene.finish())
        stats = self._ledger.stats
        stats.chunks = (self._chunks_closed_files + writer.chunks_flushed
                        + (1 if writer.unflushed_messages else 0))
        writer.add_metadata('flm_recorder_summary', {
            **stats.as_dict(),
            'file_messages': writer.message_count,
            'topics': ','.join(sorted(writer.topics)),
        })
        writer.close()
        self._chunks_closed_files += writer.chunks_flushed
        stats.chunks = self._chunks_closed_files

    def _split_due(self, writer: BagWriter) -> bool:
        config = self._config
        if config['max_size'] and writer.size >= config['max_size']:
            return True
        if config['max_duration'] and writer.first_log_time is not None:
            return writer.last_log_time - writer.first_log_time >= config['max_duration'] * 1e9
        return False

    def _flush(self) -> None:
        writer = self._writer
        if writer is None or writer.closed:
            return
        writer.flush()
        self._unflushed_since = None

    def flush_if_due(self) -> None:
        """Close the open chunk if its oldest message is ``0.75 * chunk_interval`` old."""
        if (self._unflushed_since is not None
                and time.monotonic() - self._unflushed_since >= 0.75 * self._config['chunk_interval']):
            self._flush()

    # -- messages

    def write(self, entry: TopicEntry, data: bytes, info: dict, now: int | None) -> bool:
        """Write one received message of ``entry``'s topic (unless it is a re-sent copy).

        Parameters
        ----------
        entry : TopicEntry
            The topic it came on.
        data : bytes
            The serialized message.
        info : dict
            rclpy's message info (``received_timestamp``, ``source_timestamp``,
            ``publication_sequence_number``).
        now : int or None
            The log time under sim time; None: the receive time.

        Returns
        -------
        bool
            True if this message started a new file of the split bag.
        """
        writer = self._writer
        if writer is None or writer.closed:
            return False
        ledger = self._ledger
        stamps = entry.receive(data, ledger.stats)
        if stamps is None:
            return False  # a re-sent copy: counted, not written
        stamp, previous = stamps
        channel = entry.channel if entry.channel is not None else self._channel_for(entry)
        log_time = info['received_timestamp'] if now is None else now
        writer.write(channel, log_time, info['source_timestamp'], data,
                     info.get('publication_sequence_number') or 0)
        new_sample = entry.written(data, stamp, previous, ledger.stats)
        if entry.per_sample and stamp is not None and entry.gaps:
            # a second message of the stamp just written is drawn once
            if self._scene is not None and new_sample:
                self._write_drawings(self._scene.on_state(stamp, data, log_time,
                                                          info['source_timestamp']))
            entry.count_gaps(previous, stamp, ledger.stats)
        topic = entry.topic
        if topic == self._topics.shape and self._scene is not None:
            self._write_drawings(self._scene.on_shape(data))
        if topic == self._topics.node_parameters:
            if ledger.remember_parameters(data, info['source_timestamp']):
                self._on_new_node()
        elif topic == DIAGNOSTICS_TOPIC:
            # A few reports a second: decoding them costs nothing beside the per-sample topics.
            ledger.remember_report(deserialize_message(data, DiagnosticArray).status)
        if self._unflushed_since is None:
            self._unflushed_since = time.monotonic()
        elif not writer.unflushed_messages:
            self._unflushed_since = None  # the writer closed a full chunk itself
        elif time.monotonic() - self._unflushed_since >= 0.75 * self._config['chunk_interval']:
            self._flush()
        if self._config['split'] and self._split_due(writer):
            self.rotate()
            return True
        return False

    def _write_drawings(self, drawings) -> None:
        if not drawings:
            return
        if self._scene_channel is None:
            self._scene_channel = self._writer.add_topic(self._topics.scene, SCENE_TYPE)
        for log_time, publish_time, data in drawings:
            self._writer.write(self._scene_channel, log_time, publish_time, data)
            self._ledger.stats.messages += 1
