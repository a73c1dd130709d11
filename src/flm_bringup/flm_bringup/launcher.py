"""Start, watch and stop the node processes of one run: what ``flm run`` and ``flm table --ros`` do.

One run is the rig of :mod:`flm_bringup.system` (the definition ``launch/flm.launch.py`` is
built from too), each node a process, on a ROS domain of its own: recorder, plant_node,
observer_node for ``flm table --extended --ros``'s observer rows, and the controller.

0. the bag path is claimed (an exclusive lock, :func:`claim_bag`) and must not exist, then the
   domain is leased; both locks are inherited by every node process, so neither is free again
   while anything of the run lives;
1. ``recorder`` is started first; it is up once its latched status (``/flm/recorder/status``) is
   on the graph;
2. ``plant_node`` (paused, ``stop_time`` = the duration), the observer if any, and the controller
   are started together; each is up once the graph shows what the system definition says it
   subscribes, publishes and serves; the plant is resumed only when the recorder's status says it
   holds the parameter snapshot of every node and has matched a publisher on every per-sample
   topic (:func:`flm_bringup.system.recorder_problems`) and every node reports its per-sample
   publishers matched, on their side, to every subscriber and its per-sample subscriptions to
   every publisher of the rig (:func:`flm_bringup.system.match_problems`), in lockstep as in
   realtime;
3. the run watches ``/clock`` (a best-effort subscription read a few times a second, so it costs
   nothing at 1 kHz) until sim time reaches the duration, waits until the recorder's status shows
   every plant state written and its message count settled, then stops controller and plant, then
   the recorder, with SIGINT, then SIGTERM, then SIGKILL, saying so when a process needed more
   than SIGINT.

A process that exits before its time, a parameter file naming a parameter no node declares, or a
run that stops advancing gives a :class:`RunError` (one line, ``flm`` exit code 2); every process
started is stopped in all cases, Ctrl-C and SIGTERM included (SIGINT is handled even when the run
was started with it ignored, as a shell does for ``&`` jobs). Whatever kills the launcher, even
SIGKILL, its nodes die with it (``PR_SET_PDEATHSIG``: SIGTERM for the recorder, so it finishes
the bag, SIGKILL for the others). A run only ever removes files its own recorder reported.

The ROS domain is leased with the lock-file scheme of :mod:`flm_bringup.domains`, which the test
suite (``tests/rosutil.py``) uses too: an exclusive ``flock`` on ``/tmp/flm-ros-domains/<id>.lock``,
so runs, tests and other runs on the machine never share a domain. Discovery is kept on this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``).

rclpy is imported only when a run starts.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import fcntl
import hashlib
import importlib.util
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_bringup import domains as _domains
from flm_bringup import system as _system
from flm_bringup.domains import DOMAIN_IDS, DOMAIN_LOCK_DIR, DomainLease
from flm_bringup.errors import RunError
from flm_bringup.monitor import GraphMonitor
from flm_core.errors import FlmParameterError, FlmUsageError
from flm_core.extended import ExtendedVariant, check_feedbacks, row_settings
from flm_core.simulation import node_parameters as simulation_node_parameters
from flm_ros_common.ament_prefix import ament_prefix_path, use_installed_prefix
from flm_ros_common.interface import TOPICS
from flm_ros_common.transport import use_loopback_udp
from flm_tools.recorder_status import RecorderStatus, split_path

__all__ = [
    'node_parameters',
    'DOMAIN_LOCK_DIR',
    'DOMAIN_IDS',
    'DomainLease',
    'acquire_domain',
    'domain_ids_from_environ',
    'RunError',
    'BagClaim',
    'bag_file',
    'claim_bag',
    'NODE_PACKAGES',
    'find_executable',
    'config_file',
    'node_parameter_names',
    'flatten_parameters',
    'load_params_file',
    'check_params_file',
    'run_environ',
    'NodeProcess',
    'stop_processes',
    'RunSpec',
    'RunOutcome',
    'ProgressBar',
    'run_system',
    'analyze_outcome',
    'terminate_as_interrupt',
    'prepare_out_dir',
    'sample_problems',
    'observer_problems',
    'RosTable',
    'ros_table',
    'RosExtendedTable',
    'ros_extended_table',
]

# --------------------------------------------------------------------------------------------------
# Domains: the scheme of tests/rosutil.py, so leases are exclusive across tests and runs
# --------------------------------------------------------------------------------------------------

#: ``FLM_DOMAIN_IDS=180-189`` (or ``180,181``) narrows the ids runs lease, e.g. to a range of
#: one's own on a shared machine.
DOMAIN_IDS_VAR = 'FLM_DOMAIN_IDS'


def domain_ids_from_environ(environ: Mapping[str, str] | None = None) -> tuple[int, ...]:
    """The ids runs may lease: :data:`DOMAIN_IDS`, or those ``FLM_DOMAIN_IDS`` lists.

    Raises
    ------
    RunError
        If ``FLM_DOMAIN_IDS`` does not parse or lists an id outside 1..232.
    """
    text = (os.environ if environ is None else environ).get(DOMAIN_IDS_VAR, '').strip()
    if not text:
        return DOMAIN_IDS
    ids: set[int] = set()
    try:
        for part in text.split(','):
            low, sep, high = part.partition('-')
            ids.update(range(int(low), int(high) + 1) if sep else [int(low)])
    except ValueError:
        raise RunError(f'{DOMAIN_IDS_VAR}={text!r} must be ids or ranges, e.g. 180-189 or 5,7') from None
    if not ids or min(ids) < 1 or max(ids) > 232:
        raise RunError(f'{DOMAIN_IDS_VAR}={text!r} must list ids in 1..232')
    return tuple(sorted(ids))


def acquire_domain(ids: Sequence[int] = DOMAIN_IDS, lock_dir: str | os.PathLike[str] | None = None,
                   ) -> DomainLease:
    """:func:`flm_bringup.domains.acquire_domain`, failing with a :class:`RunError` (``flm`` exit 2).

    Raises
    ------
    RunError
        If every candidate id is held by someone else.
    """
    try:
        return _domains.acquire_domain(ids, lock_dir)
    except _domains.NoFreeDomainError as error:
        raise RunError(str(error)) from None


# --------------------------------------------------------------------------------------------------
# Executables, config files and parameter files
# --------------------------------------------------------------------------------------------------

#: executable -> (ament package, module whose ``main`` it runs), from :data:`flm_bringup.system.NODES`
NODE_PACKAGES = {node.executable: (node.package, node.module) for node in _system.NODES.values()}


def _is_our_script(path: Path, module: str) -> bool:
    """A console script of ours (pip writes ``from <module> import main``), not a namesake."""
    try:
        with open(path, 'rb') as stream:
            head = stream.read(4096)
    except OSError:
        return False
    return os.access(path, os.X_OK) and module.encode() in head


def find_executable(name: str) -> list[str]:
    """The command that starts node executable ``name``, as ``ros2 run`` would find it.

    Looked up, in order: the console script next to ``sys.executable`` (a venv's ``bin``, the
    path not resolved, so a symlinked interpreter still finds its venv); ``<prefix>/lib/<pkg>/name``
    for each prefix of :func:`~flm_ros_common.ament_prefix.ament_prefix_path` (this install's
    prefix, then ``AMENT_PREFIX_PATH``: colcon installs, the pip wrappers); else
    ``python -m <module>`` with this interpreter, when the module is importable (a source
    checkout on ``PYTHONPATH``).

    Parameters
    ----------
    name : str
        A key of :data:`NODE_PACKAGES`.

    Returns
    -------
    list of str
        argv prefix.

    Raises
    ------
    RunError
        If the executable is nowhere to be found.
    """
    try:
        package, module = NODE_PACKAGES[name]
    except KeyError:
        raise RunError(f'unknown node executable {name!r}; known: {", ".join(NODE_PACKAGES)}') from None
    candidate = Path(sys.executable).parent / name
    if candidate.is_file() and _is_our_script(candidate, module):
        return [os.fspath(candidate)]
    for prefix in filter(None, ament_prefix_path(os.environ).split(os.pathsep)):
        candidate = Path(prefix) / 'lib' / package / name
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return [os.fspath(candidate)]
    if importlib.util.find_spec(module) is not None:
        return [sys.executable, '-m', module]
    raise RunError(f'cannot find the {name!r} executable of {package} (not next to {sys.executable}, '
                   f'not in <prefix>/lib/{package} of AMENT_PREFIX_PATH, module {module} not '
                   'importable): install the packages (make venv, or colcon build and source it)')


def config_file(name: str) -> Path:
    """A file of the installed ``share/flm_bringup/config`` (:func:`flm_bringup.system.config_path`).

    Raises
    ------
    RunError
        If flm_bringup is not installed or the file is not there.
    """
    try:
        return _system.config_path(name)
    except FlmUsageError as error:
        raise RunError(str(error)) from None


#: Parameters rclpy declares on every node.
_RCLPY_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})


def node_parameter_names(node: str) -> frozenset[str]:
    """Every parameter name node executable ``node`` declares (the node modules' spec tables).

    Raises
    ------
    RunError
        For a node that is not one of ours.
    """
    return frozenset(set(node_parameter_specs(node)) | _RCLPY_PARAMETERS)


def node_parameter_specs(node: str) -> dict:
    """``{name: ParameterSpec}`` of node executable ``node`` (``None`` for the recorder's, which
    validates its own).

    Raises
    ------
    RunError
        For a node that is not one of ours.
    """
    if node == 'plant_node':
        from flm_plant.plant_node import plant_node_specs
        specs = list(plant_node_specs())
    elif node in _system.NODES and _system.NODES[node].role == 'controller':
        module = importlib.import_module(NODE_PACKAGES[node][1])
        node_class = next(value for value in vars(module).values()
                          if getattr(value, 'executable', None) == node)
        specs = list(node_class.parameter_specs())
    elif node == 'observer_node':
        from flm_controller.observer_node import OBSERVER_NODE_SPECS
        from flm_core.model import PHYSICAL_SPECS
        from flm_core.observers import OBSERVER_SPECS
        specs = list(OBSERVER_SPECS + PHYSICAL_SPECS + OBSERVER_NODE_SPECS)
    elif node == 'recorder':
        from flm_tools.recorder import PARAMETERS
        return dict.fromkeys(PARAMETERS)
    else:
        raise RunError(f'unknown node {node!r}')
    return {spec.name: spec for spec in specs}


def flatten_parameters(tree: Mapping, prefix: str = '') -> dict:
    """``{'disturbance': {'enabled': True}}`` -> ``{'disturbance.enabled': True}``, as rcl does."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_params_file(path: str | os.PathLike[str]) -> dict[str, dict]:
    """Read a ROS parameter YAML: ``{section: {flat_name: value}}``.

    ``section`` is the node name as written, without a leading ``/`` (``/**`` stays ``/**``).

    Raises
    ------
    RunError
        If the file cannot be read, is not YAML, or a section lacks ``ros__parameters``.
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise RunError(f'cannot read parameter file {path}: {error.strerror or error}') from None
    except yaml.YAMLError as error:
        where = getattr(error, 'problem_mark', None)
        line = f' (line {where.line + 1})' if where is not None else ''
        raise RunError(f'parameter file {path} is not valid YAML{line}') from None
    if not isinstance(data, Mapping):
        raise RunError(f'parameter file {path} must map node names to {{ros__parameters: ...}}')
    sections = {}
    for node, body in data.items():
        if not isinstance(body, Mapping) or not isinstance(body.get('ros__parameters'), Mapping):
            raise RunError(f'parameter file {path}: section {node!r} needs a ros__parameters: mapping')
        name = str(node)
        sections[name if name == '/**' else name.lstrip('/')] = flatten_parameters(
            body['ros__parameters'])
    return sections


def check_params_file(path: str | os.PathLike[str], nodes: Sequence[str]) -> dict[str, dict]:
    """Check that every name in a parameter file is declared by the node it is meant for.

    ROS silently ignores a parameter a node does not declare, so a misspelt gain would run with the
    default; this catches it before anything starts. Values are left to the nodes, which validate
    them at start-up (type, range, cross-parameter rules) and refuse to start on a bad one.

    Parameters
    ----------
    path : path
        The YAML file.
    nodes : sequence of str
        The node executables of the run; sections for our other nodes are allowed (one file can
        serve both controllers), ``/**`` must name parameters of at least one of ``nodes``.

    Returns
    -------
    dict
        :func:`load_params_file`'s sections.

    Raises
    ------
    RunError
        For an unknown section or parameter name.
    """
    sections = load_params_file(path)
    known = set(NODE_PACKAGES)
    specs = {}  # node -> {name: spec}, built once per node: spec tables are not cheap

    def specs_of(node):
        if node not in specs:
            specs[node] = node_parameter_specs(node)
        return specs[node]

    for section, values in sections.items():
        if section == '/**':
            targets = list(nodes)
            owner = ' or '.join(nodes)
        elif section in known:
            targets = [section]
            owner = section
        else:
            raise RunError(f'parameter file {path}: section {section!r} is not a node of this run '
                           f'(known: {", ".join(sorted(known))}, /**)')
        declared = frozenset().union(*(specs_of(n) for n in targets)) | _RCLPY_PARAMETERS
        for name, value in values.items():
            if name not in declared:
                raise RunError(f"parameter file {path}: {owner} has no parameter '{name}'")
            # rcl merges this file over config/<node>.yaml and silently keeps the first value of
            # a parameter whose type differs (`rate: fast`): check the values here.
            for node in targets:
                spec = specs_of(node).get(name)
                if spec is not None:
                    try:
                        spec.validate(value)
                    except FlmParameterError as error:
                        raise RunError(f'parameter file {path}: {node}: {error}') from None
    return sections


# --------------------------------------------------------------------------------------------------
# The bag path: claimed before anything starts
# --------------------------------------------------------------------------------------------------

#: Where the bag claims live (one lock file per bag path, named by its hash).
BAG_LOCK_DIR = Path(os.environ.get('FLM_BAG_LOCK_DIR', '/tmp/flm-ros-bags'))


class BagClaim:
    """An exclusive ``flock`` on the lock file of one bag path, held by a run and its nodes.

    The descriptor is inherited by the node processes (:class:`NodeProcess` ``keep_fds``), so the
    claim lasts until the last process of the run is gone, whatever killed the launcher.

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


def run_environ(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment of the run's processes: our domain, discovery on this machine only, the
    ament index of this install (:func:`~flm_ros_common.ament_prefix.ament_prefix_path`).
    """
    env = dict(os.environ if base is None else base)
    use_installed_prefix(env)
    env['ROS_DOMAIN_ID'] = str(int(domain_id))
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    # Deprecated in Jazzy (it warns) or widening discovery: not for a private run.
    for name in ('ROS_LOCALHOST_ONLY', 'ROS_STATIC_PEERS'):
        env.pop(name, None)
    env.setdefault('PYTHONUNBUFFERED', '1')
    return env


# --------------------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------------------

def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


_PR_SET_PDEATHSIG = 1
try:
    _LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith('linux') else None
except OSError:  # no C library to call: children are still stopped, except after SIGKILL
    _LIBC = None


_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def _child_setup(parent: int, death_signal: int) -> None:
    """In the child, before exec: die with the launcher, and take the default SIGINT/SIGTERM."""
    # A shell starts `&` jobs with SIGINT ignored, and exec keeps an ignored disposition.
    with contextlib.suppress(ValueError):  # Popen from another thread than the main one
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    # exec keeps the signal mask too: the launcher holds these back while it starts a child.
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(death_signal), 0, 0, 0)
    if os.getppid() != parent:
        os.kill(os.getpid(), death_signal)  # the launcher died before prctl took hold


def start_node(processes: list, *args, **kwargs) -> NodeProcess:
    """Start a :class:`NodeProcess` and append it to ``processes``, with SIGINT and SIGTERM held
    back in between: a Ctrl-C that landed after the child was forked but before it was in the
    list left it running after ``flm`` had stopped "every node" (seen in a test, 1 run in 3).

    Held back at the Python level (our handlers, swapped for one that notes the signal, then the
    noted ones raised again), not only with the main thread's signal mask: a process-directed
    signal goes to any thread that does not block it (the middleware's), and Python then runs
    its handler in the main thread all the same (ci-g: the interrupt landed before the listing).
    """
    if threading.current_thread() is not threading.main_thread():
        process = NodeProcess(*args, **kwargs)
        processes.append(process)
        return process
    noted: list[int] = []
    listing = [True]

    def hold(signum, frame) -> None:
        if listing:
            noted.append(signum)
        else:  # left installed by an interrupted restore below: behave as the handler it replaced
            _forward(signum, frame, previous[signum])

    previous = {sig: signal.signal(sig, hold) for sig in _STOP_SIGNALS}
    held = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        process = NodeProcess(*args, **kwargs)
        processes.append(process)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, held)
        listing.clear()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    for sig in noted:
        signal.raise_signal(sig)  # now handled as it would have been, the process listed
    return process


def _forward(signum: int, frame, handler) -> None:
    """Handle ``signum`` as ``handler`` (a callable, ``SIG_IGN`` or ``SIG_DFL``) would."""
    if callable(handler):
        handler(signum, frame)
    elif handler != signal.SIG_IGN:
        signal.signal(signum, handler)
        signal.raise_signal(signum)


class NodeProcess:
    """One node executable in its own process group, output to log files.

    Parameters
    ----------
    name : str
        Label (the node executable).
    argv : sequence of str
        Command line.
    env : mapping
        Environment.
    log_dir : Path
        Where ``<name>.out`` and ``<name>.err`` go.
    keep_fds : sequence of int
        Descriptors the process inherits (the run's domain lease and bag claim, so they are held
        until the last process of the run is gone).
    death_signal : int
        What the process gets when the launcher dies, however (``PR_SET_PDEATHSIG``).
    """

    def __init__(self, name: str, argv: Sequence[str], env: Mapping[str, str], log_dir: Path,
                 *, keep_fds: Sequence[int] = (), death_signal: int = signal.SIGKILL) -> None:
        self.name = name
        self.argv = list(argv)
        log_dir.mkdir(parents=True, exist_ok=True)
        self.stdout_path = log_dir / f'{name}.out'
        self.stderr_path = log_dir / f'{name}.err'
        with open(self.stdout_path, 'wb') as out, open(self.stderr_path, 'wb') as err:
            # A session of its own: Ctrl-C at the terminal reaches flm only, which then stops the
            # nodes in order (the recorder last, so it can finish the bag).
            parent = os.getpid()
            self.popen = subprocess.Popen(
                self.argv, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=dict(env),
                start_new_session=True, pass_fds=tuple(keep_fds),
                preexec_fn=lambda: _child_setup(parent, death_signal))
        self.stop_signals: list[str] = []

    @property
    def pid(self) -> int:
        """Process id (and process group id)."""
        return self.popen.pid

    @property
    def returncode(self) -> int | None:
        """Exit status, negative for a signal; ``None`` while running."""
        return self.popen.poll()

    def _signal(self, sig: int) -> None:
        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, sig)

    def stop(self, sigint_timeout: float = 10.0, sigterm_timeout: float = 5.0,
             label: str = 'flm') -> int:
        """SIGINT, then SIGTERM, then SIGKILL to the process group: :func:`stop_processes` of one.

        Returns
        -------
        int
            The exit status.
        """
        stop_processes([self], sigint_timeout, sigterm_timeout, label)
        return self.popen.wait()

    def output(self) -> str:
        """The output so far: stdout, then stderr."""
        parts = []
        for path in (self.stdout_path, self.stderr_path):
            with contextlib.suppress(OSError):
                parts.append(path.read_text(errors='replace'))
        return '\n'.join(parts)

    def failure_line(self) -> str:
        """The line that best says why the process ended: ``<name>: error: ...`` or the last one."""
        lines = [line.strip() for line in self.output().splitlines() if line.strip()]
        for line in reversed(lines):
            if ': error: ' in line or line.startswith(('error:', 'Error:')):
                return line
        for line in reversed(lines):
            if not line.startswith('[INFO]'):
                return line
        return 'no output'


def stop_processes(processes: Sequence[NodeProcess], sigint_timeout: float = 10.0,
                   sigterm_timeout: float = 5.0, label: str = 'flm') -> None:
    """Stop processes together: SIGINT to all, then SIGTERM, then SIGKILL to those still running.

    Each signal goes to the process's whole group, each step waits up to its timeout for all of
    them; a process that needed more than SIGINT is named on stderr. Group members still alive
    after their leader exited (children it left behind) are killed.
    """
    steps = ((signal.SIGINT, sigint_timeout), (signal.SIGTERM, sigterm_timeout), (signal.SIGKILL, 5.0))
    for index, (sig, timeout) in enumerate(steps):
        running = [p for p in processes if p.popen.poll() is None]
        if not running:
            break
        for process in running:
            if index:
                previous = steps[index - 1]
                _say(f'{label}: {process.name} did not stop {previous[1]:g} s after '
                     f'{previous[0].name}: sending {sig.name}')
            process.stop_signals.append(sig.name)
            process._signal(sig)
        deadline = time.monotonic() + timeout
        for process in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
    for process in processes:
        process.popen.wait()
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.popen.pid, signal.SIGKILL)  # any child it left behind


# --------------------------------------------------------------------------------------------------
# The graph monitor: an rclpy node of the run's domain inside this process
# --------------------------------------------------------------------------------------------------

# --------------------------------------------------------------------------------------------------
# A run
# --------------------------------------------------------------------------------------------------

@dataclass
class RunSpec:
    """What to run: the ``flm run`` options.

    Parameters
    ----------
    controller : {'ismc', 'csmc', 'dcsmc', 'dismc'}
        The law (``<controller>_node``).
    duration : float
        Sim seconds (the plant's ``stop_time``).
    bag : Path
        The MCAP file the recorder writes (must not exist).
    disturbance : bool or None
        Set ``disturbance.enabled``; ``None`` leaves it to the parameter files (default off).
    mode : {'lockstep', 'realtime'} or None
        Plant stepping; ``None`` leaves it to the parameter files (default lockstep).
    params_file : Path, optional
        Extra parameter YAML for all nodes, after the config files.
    plant_parameters : dict
        ``-p NAME:=VALUE`` for the plant after the files and options (e.g. ``command_timeout``).
    observer : bool
        Close the loop through ``observer_node``: it is started too, and the controller's
        ``state_topic`` is the observer's estimate.
    node_parameters : dict
        ``{executable: {NAME: VALUE}}``: ``-p`` overrides per node, after the config files,
        ``params_file`` and the options above (``flm table --extended --ros`` gives every
        parameter of a row this way, :func:`node_parameters`).
    live : (str, int) or None
        ``(host, port)``: also run ``live_view`` there (a Foxglove WebSocket server), started
        after the recorder and stopped with the nodes (``flm run --live``).
    """

    controller: str
    duration: float
    bag: Path
    disturbance: bool | None = None
    mode: str | None = None
    params_file: Path | None = None
    plant_parameters: dict = field(default_factory=dict)
    observer: bool = False
    node_parameters: dict = field(default_factory=dict)
    live: tuple[str, int] | None = None

    @property
    def controller_node(self) -> str:
        """The controller's executable (and node name)."""
        return f'{self.controller}_node'

    @property
    def rig(self) -> tuple[_system.RigNode, ...]:
        """The nodes (:func:`flm_bringup.system.rig`), in start order."""
        return _system.rig(self.controller, observer=self.observer, state_topic=self.state_topic)

    @property
    def nodes(self) -> tuple[str, ...]:
        """The node executables, in start order."""
        return tuple(node.executable for node in self.rig)

    @property
    def state_topic(self) -> str:
        """The (absolute) topic the controller feeds back."""
        from flm_ros_common.interface import TOPICS

        default = TOPICS['observer_state'] if self.observer else TOPICS['joint_states']
        topic = self.node_parameters.get(self.controller_node, {}).get('state_topic', default)
        return topic if topic.startswith('/') else '/' + topic


@dataclass
class RunOutcome:
    """What a finished run left behind."""

    spec: RunSpec
    bag: Path
    domain_id: int
    wall_time: float
    sim_time: float
    exit_codes: dict = field(default_factory=dict)
    stop_signals: dict = field(default_factory=dict)
    #: Every file the recorder wrote, in order (``[bag]`` unless it split the recording).
    bags: list = field(default_factory=list)

    @property
    def files(self) -> list[Path]:
        """:attr:`bags`, or ``[bag]`` when it was not filled in."""
        return list(self.bags) or [self.bag]


def _ros_value(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        text = repr(value)
        return text if any(c in text for c in '.eEn') else text + '.0'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_ros_value(v) for v in value) + ']'
    return str(value)


def _node_argv(spec: RunSpec, node: str) -> list[str]:
    """The command line of ``node`` in ``spec``'s run: :func:`flm_bringup.system.rig_plan`'s
    layers as ``--params-file`` and then ``-p`` arguments (rcl applies them in the order given).
    """
    node_parameters = {name: dict(values) for name, values in spec.node_parameters.items()}
    node_parameters['plant_node'] = {**spec.plant_parameters, **node_parameters.get('plant_node', {})}
    try:
        plan = _system.rig_plan(spec.controller, observer=spec.observer, params_file=spec.params_file,
                                bag=os.fspath(spec.bag), duration=spec.duration, mode=spec.mode,
                                disturbance=spec.disturbance, node_parameters=node_parameters)
    except FlmUsageError as error:
        raise RunError(str(error)) from None
    start = next(item for item in plan if item.node.executable == node)
    argv = [*find_executable(node), '--ros-args']
    for path in start.files:
        argv += ['--params-file', os.fspath(path)]
    for name, value in start.overrides.items():
        argv += ['-p', f'{name}:={_ros_value(value)}']
    return argv


class ProgressBar:
    """A plain-text progress line on stderr: redrawn in place on a terminal, else a line per 10 %.

    Parameters
    ----------
    stream : file, optional
        Where to write, ``sys.stderr`` by default.
    width : int
        Characters of the bar.
    """

    def __init__(self, stream=None, width: int = 30) -> None:
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self._last_decile = -1
        self._drawn = False

    def update(self, label: str, sim_time: float, duration: float, wall_time: float) -> None:
        """Show ``sim_time`` of ``duration`` for the case ``label``."""
        fraction = min(max(sim_time / duration, 0.0), 1.0) if duration > 0 else 1.0
        rate = sim_time / wall_time if wall_time > 0 else 0.0
        filled = int(round(fraction * self.width))
        text = (f'{label} [{"#" * filled}{"." * (self.width - filled)}] '
                f'{sim_time:6.2f}/{duration:g} s sim  {wall_time:5.1f} s wall  ({rate:4.2f}x)')
        if self.tty:
            self.stream.write('\r' + text + '\x1b[K')
            self._drawn = True
        else:
            decile = int(fraction * 10)
            if decile == self._last_decile:
                return
            self._last_decile = decile
            self.stream.write(text + '\n')
        self.stream.flush()

    def done(self, message: str) -> None:
        """End the current line with ``message``."""
        if self.tty and self._drawn:
            self.stream.write('\r\x1b[K')
        self.stream.write(message + '\n')
        self.stream.flush()
        self._drawn = False
        self._last_decile = -1


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Within the block, SIGINT and SIGTERM raise :class:`KeyboardInterrupt` (so clean-up runs).

    SIGINT's handler is installed explicitly: a process started in the background by a shell
    inherits SIGINT ignored, and a run that ignored it could not be stopped as documented.
    """
    def handler(signum, frame):
        raise KeyboardInterrupt(f'signal {signal.Signals(signum).name}')

    try:
        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@contextlib.contextmanager
def _native_output_to_stderr() -> Iterator[None]:
    """Send what native code writes on file descriptor 1 to stderr for the block.

    The middleware logs to the process's stdout (Fast DDS prints transport errors there), which
    would corrupt a command's own output such as ``flm run --json``.
    """
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


@contextlib.contextmanager
def _patient_interrupts(label: str) -> Iterator[None]:
    """While nodes are being stopped, a further Ctrl-C only says to wait (the stops are bounded)."""
    def handler(signum, frame):
        _say(f'{label}: stopping the nodes, please wait')

    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _wait_until(predicate: Callable[[], bool], what: str | Callable[[], str], timeout: float,
                monitor: GraphMonitor, processes: Sequence[NodeProcess], logs: Path,
                period: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while True:
        monitor.spin()
        if predicate():
            return
        _check_alive(processes, logs, during='at start-up')
        if time.monotonic() > deadline:
            raise RunError(f'{what() if callable(what) else what} within {timeout:g} s (logs: {logs})')
        time.sleep(period)


def _recorded_files(bag: Path, status: RecorderStatus | None) -> list[Path]:
    """The files of the run's bag, in order: those the recorder reported, then any later split
    file it wrote after its last report (the path was claimed, so they are its own).
    """
    files = [Path(path) for path in status.files] if status is not None else []
    if files and files[0] != bag:
        index = len(files)
        while split_path(bag, index).is_file():
            files.append(split_path(bag, index))
            index += 1
    return [path for path in files if path.is_file()]


def _start_live_view(live: tuple[str, int], env, logs: Path, monitor: GraphMonitor,
                     processes: list[NodeProcess], timeout: float, label: str,
                     keep_fds: Sequence[int] = ()) -> None:
    """Start ``live_view`` on ``(host, port)`` and wait until it is on the graph (``--live``)."""
    host, port = live
    argv = [*find_executable('live_view'), '--host', host, '--port', str(port)]
    start_node(processes, 'live_view', argv, env, logs, keep_fds=keep_fds)
    _wait_until(lambda: monitor.subscribed('live_view', '/parameter_events'),
                'live_view did not come up', timeout, monitor, processes, logs)
    _say(f'{label}: live view on ws://{host}:{port} (Foxglove: Open connection; layout '
         'share/flm_description/foxglove/flm_layout.json)')


def _check_alive(processes: Sequence[NodeProcess], logs: Path, during: str) -> None:
    for process in processes:
        status = process.returncode
        if status is not None:
            raise RunError(f'{process.name} exited with status {status} {during}: '
                           f'{process.failure_line()} (logs: {logs})')


def run_system(spec: RunSpec, *, progress: Callable[[float, float], None] | None = None,
               log_dir: str | os.PathLike[str] | None = None, start_timeout: float = 60.0,
               stall_timeout: float = 30.0, label: str = 'flm run') -> RunOutcome:
    """Run one case through the ROS graph: recorder, plant and controller processes.

    Parameters
    ----------
    spec : RunSpec
        What to run.
    progress : callable, optional
        ``progress(sim_time, wall_time)``, called a few times a second while the plant runs.
    log_dir : path, optional
        Where the processes' output goes; by default a temporary directory, removed after a
        successful run and kept (and named in the error) after a failure.
    start_timeout : float
        Seconds (wall) each node may take to appear on the graph.
    stall_timeout : float
        Seconds (wall) sim time may stand still before the run is abandoned.
    label : str
        Prefix of messages (the command's name).

    Returns
    -------
    RunOutcome

    Raises
    ------
    RunError
        A node failed to start or exited early, the run stalled, the bag exists, or the parameter
        file names an unknown parameter. Every process started has been stopped.
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, after every process started has been stopped (the recorder last,
        so the bag is finished).
    """
    if not (math.isfinite(spec.duration) and spec.duration > 0.0):
        raise RunError(f'duration must be a positive number of seconds, not {spec.duration!r}')
    bag = bag_file(spec.bag)
    spec = dataclasses.replace(spec, bag=bag)
    if spec.params_file is not None:
        check_params_file(spec.params_file, spec.nodes)
    rig = spec.rig
    argvs = {node.executable: _node_argv(spec, node.executable) for node in rig}
    try:
        bag.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RunError(f'cannot create the folder of bag {bag}: {error.strerror or error}') from None
    own_logs = log_dir is None
    ok = False
    resumed = False
    processes: list[NodeProcess] = []
    monitor = None
    status: RecorderStatus | None = None
    started = time.monotonic()
    stop_ns = round(spec.duration * 1e9)
    with claim_bag(bag) as claim:
        logs = Path(tempfile.mkdtemp(prefix='flm-run-')) if own_logs else Path(log_dir)
        try:
            with (acquire_domain(domain_ids_from_environ()) as lease, terminate_as_interrupt(),
                  _native_output_to_stderr()):
                env = run_environ(lease.domain_id)
                # Every node holds the domain lease and the bag claim until it is gone.
                keep = (lease.fd, claim.fd)
                saved = {k: os.environ.get(k) for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                        'FASTRTPS_DEFAULT_PROFILES_FILE')}
                os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
                # The monitor is a peer of the nodes like any other (and dies with a killed run).
                use_loopback_udp()
                try:
                    monitor = GraphMonitor(lease.domain_id)
                    try:
                        recorder, others = rig[0], rig[1:]
                        # SIGTERM when the launcher dies: the recorder then finishes the bag.
                        start_node(processes, recorder.executable, argvs[recorder.executable], env,
                                   logs, keep_fds=keep, death_signal=signal.SIGTERM)
                        _wait_until(lambda: monitor.status is not None,
                                    f'the recorder did not report on {_system.STATUS_TOPIC}',
                                    start_timeout, monitor, processes, logs)
                        if spec.live is not None:
                            _start_live_view(spec.live, env, logs, monitor, processes,
                                             start_timeout, label, keep_fds=keep)
                        # The plant starts paused and publishes its first sample only when
                        # resumed, so the others can come up together once the recorder listens.
                        for node in others:
                            start_node(processes, node.executable, argvs[node.executable], env,
                                       logs, keep_fds=keep)
                        # Seeing the nodes on the graph does not mean the recorder has matched
                        # their publishers (on a loaded machine it can lag by seconds), nor that
                        # the publishers send to it yet (each side matches on its own): the
                        # plant's clock starts only once nothing is missing.
                        _wait_until(lambda: not monitor.start_problems(rig),
                                    lambda: 'the rig did not come up: still waiting for '
                                    + ', '.join(monitor.start_problems(rig)),
                                    start_timeout, monitor, processes, logs)
                        monitor.resume(timeout=start_timeout)
                        resumed = True
                        running = time.monotonic()
                        last_ns, last_change = -1, running
                        while True:
                            time.sleep(0.2)
                            monitor.spin()
                            now = time.monotonic()
                            sim_ns = monitor.sim_ns if monitor.sim_ns is not None else 0
                            if progress is not None:
                                progress(sim_ns * 1e-9, now - running)
                            if sim_ns >= stop_ns:
                                break
                            _check_alive(processes, logs, during='during the run')
                            if sim_ns != last_ns:
                                last_ns, last_change = sim_ns, now
                            elif now - last_change > stall_timeout:
                                raise RunError(f'sim time stuck at {sim_ns * 1e-9:g} s for '
                                               f'{stall_timeout:g} s (logs: {logs})')
                        # The plant's report from the end of the run carries the run's counters
                        # (late commands, trips) that flm analyze prints: the bag must hold it.
                        plant = next(node for node in rig if node.role == 'plant')
                        _wait_for_recorder(monitor, processes, logs, label, expected=_system.run_samples(
                            spec.duration, _plant_rate(spec), _lockstep(spec)),
                            reports={plant.status_name: spec.duration - 0.5 / _plant_rate(spec)})
                        wall = time.monotonic() - started
                    finally:
                        with _patient_interrupts(label):
                            # Recorder last: it keeps receiving until the others are gone.
                            stop_processes(processes[1:], label=label)
                            stop_processes(processes[:1], label=label)
                            status = monitor.status
                            monitor.close()
                finally:
                    for name, value in saved.items():
                        if value is None:
                            os.environ.pop(name, None)
                        else:
                            os.environ[name] = value
                files = _recorded_files(bag, status)
                recorder = processes[0]
                if recorder.returncode != 0:
                    raise RunError(f'the recorder exited with status {recorder.returncode}: '
                                   f'{recorder.failure_line()} (logs: {logs})')
                if not files:
                    raise RunError(f'the recorder did not write {bag} (logs: {logs})')
                ok = True
                return RunOutcome(spec, files[0] if len(files) == 1 else bag, lease.domain_id,
                                  wall, stop_ns * 1e-9, {p.name: p.returncode for p in processes},
                                  {p.name: p.stop_signals for p in processes
                                   if p.stop_signals != ['SIGINT']}, files)
        finally:
            if not resumed:
                # The plant never ran: the files hold no sample, only the start-up chatter.
                # Only what our own recorder reported is removed (the path was claimed).
                for path in _recorded_files(bag, status if status is not None else
                                            (monitor.status if monitor is not None else None)):
                    with contextlib.suppress(OSError):
                        path.unlink()
            if own_logs and ok:
                shutil.rmtree(logs, ignore_errors=True)


def _wait_for_recorder(monitor: GraphMonitor, processes: Sequence[NodeProcess], logs: Path,
                       label: str, timeout: float = 15.0,
                       expected: dict[str, int] | None = None,
                       reports: dict[str, float] | None = None) -> None:
    """Wait until the recorder has written what it received: its status shows at least
    ``expected`` distinct samples per topic, a /diagnostics report of each status of ``reports``
    from at least that sim time (s), and its message count has stopped climbing.

    After the plant's last sample only ``/diagnostics`` and ``/rosout`` (a few messages a second)
    are still published, so a count that grew by fewer than :data:`_SETTLED_MESSAGES` over the
    last second means its queues are empty. That alone is not enough: a recorder that gets no CPU
    for a second sends no report either (seen under load: a bag 250 answers short), and a
    reliable sample lost on the way is re-sent only at the writer's next heartbeat (seconds
    later); so the wait goes on while a topic is short, as long as ``timeout`` allows, before the
    nodes are stopped and their history lost.
    """
    def lacking() -> list[str]:
        return _system.recorder_shortfall(monitor.status, expected or {}, reports)

    start = time.monotonic()
    while time.monotonic() - start < timeout:
        time.sleep(0.1)
        monitor.spin()
        _check_alive(processes, logs, during='at the end of the run')
        if not lacking() and _settled(monitor.status_history):
            return
    if lacking():
        _say(f'{label}: {timeout:g} s after the run ended the recorder holds '
             + ', '.join(lacking()) + '; stopping it')
    else:
        _say(f'{label}: the recorder was still receiving {timeout:g} s after the run ended; '
             'stopping it')


def _settled(history: Sequence[tuple[float, int]], window: float = 1.0) -> bool:
    """Whether the recorder's message count grew by fewer than :data:`_SETTLED_MESSAGES` over the
    last ``window`` seconds (reports come every 0.2 s while it changes, none when it does not).
    """
    if not history:
        return False
    now = time.monotonic()
    last_time, last_count = history[-1]
    if now - last_time >= window:
        return True  # no report for a second: nothing written
    before = [count for when, count in history if when <= now - window]
    return bool(before) and last_count - before[-1] < _SETTLED_MESSAGES


def analyze_outcome(outcome: RunOutcome):
    """The analysis of a run's bag: :func:`flm_tools.analysis.analyze_bag` of every file it wrote,
    in order, as one run.
    """
    from flm_tools.analysis import analyze_bag

    files = outcome.files
    return analyze_bag(files[0] if len(files) == 1 else files)


def _plant_setting(spec: RunSpec, name: str):
    """A plant parameter as ``spec`` sets it (its ``-p`` overrides, else the parameter file), or None."""
    value = spec.node_parameters.get('plant_node', {}).get(name)
    if value is None and spec.params_file is not None:
        with contextlib.suppress(RunError):
            sections = load_params_file(spec.params_file)
            value = sections.get('plant_node', {}).get(name, sections.get('/**', {}).get(name))
    return value


def _plant_rate(spec: RunSpec) -> float:
    """The plant's sample rate in ``spec`` (its ``-p`` overrides, else the parameter file, else 1 kHz)."""
    rate = _plant_setting(spec, 'rate')
    try:
        return float(rate) if rate else 1000.0
    except (TypeError, ValueError):
        return 1000.0


def _lockstep(spec: RunSpec) -> bool:
    """Whether the plant of ``spec`` steps in lockstep (the default)."""
    return (spec.mode or _plant_setting(spec, 'mode') or 'lockstep') == 'lockstep'


_SETTLED_MESSAGES = 50


# --------------------------------------------------------------------------------------------------
# The main job: the paper's four cases through the ROS graph
# --------------------------------------------------------------------------------------------------

def sample_problems(record, duration: float) -> str:
    """What is wrong with a recorded run's samples, or ``''``: all ``t_k = k / rate < duration``.

    A sample is a state with its applied voltage and the controller's answer (``y_d``). The line
    tells states the bag lacks (lost, or recorded late) from states it holds that are not
    samples: those the controller did not answer (a realtime controller that falls behind
    answers the newest state it holds and skips the others; the plant counts them as late or
    missing commands) and those without their applied voltage. (It once said "holds 6289 of the
    10000 samples ... (0 missing in between)" of a realtime bag that held every state.)

    Parameters
    ----------
    record : flm_tools.analysis.RunRecord
        The analysed bag.
    duration : float
        The run's sim seconds.
    """
    rate = float(record.settings.get('rate', 0.0) or 0.0)
    expected = round(duration * rate)
    stamps = np.round(np.asarray(record.time) * 1e9).astype(np.int64)
    period = round(1e9 / rate) if rate else 0
    grid = np.arange(expected, dtype=np.int64) * period
    if stamps.shape == grid.shape and np.array_equal(stamps, grid):
        return ''
    first = f'{stamps[0] * 1e-9:g} s' if stamps.size else 'nothing'
    absent = max(0, expected - stamps.size - record.incomplete_samples)
    if not absent:
        parts = ['every state is in it']
    else:
        leading, between = record.leading_missing_samples, record.missing_samples
        where = [f'the first {leading}' if leading else '', f'{between} in between',
                 f'{absent - leading - between} after the last'
                 if absent > leading + between else '']
        parts = [f"{absent} states are missing ({', '.join(filter(None, where))})"]
    unanswered = record.unanswered_samples
    if unanswered:
        parts.append(f'{unanswered} states the controller did not answer are not samples')
    if record.incomplete_samples > unanswered:
        parts.append(f'{record.incomplete_samples - unanswered} states without their applied '
                     'voltage are not samples')
    return (f'holds {stamps.size} of the {expected} samples of [0, {duration:g}) s '
            f"(first at {first}): {'; '.join(parts)}")


#: The plant's watchdog (wall s) in ``flm table --ros``: a batch run must not depend on the
#: machine's load, and a controller that died is seen as a process exit anyway.
TABLE_COMMAND_TIMEOUT = 10.0


def _watchdog_used(records) -> str:
    """The plant's ``command_timeout`` as the bags recorded it (``'10 s'``), for the report."""
    values = sorted({float(record.parameters.get('/plant_node', {}).get('command_timeout',
                                                                          TABLE_COMMAND_TIMEOUT))
                     for record in records})
    return ' / '.join(f'{value:g} s' for value in values) or f'{TABLE_COMMAND_TIMEOUT:g} s'


def _configured_watchdog() -> str:
    """``command_timeout`` of the installed config/plant_node.yaml (``'2 s'``), for the report."""
    try:
        value = load_params_file(config_file('plant_node.yaml'))['plant_node']['command_timeout']
    except (RunError, KeyError):
        return "the node's default"
    return f'{float(value):g} s'


def prepare_out_dir(out: str | os.PathLike[str]) -> Path | None:
    """Make ``out`` an empty directory; a non-empty one is moved aside, never deleted.

    Returns
    -------
    Path or None
        Where the previous contents went (``<out>-<its time>``), or ``None``.

    Raises
    ------
    RunError
        If ``out`` is a file or cannot be created.
    """
    from datetime import datetime

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunError(f'--out {out} exists and is not a directory')
    moved = None
    try:
        if out.is_dir() and any(out.iterdir()):
            stamp = datetime.fromtimestamp(out.stat().st_mtime).strftime('%Y%m%d-%H%M%S')
            moved = out.with_name(f'{out.name}-{stamp}')
            n = 1
            while moved.exists():
                n += 1
                moved = out.with_name(f'{out.name}-{stamp}-{n}')
            out.rename(moved)
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise RunError(f'--out {out}: {error.strerror or error}') from None
    return moved


@dataclass
class _Case:
    """One run of a batch: bag stem, progress label, ``bag -> RunSpec``, and an extra bag check."""

    stem: str
    label: str
    spec: Callable[[Path], RunSpec]
    check: Callable[[Path], str] | None = None


def _bag_problems(record, bag: Path, duration: float, check: Callable[[Path], str] | None) -> str:
    problems = sample_problems(record, duration)
    if not problems and record.counters.get('watchdog_trips'):
        problems = (f"shows {record.counters['watchdog_trips']} watchdog trip(s): the "
                    'plant stepped without waiting for its controller')
    if not problems and check is not None:
        problems = check(bag)
    return problems


def _run_cases(cases: Sequence[_Case], out: Path, duration: float, bar: ProgressBar,
               ) -> tuple[list[RunOutcome], list]:
    """Run a batch in order: ``<out>/<stem>.mcap`` each, logs in ``<out>/logs/<stem>``.

    A bag that misses samples, shows a watchdog trip or fails the case's own check is kept as
    ``logs/<stem>/<stem>.rejected.mcap`` and the case is run once more; a second failure is a
    :class:`RunError`. On Ctrl-C or SIGTERM the finished bags are kept and the running case's is
    renamed ``*.interrupted.mcap``, then :class:`KeyboardInterrupt` propagates.

    Returns
    -------
    tuple
        The :class:`RunOutcome` and the :class:`~flm_tools.analysis.RunRecord` of each case.
    """
    outcomes: list[RunOutcome] = []
    records = []
    current: Path | None = None
    try:
        for case in cases:
            for attempt in (1, 2):
                current = out / f'{case.stem}.mcap'
                logs = out / 'logs' / (case.stem if attempt == 1 else f'{case.stem}-{attempt}')
                outcome = run_system(
                    case.spec(current),
                    progress=lambda sim, wall, label=case.label: bar.update(label, sim, duration, wall),
                    log_dir=logs, label='flm table')
                record = analyze_outcome(outcome)
                problems = _bag_problems(record, outcome.bag, duration, case.check)
                if not problems:
                    break
                rejected = logs / f'{case.stem}.rejected.mcap'
                current.rename(rejected)
                if attempt == 2:
                    raise RunError(f'{case.label}: the bag {problems} twice (kept as {rejected})')
                bar.done(f'{case.label}: the bag {problems}; running the case again '
                         f'(that bag is kept as {rejected})')
            outcomes.append(outcome)
            records.append(record)
            current = None
            bar.done(f'{case.label}: {duration:g} s of sim in {outcome.wall_time:.1f} s wall '
                     f'-> {outcome.bag}')
    except KeyboardInterrupt:
        kept = [o.bag for o in outcomes]
        text = (f'flm table: interrupted; every node stopped; {len(kept)} complete bag(s) kept'
                + (': ' + ', '.join(map(str, kept)) if kept else ''))
        if current is not None and current.exists():
            partial = current.with_suffix('.interrupted.mcap')
            current.rename(partial)
            text += f'; the interrupted case is in {partial}'
        bar.done(text)
        raise
    return outcomes, records


#: Counters of observer_node's ``/diagnostics`` that mean its run is not the offline one.
OBSERVER_TROUBLE = ('missing_voltages', 'bad_measurements', 'irregular_samples', 'resets')


def observer_problems(bag: str | os.PathLike[str]) -> str:
    """What observer_node reported wrong during a recorded run, or ``''``.

    Its last ``/diagnostics`` report in the bag gives the counters of :data:`OBSERVER_TROUBLE`
    (counted since it started): a missed applied voltage, a malformed or irregular measurement or
    a restart make the estimate differ from the offline observer's.

    Raises
    ------
    RunError
        If the bag holds no report of observer_node.
    """
    from flm_core.errors import BagError
    from flm_tools.bag import BagReader, decode

    last: dict[str, str] | None = None
    try:
        for message in BagReader(bag).messages(lambda topic: topic == '/diagnostics'):
            for status in decode(message).status:
                if str(status.name).endswith('observer_node: observer'):
                    last = {str(kv.key): str(kv.value) for kv in status.values}
    except BagError as error:
        raise RunError(f'cannot read {bag}: {error}') from None
    if last is None:
        return 'holds no /diagnostics report of observer_node'
    trouble = {name: last.get(name, '0') for name in OBSERVER_TROUBLE if last.get(name, '0') != '0'}
    if not trouble:
        return ''
    return 'shows observer_node ' + ', '.join(f'{name} = {value}' for name, value in trouble.items())


@dataclass
class RosTable:
    """What :func:`ros_table` produced."""

    table: object
    records: list
    outcomes: list
    figures: dict
    report: Path
    moved: Path | None = None


def ros_table(out: str | os.PathLike[str], duration: float, *, params_file: Path | None = None,
              command: str | None = None, offline_check: bool = True,
              progress_stream=None) -> RosTable:
    """Run the paper's four cases through the ROS graph and write bags, figures and report.md.

    One :func:`run_system` per case, in the paper's order, each on a fresh domain, in lockstep:
    ``<out>/<controller>_<nominal|disturbance>.mcap``, the processes' logs in ``<out>/logs``.
    Then every bag is analysed (:func:`flm_tools.analysis.analyze_bag`), the figures go to
    ``<out>/figures`` and ``<out>/report.md`` embeds the Table 3 comparison and the figures.

    Parameters
    ----------
    out : path
        Output directory; an existing non-empty one is first moved aside (:func:`prepare_out_dir`).
    duration : float
        Sim seconds per case (the table's horizon).
    params_file : Path, optional
        Extra parameter YAML for every node (as ``flm run --params``).
    command : str, optional
        The command line, for the report.
    offline_check : bool
        Also simulate the four cases offline and note the largest RMS difference in the report.
    progress_stream : file, optional
        Where the progress bar goes (stderr).

    Returns
    -------
    RosTable

    Raises
    ------
    RunError
        If a case fails (the bags of the cases before it are kept).
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, after the nodes of the running case were stopped; the bags of the
        finished cases are kept, the running case's bag is renamed ``*.interrupted.mcap``.
    """
    from flm_core.simulation import PAPER_CASES
    from flm_core.table3 import Table3, TableRow, render_markdown
    from flm_tools.plots import write_figures
    from flm_tools.report import CONTROLLER_LABELS, RunEntry, write_report

    if not (math.isfinite(duration) and duration > 0.0):
        raise RunError(f'--duration must be a positive number of seconds, not {duration!r}')
    if params_file is not None:
        rigs = [_system.rig(controller) for controller, _, _ in PAPER_CASES]
        check_params_file(params_file, tuple(dict.fromkeys(n.executable for r in rigs for n in r)))
    out = Path(out)
    moved = prepare_out_dir(out)
    if moved is not None:
        _say(f'flm table: moved the previous contents of {out} to {moved}')
    cases = list(PAPER_CASES)
    batch = []
    for index, (controller, disturbance, _) in enumerate(cases, start=1):
        label = (f"[{index}/{len(cases)}] {CONTROLLER_LABELS[controller]} "
                 f"{'with' if disturbance else 'without'} disturbance")
        batch.append(_Case(
            f"{controller}_{'disturbance' if disturbance else 'nominal'}", label,
            lambda bag, c=controller, d=disturbance: RunSpec(
                c, duration, bag, disturbance=d, mode='lockstep', params_file=params_file,
                plant_parameters={'command_timeout': TABLE_COMMAND_TIMEOUT})))
    outcomes, records = _run_cases(batch, out, duration, ProgressBar(progress_stream))
    rows = tuple(TableRow(c, d, r.metrics['rms_error'], paper, dict(r.metrics))
                 for (c, d, paper), r in zip(cases, records))
    used = records[-1].settings
    common = {name: used[name] for name in ('law', 'switching_gain', 'lambda', 'exponent',
                                             'initial_state', 'preset', 'reference.type', 'mode')
              if name in used}
    table = Table3(rows, float(duration), float(used.get('rate', 0.0)), 'ros', common)
    figures = write_figures(records, out / 'figures')
    notes = [
        'Each case ran as three processes (recorder, plant_node, and csmc_node or ismc_node) on a '
        'ROS domain of its own, the plant in lockstep: it steps from t_k only once the controller '
        'has answered the state stamped t_k, so the run does not depend on the machine\'s load '
        f'(its watchdog, command_timeout, was {_watchdog_used(records)} for this batch run; '
        f'config/plant_node.yaml sets {_configured_watchdog()}).',
        'Numbers and figures come from the bags alone (flm analyze gives the same): one sample '
        'per header stamp of flm/joint_states, t_k < duration.',
    ]
    for record in records:
        faults = {k: v for k, v in record.counters.items()
                  if k in ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                           'recorder_lost_events', 'recorder_stamp_gaps') and v}
        if record.missing_samples or faults:
            notes.append(f'{record.label}: {record.missing_samples} samples missing from the bag, '
                         f'counters {faults}')
    if offline_check and params_file is None:
        from flm_core.simulation import simulate

        differences = [abs(simulate(c, {'duration': float(duration), 'disturbance.enabled': d})
                           .metrics['rms_error'] - r.metrics['rms_error'])
                       for (c, d, _), r in zip(cases, records)]
        notes.append(f'The offline simulator (flm table --offline --duration {duration:g}) gives the '
                     f'same RMS errors: largest difference {max(differences):.3g} rad.')
    runs = [RunEntry(f"{CONTROLLER_LABELS[c]} {'with' if d else 'without'} disturbance", o.bag,
                     o.wall_time, f'{len(r.time)} samples, ROS_DOMAIN_ID {o.domain_id}')
            for (c, d, _), o, r in zip(cases, outcomes, records)]
    report = write_report(
        out, title="Kumar & Ohri's Table 3 through the ROS graph",
        source=(f'The paper\'s four cases (C-SMC and I-SMC, without and with the eq 27 disturbance; '
                f'K = 5, lambda = 2, exponent 0.5, x(0) = [0.1, 0, 0, 0], y_d of eq 28) run through '
                f'the ROS 2 nodes for {duration:g} s of sim time each and recorded as MCAP bags.'),
        table_markdown=render_markdown(table), results=records, figures=figures, runs=runs,
        command=command, notes=notes)
    return RosTable(table, records, outcomes, figures, report, moved)


# --------------------------------------------------------------------------------------------------
# Issue 8's extended comparison through the ROS graph
# --------------------------------------------------------------------------------------------------

@dataclass
class RosExtendedTable:
    """What :func:`ros_extended_table` produced.

    Attributes
    ----------
    comparison : flm_core.extended.ExtendedComparison
        Rows from the bags (``source = 'ros'``), the same rows simulated offline in ``offline``.
    records : list of flm_tools.analysis.RunRecord
        The analysed bags, in row order.
    outcomes : list of RunOutcome
    figures : dict
        ``{name: png}`` of :func:`flm_tools.plots.plot_extended`.
    report : Path
        ``<out>/report.md``.
    moved : Path or None
        Where earlier contents of ``out`` went.
    """

    comparison: object
    records: list
    outcomes: list
    figures: dict
    report: Path
    moved: Path | None = None


def node_parameters(variant: ExtendedVariant, feedback: str,
                    conditions: Mapping[str, object] | None = None) -> dict[str, dict]:
    """Every parameter of the nodes that run one extended-table row over ROS, as the offline row
    uses them: :func:`flm_core.simulation.node_parameters` of the row's settings
    (:func:`flm_core.extended.row_settings`), plus the controller's ``state_topic`` (the
    observer's estimate or the true state).

    Parameters
    ----------
    variant : ExtendedVariant
        The law.
    feedback : str
        A name of :data:`flm_core.extended.FEEDBACKS`.
    conditions : mapping, optional
        Replaces :data:`flm_core.extended.EXTENDED_CONDITIONS`.

    Returns
    -------
    dict
        ``{executable: {parameter: value}}``.

    Raises
    ------
    FlmParameterError
        For an unknown feedback or an invalid setting.
    """
    check_feedbacks([feedback])
    nodes = simulation_node_parameters(variant.controller, row_settings(variant, feedback, 1.0, conditions))
    nodes[f'{variant.controller}_node']['state_topic'] = (
        TOPICS['observer_state'] if 'observer_node' in nodes else TOPICS['joint_states'])
    return nodes


def ros_extended_table(out: str | os.PathLike[str], duration: float, *,
                       variants: Sequence | None = None, feedbacks: Sequence[str] | None = None,
                       conditions: Mapping[str, object] | None = None, command: str | None = None,
                       progress_stream=None) -> RosExtendedTable:
    """Run issue 8's extended comparison through the ROS graph: bags, figures and report.md.

    Every row of :func:`flm_core.extended.extended_comparison` (a law with the true state or
    an observer) runs as processes on a domain of its own, in lockstep: recorder, plant_node,
    observer_node for the observer rows, and the law's controller node
    (``csmc_node``/``ismc_node``/``dcsmc_node``/``dismc_node``), every node given every parameter of
    the row by :func:`node_parameters` (bench preset, eq 27 disturbance, the
    fixed uncertainty draw, the same noise seed), so a run is the offline row sample for sample.
    Bags are ``<out>/<controller>_<feedback>.mcap``. Each bag is analysed
    (:func:`flm_tools.analysis.analyze_bag`) and checked as :func:`ros_table` checks its bags,
    plus observer_node's counters (:func:`observer_problems`); the metrics are
    :func:`flm_core.extended.tail_metrics` of the recorded samples, and the same rows are also
    simulated offline and shown beside them.

    Parameters
    ----------
    out : path
        Output directory; an existing non-empty one is first moved aside (:func:`prepare_out_dir`).
    duration : float
        Sim seconds per row.
    variants : sequence of ExtendedVariant, optional
        The laws (default :data:`flm_core.extended.VARIANTS`).
    feedbacks : sequence of str, optional
        Names of :data:`flm_core.extended.FEEDBACKS` (default all).
    conditions : mapping, optional
        Replaces :data:`flm_core.extended.EXTENDED_CONDITIONS` for every row.
    command : str, optional
        The command line, for the report.
    progress_stream : file, optional
        Where the progress bar goes (stderr).

    Returns
    -------
    RosExtendedTable

    Raises
    ------
    RunError
        If a row fails (the bags of the rows before it are kept).
    FlmParameterError
        For an invalid setting in ``conditions`` (before anything starts).
    KeyboardInterrupt
        On Ctrl-C or SIGTERM, as :func:`ros_table`.
    """
    from flm_core.extended import (
        EXTENDED_CONDITIONS,
        FEEDBACKS,
        TAIL_SECONDS,
        VARIANTS,
        ExtendedRow,
        check_feedbacks,
        comparison_from_rows,
        extended_comparison,
        render_extended_markdown,
        tail_metrics,
    )
    from flm_tools import plots
    from flm_tools.report import RunEntry, write_report

    if not (math.isfinite(duration) and duration > 0.0):
        raise RunError(f'--duration must be a positive number of seconds, not {duration!r}')
    variants = tuple(VARIANTS if variants is None else variants)
    feedbacks = check_feedbacks(tuple(FEEDBACKS) if feedbacks is None else feedbacks)
    conditions = dict(EXTENDED_CONDITIONS if conditions is None else conditions)
    if not variants or not feedbacks:
        raise RunError('the extended table needs at least one controller and one feedback')
    rows = [(variant, feedback) for variant in variants for feedback in feedbacks]
    # Every row's parameters first: a bad setting fails before any process starts.
    parameters = {(v.label, f): node_parameters(v, f, conditions) for v, f in rows}
    out = Path(out)
    moved = prepare_out_dir(out)
    if moved is not None:
        _say(f'flm table: moved the previous contents of {out} to {moved}')
    batch = []
    for index, (variant, feedback) in enumerate(rows, start=1):
        observed = 'observer_node' in parameters[variant.label, feedback]
        batch.append(_Case(
            f'{variant.controller}_{feedback}', f'[{index}/{len(rows)}] {variant.label} {feedback}',
            lambda bag, v=variant, o=observed, p=parameters[variant.label, feedback]: RunSpec(
                v.controller, duration, bag, mode='lockstep', observer=o, node_parameters=p,
                plant_parameters={'command_timeout': TABLE_COMMAND_TIMEOUT}),
            observer_problems if observed else None))
    outcomes, records = _run_cases(batch, out, duration, ProgressBar(progress_stream))

    table_rows = []
    for (variant, feedback), record in zip(rows, records):
        # What the analysis cannot tell from the controller's parameters: what it fed back.
        record.settings['feedback'] = FEEDBACKS[feedback]['feedback']
        observer = record.parameters.get('/observer_node')
        if observer is not None:
            record.settings['observer.type'] = observer.get('observer.type')
        table_rows.append(ExtendedRow(variant.label, variant.controller, feedback,
                                      tail_metrics(record), record))
    offline = extended_comparison(duration, feedbacks, variants, conditions)
    comparison = comparison_from_rows(table_rows, duration, conditions, variants, feedbacks,
                                      source='ros', offline=offline)
    figures = plots.plot_extended(comparison, out / 'figures')
    headings = {f'extended_{row.controller}_{row.feedback}': f'{row.label}, {row.feedback}'
                for row in comparison.rows}
    notes = [
        'Each row ran as processes on a ROS domain of its own: recorder, plant_node, observer_node '
        '(observer rows: it estimates the state from the encoder, the strain gauge and the applied '
        'voltage, and the controller feeds back flm/observer/joint_states) and the controller node, '
        'the plant in lockstep: it steps from t_k only once the controller has answered the state '
        f'stamped t_k (watchdog command_timeout {TABLE_COMMAND_TIMEOUT:g} s for this batch run).',
        'Every node got every parameter of its row (flm_bringup.launcher.node_parameters): the bench '
        'preset, the eq 27 disturbance, the fixed uncertainty draw and noise seed of the offline '
        'table.',
        f'Metrics come from the bags alone: one sample per header stamp of flm/joint_states, '
        f't_k < duration; the deflection metrics over the last {TAIL_SECONDS:g} s.',
        f'The offline simulator (flm table --extended --duration {duration:g}) gives the same rows: '
        f'largest difference over every run and metric {comparison.largest_difference():.3g}.',
    ]
    for record in records:
        faults = {k: v for k, v in record.counters.items()
                  if k in ('watchdog_trips', 'late_commands', 'missing_commands', 'rejected_commands',
                           'recorder_lost_events', 'recorder_stamp_gaps') and v}
        if record.missing_samples or faults:
            notes.append(f'{record.path.name}: {record.missing_samples} samples missing from the '
                         f'bag, counters {faults}')
    runs = [RunEntry(f'{v.label}, {f}', o.bag, o.wall_time,
                     f'{len(r.time)} samples, ROS_DOMAIN_ID {o.domain_id}')
            for (v, f), o, r in zip(rows, outcomes, records)]
    conditions_text = ', '.join(f'{k} = {v}' for k, v in conditions.items())
    report = write_report(
        out, title='Beyond the paper (issue 8) through the ROS graph',
        source=(f"The paper's C-SMC and I-SMC against the link-damping D-CSMC and D-ISMC, each with "
                f'the true state and with an observer, run through the ROS 2 nodes for {duration:g} s '
                f'of sim time each ({conditions_text}) and recorded as MCAP bags.'),
        table_markdown=render_extended_markdown(comparison), table_heading='Extended comparison',
        results=records, figures=figures, runs=runs, command=command, notes=notes,
        headings=headings)
    return RosExtendedTable(comparison, records, outcomes, figures, report, moved)
