"""Where ``flm tune`` runs its batches: in this process, on a local Dask cluster, or on a remote one.

:func:`flm_core.tune.tune` hands each generation's fixed list of
:class:`~flm_core.tune_problem.BatchTask` to an *evaluator* (``map(function, tasks) -> list``, results in
task order). :class:`DaskEvaluator` sends them to a ``dask.distributed.Client``, one task per
future; the tasks and their cut are those of the in-process run, so the front is the same bit for
bit whatever the number of workers. :func:`open_evaluator` picks the evaluator from the
``flm tune`` options: ``--scheduler ADDRESS`` (a running cluster), ``--workers N`` (a
``LocalCluster`` of N single-threaded worker processes, stopped at the end), neither (in-process).
Dask is imported only when a cluster is opened, after the options are checked: it costs 0.8-1.5 s
of start-up here, which ``flm tune`` without a cluster, and any refused option, do not pay.

Every worker must import the same ``flm_core`` (and numpy, scipy, pymoo) as this process: start
them from the same environment (``dask worker ADDRESS`` from the project's venv).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import urllib.parse
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING

from flm_core.errors import FlmUsageError
from flm_core.tune_problem import InProcessEvaluator

if TYPE_CHECKING:
    from dask.distributed import Client

__all__ = ['DaskEvaluator', 'open_evaluator']


class DaskEvaluator:
    """Run batch tasks as futures of a Dask client, gathered in task order.

    Parameters
    ----------
    client : dask.distributed.Client
        A connected client.
    """

    def __init__(self, client: Client) -> None:
        self.client = client

    @property
    def workers(self) -> int:
        """Workers the scheduler knows now."""
        return len(self.client.scheduler_info(n_workers=-1).get('workers', {}))

    def map(self, function: Callable, tasks: Sequence) -> list:
        """``[function(task) for task in tasks]``, computed on the cluster."""
        # pure=False: two tasks may be equal (a duplicate candidate); each gets its own future
        futures = self.client.map(function, list(tasks), pure=False)
        return self.client.gather(futures)


def _check_workers(client: Client, where: str) -> None:
    """Fail in one line if a worker cannot import the core (a different environment)."""
    def probe() -> str:
        import flm_core.tune_problem  # noqa: F401 -- runs on the worker: are its tasks' code there?
        return 'ok'

    try:
        answers = client.run(probe)
    except Exception as error:  # noqa: BLE001 -- the worker's own ImportError, reported in one line
        raise FlmUsageError(f'{where}: a worker cannot import flm_core.tune_problem ({error}); start the '
                            "workers from this project's environment") from None
    if not answers:
        raise FlmUsageError(f'{where}: the cluster has no workers')


def _refusal(scheduler: str, timeout: float) -> str | None:
    """Why nothing can answer at a ``tcp://`` scheduler address at once, or None.

    ``Client(address, timeout=...)`` retries a refused connection until its timeout (20 s): an
    address where nothing listens (a wrong port, a stopped scheduler) is said as soon as the
    system refuses the connection. Other schemes and other errors are left to the client.
    """
    # Dask's own reading of an address: no scheme is tcp, no port is the scheduler's 8786.
    parts = urllib.parse.urlsplit(scheduler if '://' in scheduler else f'tcp://{scheduler}')
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError:  # a port that is no number: the client says so
        return None
    if parts.scheme != 'tcp' or not host:
        return None
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except ConnectionRefusedError as error:
        return f'{type(error).__name__}: {error.strerror or error}'
    except OSError:
        return None


@contextlib.contextmanager
def open_evaluator(workers: int | None = None, scheduler: str | None = None,
                   timeout: float = 20.0) -> Iterator[object]:
    """The evaluator of the options, closed (and a local cluster stopped) on exit.

    Parameters
    ----------
    workers : int, optional
        Start a ``LocalCluster`` of this many worker processes, one thread each.
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``).
    timeout : float
        Seconds to wait for the scheduler.

    Yields
    ------
    DaskEvaluator or InProcessEvaluator

    Raises
    ------
    FlmUsageError
        Both options given, workers < 1, or the scheduler cannot be reached.
    """
    if workers is not None and scheduler is not None:
        raise FlmUsageError('--workers and --scheduler exclude each other')
    if scheduler is None and workers is None:
        yield InProcessEvaluator()
        return
    if scheduler is not None:
        if (refusal := _refusal(scheduler, timeout)) is not None:
            raise FlmUsageError(f'--scheduler {scheduler}: cannot reach the Dask scheduler ({refusal})')
        from dask.distributed import Client

        try:
            client = Client(scheduler, timeout=timeout)
        except (OSError, TimeoutError, ValueError) as error:
            raise FlmUsageError(f'--scheduler {scheduler}: cannot reach the Dask scheduler '
                                f'({type(error).__name__}: {error})') from None
        with contextlib.closing(client):
            _check_workers(client, f'--scheduler {scheduler}')
            yield DaskEvaluator(client)
        return
    if workers < 1:
        raise FlmUsageError(f'--workers must be at least 1, got {workers}')
    from dask.distributed import Client, LocalCluster

    # dashboard on any free port: None still binds :8787, which another cluster here may hold
    cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                           dashboard_address=':0', silence_logs=logging.ERROR)
    with contextlib.closing(cluster), contextlib.closing(Client(cluster)) as client:
        yield DaskEvaluator(client)
