"""ROS_DOMAIN_ID leases shared by ``flm run``, ``flm table --ros`` and the test suite.

A lease is an exclusive ``fcntl.flock`` on ``<DOMAIN_LOCK_DIR>/<id>.lock``
(``/tmp/flm-ros-domains`` unless ``FLM_DOMAIN_LOCK_DIR`` says otherwise), so runs, pytest sessions
and other runs on the machine never share a domain. The lock belongs to the open file, not to one
process: a holder that passes the descriptor to its children (``flm run`` does, to every node it
starts) keeps the id leased until the last of them is gone, so an id is never leased again while
anything of the old run lives; a killed holder with no child left frees its id.
Ids 100-109 are kept out of the pool for people's manual experiments.

The standard library only: ``tests/rosutil.py`` imports this on machines without ROS.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterable
from pathlib import Path

__all__ = [
    'DOMAIN_LOCK_DIR',
    'RESERVED_DOMAIN_IDS',
    'DOMAIN_IDS',
    'NoFreeDomainError',
    'DomainLease',
    'acquire_domain',
]

#: Where the domain lock files live; shared by every pytest session and flm run on the machine.
DOMAIN_LOCK_DIR = Path(os.environ.get('FLM_DOMAIN_LOCK_DIR', '/tmp/flm-ros-domains'))
#: Ids kept out of the pool for people's manual experiments.
RESERVED_DOMAIN_IDS = range(100, 110)
#: Ids that can be leased: 1..232 (Fast DDS's limit) without 0 (everyone's default) and 100-109.
DOMAIN_IDS = tuple(i for i in range(1, 233) if i not in RESERVED_DOMAIN_IDS)


class NoFreeDomainError(RuntimeError):
    """Every candidate ROS_DOMAIN_ID is leased by another process."""


class DomainLease:
    """An exclusively held ROS_DOMAIN_ID; the lock lasts until :meth:`release` or process exit.

    Parameters
    ----------
    domain_id : int
        The leased id.
    fd : int
        Open descriptor of the lock file holding the ``flock``.
    path : Path
        The lock file.
    """

    def __init__(self, domain_id: int, fd: int, path: Path) -> None:
        self.domain_id = domain_id
        self.path = path
        self._fd: int | None = fd

    @property
    def fd(self) -> int | None:
        """The lock file's descriptor (``None`` once released): pass it to child processes that
        must keep the id leased while they live.
        """
        return self._fd

    @property
    def held(self) -> bool:
        """Whether the lease is still held."""
        return self._fd is not None

    def release(self) -> None:
        """Close this process's descriptor (idempotent): the id is free once no process that
        inherited it is left. No ``LOCK_UN``: that would free it under those processes.
        """
        if self._fd is not None:
            fd, self._fd = self._fd, None
            os.close(fd)

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"DomainLease({self.domain_id}, {'held' if self.held else 'released'})"


def _lock_age(lock_dir: Path, domain_id: int) -> float:
    try:
        return (lock_dir / f'{domain_id}.lock').stat().st_mtime
    except FileNotFoundError:
        return 0.0


def acquire_domain(ids: Iterable[int] = DOMAIN_IDS, lock_dir: str | os.PathLike[str] | None = None,
                   ) -> DomainLease:
    """Lease a ROS_DOMAIN_ID that no other process on this machine holds.

    The least recently leased free id is taken (lock-file mtime), so an id just released, whose
    participants may still be announced for a moment, is not handed straight to the next user.

    Parameters
    ----------
    ids : iterable of int
        Candidate ids, by default :data:`DOMAIN_IDS`.
    lock_dir : path, optional
        Directory of the lock files, by default :data:`DOMAIN_LOCK_DIR`.

    Returns
    -------
    DomainLease
        The held lease; call :meth:`DomainLease.release` (or use it as a context manager).

    Raises
    ------
    NoFreeDomainError
        If every candidate id is held by someone else.
    """
    lock_dir = Path(lock_dir or DOMAIN_LOCK_DIR)
    lock_dir.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(OSError):
        os.chmod(lock_dir, 0o1777)
    candidates = sorted(set(ids), key=lambda i: (_lock_age(lock_dir, i), i))
    for domain_id in candidates:
        path = lock_dir / f'{domain_id}.lock'
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                continue
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f'{os.getpid()}\n'.encode())
        os.utime(fd)
        return DomainLease(domain_id, fd, path)
    raise NoFreeDomainError(f'no free ROS_DOMAIN_ID: all {len(candidates)} candidates in {lock_dir} '
                            'are locked')
