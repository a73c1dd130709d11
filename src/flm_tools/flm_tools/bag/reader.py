"""Reading one MCAP file: :class:`BagReader`, which also recovers a truncated one.

:class:`BagReader` goes through the ``mcap`` library's readers. A finished file (footer and magic
at its end) has its summary CRC and data-section CRC checked first, then its chunks are read one
by one through the summary's chunk indexes (:class:`mcap.reader.SeekingReader`'s summary,
:class:`mcap.stream_reader.StreamReader` for the records of each chunk), so memory stays one
chunk whatever the bag's length. Any other file is read front to back by
:class:`~mcap.stream_reader.StreamReader` (which checks the chunk and data-section CRCs): a file
without summary and footer (a recorder killed mid-run) yields every message of its whole chunks
plus a one-line account of what was recovered. Every other problem (not MCAP, empty, not a
regular file, a chunk or record that fails its check) raises :class:`BagError`.

What is the library's (mcap 1.6.0) and what is kept by hand, and why:

* the library's: the footer and the data end record are parsed by its record readers
  (:class:`~mcap.stream_reader.StreamReader` over their bytes, :class:`mcap.opcode.Opcode`);
  chunk decompression and the chunk CRC are :func:`mcap.stream_reader.get_chunk_data_stream`;
  the sequential path's chunk and data-section CRCs are ``StreamReader(validate_crcs=True)``.
* kept, the summary CRC (zlib over the summary section and the footer's head, as the file holds
  them): the library reads the footer's ``summary_crc`` and checks it nowhere.
* kept, the data-section CRC of a finished file, checked before its chunks are read through the
  index: zlib over the file in 1 MB blocks. The library checks that CRC only in a
  ``StreamReader(validate_crcs=True)`` pass that parses every record. On a 60 s bag of
  ``bench/synthetic_bag.py`` (19.1 MB, 81 zstd chunks, 420 125 messages; CPU time, median of 3,
  both in the same run, this shared 2-core machine at load ~7) the blocks took 0.008 s, the
  library's pass 0.44 s (55x): about 4 s more before the first message of a 10-minute bag.
* kept, the records of a decompressed chunk parsed with ``StreamReader`` over its bytes, not the
  library's :func:`~mcap.stream_reader.breakup_chunk`: that one (1.59 s for the 81 chunks
  against 2.0 s, same run) skips records a chunk may not hold and does not notice a record that
  runs past the chunk's end, both refused here. Giving ``StreamReader`` the library's
  ``ReadDataStream`` instead of the bytes costs 1.25x (2.5 s): two Python read layers a field.
* kept, the recovery around ``StreamReader`` on a file without footer (:class:`_WholeReads`,
  :meth:`BagReader._ended`): the library parses a short read at a truncated end as part of a
  record and has no notion of the whole chunks before it.

End to end, :meth:`BagReader.messages` of that bag took 2.32 s of CPU with the hand-written
footer parsing, decompression and chunk CRC and 2.33 s with the library's (ratio 1.007, medians
of 5 interleaved runs).
"""

from __future__ import annotations

import heapq
import io
import os
import stat
import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path

import zstandard
from mcap.exceptions import EndOfFile, InvalidMagic, McapError, RecordLengthLimitExceeded
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE, SeekingReader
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
from mcap.stream_reader import MAGIC_SIZE, CRCValidationError, StreamReader, get_chunk_data_stream
from mcap.writer import MCAP0_MAGIC

from flm_core.errors import BagError
from flm_tools.bag.records import BagMessage, Channel

__all__ = ['BagReader', 'READ_ERRORS']

