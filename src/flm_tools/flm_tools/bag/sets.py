"""Bag sets: the files of one recording (a rosbag2 folder, a split bag) found, ordered and read as one.

:func:`bag_files` resolves a rosbag2-style folder (``metadata.yaml`` and its ``.mcap`` files) or the
files of a split recording, :func:`recorded_order` and :func:`split_groups` put files in the order
they were recorded, :class:`BagSetReader` reads them as one bag, :func:`open_bag` picks the reader
and :func:`read_bag` loads a whole recording.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import yaml
from mcap.exceptions import EndOfFile
from mcap.records import Chunk, Message, Metadata
from mcap.stream_reader import StreamReader

from flm_core.errors import BagError
from flm_tools.bag.reader import READ_ERRORS, BagReader
from flm_tools.bag.records import Bag, BagMessage, Channel
from flm_tools.bag.rosbag2 import RECORDER_METADATA

__all__ = ['bag_files', 'recorded_order', 'split_groups', 'BagSetReader', 'open_bag', 'read_bag']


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
    except (OSError, EndOfFile, *READ_ERRORS):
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
