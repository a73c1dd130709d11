"""The bag path of a run, claimed before anything starts: one lock file per path, so two runs never
write one bag, and an existing bag is never overwritten.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
from pathlib import Path

from flm_bringup.errors import RunError
from flm_tools.recorder_status import split_path

__all__ = ['BAG_LOCK_DIR', 'BagClaim', 'bag_file', 'claim_bag']

#: Where the bag claims live (one lock file per bag path, named by its hash).
BAG_LOCK_DIR = Path(os.environ.get('FLM_BAG_LOCK_DIR', '/tmp/flm-ros-bags'))


class BagClaim:
    """An exclusive ``flock`` on the lock file of one bag path, held by a run and its nodes.

    The descriptor is inherited by the node processes (``keep_fds`` of
    :class:`~flm_bringup.processes.NodeProcess`), so the claim lasts until the last process of the
    run is gone, whatever killed the launcher.

    Attributes
    ----------
    bag : Path
        The claimed bag path.
    fd : int
        Descriptor of the lock file.
    path : Path
        The lock file.
    """

    def __init__(self, bag: Path, fd: int, path: Path) -> None:
        self.bag = bag
        self.fd = fd
        self.path = path

    def release(self) -> None:
        """Give the path back (idempotent); the lock file is removed while still locked."""
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        os.close(self.fd)
        self.fd = None

    def __enter__(self) -> BagClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def bag_file(bag: str | os.PathLike[str]) -> Path:
    """The file the recorder writes for ``--bag bag``: ``bag`` with ``.mcap`` added if it lacks it.

    Raises
    ------
    RunError
        If ``bag`` is a directory: the run would write ``DIR.mcap`` beside it, which is not what
        was asked for (a bag is a file path; an existing file is refused by :func:`claim_bag`).
    """
    bag = Path(bag).expanduser()
    if bag.is_dir():
        raise RunError(f'bag {bag} is a directory: give the path of a new file, e.g. '
                       f'{bag / "run.mcap"}')
    return bag if bag.suffix == '.mcap' else bag.with_name(bag.name + '.mcap')


def claim_bag(bag: str | os.PathLike[str], lock_dir: str | os.PathLike[str] | None = None) -> BagClaim:
    """Claim ``bag`` for this run: no other run may write it, and it (or a split file) must not exist.

    Parameters
    ----------
    bag : path
        The bag path the recorder will write (``.mcap``).
    lock_dir : path, optional
        Directory of the lock files, :data:`BAG_LOCK_DIR` by default.

    Returns
    -------
    BagClaim

    Raises
    ------
    RunError
        If another run holds the path, or the bag or its first split file exists.
    """
    bag = Path(os.path.abspath(Path(bag).expanduser()))
    lock_dir = Path(lock_dir or BAG_LOCK_DIR)
    try:
        lock_dir.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(OSError):
            os.chmod(lock_dir, 0o1777)
        key = hashlib.sha256(os.fsencode(bag)).hexdigest()[:32]
        path = lock_dir / f'{key}.lock'
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors='replace').split('\n')[0].strip()
                os.close(fd)
                raise RunError(f'bag {bag} is being written by another run'
                               + (f' (pid {holder})' if holder else '')
                               + ': choose another path') from None
            # The holder before us may have removed the file after we opened it: retry on the
            # file now at that path, so two runs never lock two different files.
            try:
                same = os.stat(path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
    except OSError as error:
        raise RunError(f'cannot claim bag {bag}: {error.strerror or error} ({lock_dir})') from None
    claim = BagClaim(bag, fd, path)
    if bag.exists() or split_path(bag, 0).exists():
        claim.release()
        raise RunError(f'bag {bag} already exists (a bag is never overwritten): choose another path')
    os.ftruncate(fd, 0)
    os.write(fd, f'{os.getpid()}\n{bag}\n'.encode())
    return claim