_MAGIC = MCAP0_MAGIC
#: Footer record (opcode, length, 20-byte body) plus the closing magic.
_FOOTER_TAIL = FOOTER_SIZE + MAGIC_SIZE
#: What the summary CRC covers of the footer record: all of it but the CRC field (4 bytes).
_FOOTER_CRC_COVERS = FOOTER_SIZE - 4
#: Data end record: opcode, length and its 4-byte data-section CRC.
_DATA_END_SIZE = 9 + 4
#: The chunk compressions of the MCAP spec (``''`` is none).
_COMPRESSIONS = frozenset({'', 'zstd', 'lz4'})
#: A chunk that claims more than this uncompressed is treated as corrupt, not allocated.
_MAX_CHUNK_BYTES = 1 << 31
_CRC_BLOCK = 1 << 20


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
READ_ERRORS = (McapError, struct.error, UnicodeDecodeError, ValueError, IndexError, KeyError,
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
        self._footer = (_footer_of(tail) if self.size >= MAGIC_SIZE + _FOOTER_TAIL else None)
        self._finished = self._footer is not None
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
        except READ_ERRORS as error:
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
        summary_start = self._footer.summary_start
        if summary_start > footer_offset or (summary_start and summary_start < 8 + 13):
            raise _CorruptError('the footer points outside the file')
        _check_summary_crc(stream, self._footer, footer_offset)
        data_end = summary_start or footer_offset
        stream.seek(data_end - _DATA_END_SIZE)
        record = _record_of(stream.read(_DATA_END_SIZE), Opcode.DATA_END)
        if record is None:
            return None
        data_crc = record.data_section_crc
        if data_crc:
            # zlib over the bytes, not the library's checking StreamReader pass: see the module
            # docstring for the figure.
            self._offset = data_end - _DATA_END_SIZE
            stream.seek(0)
            crc, left = 0, data_end - _DATA_END_SIZE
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
                    data_end = self._offset + _DATA_END_SIZE
                    self.complete = True
                elif kind in _SUMMARY_RECORDS or kind is Footer or kind is Header:
                    raise _CorruptError(f'a {kind.__name__} record is not allowed in the data '
                                        'section')
            elif kind is Footer:
                footer = True
                start = record.summary_start
                if record.summary_crc and start and not data_end <= start <= self._offset:
                    raise _CorruptError('the footer points outside the summary')
                position = stream.tell()
                _check_summary_crc(stream, record, self._offset)
                stream.seek(position)
            elif kind in _SUMMARY_RECORDS:
                if kind is Schema or kind is McapChannel:
                    self._definition(record)
            else:
                raise _CorruptError(f'a {kind.__name__} record is not allowed in the summary')
        if stream.tell() != self.size:
            raise _CorruptError('bytes follow the closing magic')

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
        if chunk.compression not in _COMPRESSIONS:
            # The library would take the bytes of an unknown compression as uncompressed.
            raise _CorruptError(f'unknown chunk compression {chunk.compression!r}')
        try:
            # Decompression and the chunk's CRC (a CRCValidationError) are the library's; the
            # records are then parsed from the bytes (one read layer, see the module docstring).
            chunk_stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        except (zstandard.ZstdError, RuntimeError) as error:  # lz4.frame raises RuntimeError
            raise _CorruptError(f'{chunk.compression} chunk does not decompress ({error})') from None
        if size != chunk.uncompressed_size:
            raise _CorruptError(f'chunk decompresses to {size} bytes, not '
                                f'{chunk.uncompressed_size}')
        data = chunk_stream.read(size)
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


def _record_of(data: bytes, opcode: Opcode):
    """The one record ``data`` holds, parsed by the mcap library.

    None unless it is an ``opcode`` record whose length field says exactly ``data``'s length.
    """
    if len(data) < 9 or data[0] != opcode or int.from_bytes(data[1:9], 'little') != len(data) - 9:
        return None
    return next(StreamReader(io.BytesIO(data), skip_magic=True, record_size_limit=len(data)).records)


def _footer_of(tail: bytes) -> Footer | None:
    """The footer of a file whose last bytes are ``tail``, if they are a footer and the magic."""
    if len(tail) != _FOOTER_TAIL or not tail.endswith(_MAGIC):
        return None
    return _record_of(tail[:FOOTER_SIZE], Opcode.FOOTER)


def _check_summary_crc(stream, footer: Footer, footer_offset: int) -> None:
    """Refuse a summary section (with the footer's head) that fails the footer's CRC.

    The CRC covers the bytes from the summary start (the footer when there is no summary)
    through the footer's ``summary_offset_start``, read here as the file holds them (a footer
    re-serialized from its parsed fields would hide a flipped length byte). The mcap library
    reads this CRC but checks it nowhere.
    """
    if not footer.summary_crc:
        return
    start = footer.summary_start or footer_offset
    stream.seek(start)
    covered = stream.read(footer_offset + _FOOTER_CRC_COVERS - start)
    if zlib.crc32(covered) != footer.summary_crc:
        raise _CorruptError('the summary section fails its CRC check')
