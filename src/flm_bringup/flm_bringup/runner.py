"""One run: start, watch and stop the node processes, what ``flm run`` and ``flm table --ros`` do.

One run is the rig of :mod:`flm_bringup.system` (the definition ``launch/flm.launch.py`` is
built from too) on a ROS domain of its own: recorder, plant_node, observer_node for ``flm table
--extended --ros``'s observer rows, and the controller, each node a process, or (``compose``,
what the tables do) the recorder and one ``composed_loop`` process hosting the others.

0. the bag path is claimed (an exclusive lock, :func:`~flm_bringup.claims.claim_bag`) and must
   not exist, then the domain is leased; both locks are inherited by every node process, so
   neither is free again while anything of the run lives;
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

The parts live beside this module: the processes, signals, domain and environment in
:mod:`flm_bringup.processes`, the parameter files in :mod:`flm_bringup.params`, the bag claim in
:mod:`flm_bringup.claims`, the executables in :mod:`flm_bringup.executables`, the graph watch in
:mod:`flm_bringup.monitor`; batches of runs and their tables in :mod:`flm_bringup.tables`.

rclpy is imported only when a run starts.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from flm_bringup import system as _system
from flm_bringup.claims import bag_file, claim_bag
from flm_bringup.errors import RunError
from flm_bringup.executables import find_executable
from flm_bringup.monitor import GraphMonitor
from flm_bringup.params import check_params_file, load_params_file
from flm_bringup.processes import (
    NodeProcess,
    acquire_domain,
    domain_ids_from_environ,
    native_output_to_stderr,
    patient_interrupts,
    run_environ,
    say,
    start_node,
    stop_processes,
    terminate_as_interrupt,
)
from flm_core.errors import FlmUsageError
from flm_ros_common.transport import loopback_udp_scope
from flm_tools.recorder_status import RecorderStatus, split_path

__all__ = [
    'RunSpec',
    'RunOutcome',
    'ProgressBar',
    'run_system',
    'analyze_outcome',
    'sample_problems',
]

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
        ``{NAME: VALUE}`` for the plant after the files and options (e.g. ``command_timeout``):
        ``-p`` arguments, or in a composed process its overrides file.
    observer : bool
        Close the loop through ``observer_node``: it is started too, and the controller's
        ``state_topic`` is the observer's estimate.
    node_parameters : dict
        ``{executable: {NAME: VALUE}}``: overrides per node (as ``plant_parameters``), after
        the config files, ``params_file`` and the options above (``flm table --extended
        --ros`` gives every parameter of a row this way, :func:`flm_bringup.tables.node_parameters`).
    live : (str, int) or None
        ``(host, port)``: also run ``live_view`` there (a Foxglove WebSocket server), started
        after the recorder and stopped with the nodes (``flm run --live``).
    compose : bool
        Run plant, observer and controller in one ``composed_loop`` process beside the
        recorder's (:func:`flm_bringup.system.rig_processes`); the same nodes, bag and readiness.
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
    compose: bool = False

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


def _plan(spec: RunSpec) -> tuple[_system.NodeStart, ...]:
    """:func:`flm_bringup.system.rig_plan` of ``spec``'s run."""
    node_parameters = {name: dict(values) for name, values in spec.node_parameters.items()}
    node_parameters['plant_node'] = {**spec.plant_parameters, **node_parameters.get('plant_node', {})}
    try:
        return _system.rig_plan(spec.controller, observer=spec.observer, params_file=spec.params_file,
                                bag=os.fspath(spec.bag), duration=spec.duration, mode=spec.mode,
                                disturbance=spec.disturbance, node_parameters=node_parameters)
    except FlmUsageError as error:
        raise RunError(str(error)) from None


def _processes(spec: RunSpec) -> tuple[_system.ProcessStart, ...]:
    """The processes of ``spec``'s run (:func:`flm_bringup.system.rig_processes`), in start order."""
    return _system.rig_processes(_plan(spec), compose=spec.compose)


def _overrides_file(process: _system.ProcessStart, log_dir: Path) -> Path | None:
    """Write a composed process's per-node overrides as ``<log_dir>/<name>.params.yaml``, or
    ``None`` for a process of one node (its overrides go on the command line).
    """
    if len(process.nodes) == 1 or not process.overrides_by_node():
        return None
    path = Path(log_dir) / f'{process.name}.params.yaml'
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(process.overrides_yaml())
    except OSError as error:
        raise RunError(f'cannot write the parameters of {process.name} to {path}: '
                       f'{error.strerror or error}') from None
    return path


def _process_argv(process: _system.ProcessStart, overrides_file: Path | None = None) -> list[str]:
    """The command line of ``process``: its parameter layers as ``--params-file`` and then ``-p``
    arguments (rcl applies them in the order given). A composed process takes its nodes' overrides
    as ``overrides_file`` (:func:`_overrides_file`), the last file: a ``-p`` would reach every
    node it hosts.
    """
    argv = [*find_executable(process.executable), *process.arguments, '--ros-args']
    for path in process.files:
        argv += ['--params-file', os.fspath(path)]
    if len(process.nodes) == 1:
        for name, value in process.nodes[0].overrides.items():
            argv += ['-p', f'{name}:={_ros_value(value)}']
    elif overrides_file is not None:
        argv += ['--params-file', os.fspath(overrides_file)]
    elif process.overrides_by_node():
        raise ValueError(f'{process.name} hosts {len(process.nodes)} nodes with overrides: '
                         'give their file (_overrides_file)')
    return argv


def _node_argv(spec: RunSpec, node: str) -> list[str]:
    """The command line of ``node`` run as a process of its own in ``spec``'s run."""
    process = next(item for item in _system.rig_processes(_plan(spec)) if item.executable == node)
    return _process_argv(process)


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
        # Rounded down: a full bar means the case has run its horizon (0.99 drew it full).
        filled = int(fraction * self.width)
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
    say(f'{label}: live view on ws://{host}:{port} (Foxglove: Open connection; layout '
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
    """Run one case through the ROS graph: recorder, plant and controller processes (or the
    recorder and the loop composed in one, ``spec.compose``).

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
    starts = _processes(spec)
    for process in starts:
        find_executable(process.executable)  # a missing executable fails before anything starts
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
                  native_output_to_stderr(), loopback_udp_scope('LOCALHOST')):
                env = run_environ(lease.domain_id)
                # Every node holds the domain lease and the bag claim until it is gone.
                keep = (lease.fd, claim.fd)
                # The monitor is a peer of the nodes like any other (and dies with a killed run).
                monitor = GraphMonitor(lease.domain_id)
                try:
                    recorder, others = starts[0], starts[1:]
                    # SIGTERM when the launcher dies: the recorder then finishes the bag.
                    start_node(processes, recorder.name, _process_argv(recorder), env,
                               logs, keep_fds=keep, death_signal=signal.SIGTERM)
                    if spec.live is not None:
                        _wait_until(lambda: monitor.status is not None,
                                    f'the recorder did not report on {_system.STATUS_TOPIC}',
                                    start_timeout, monitor, processes, logs)
                        _start_live_view(spec.live, env, logs, monitor, processes,
                                         start_timeout, label, keep_fds=keep)
                    # The plant starts paused and publishes its first sample only when
                    # resumed, so the others come up beside the recorder: the resume waits for
                    # its status and its matches (0.5 s sooner than after its first status).
                    for process in others:
                        start_node(processes, process.name,
                                   _process_argv(process, _overrides_file(process, logs)), env,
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
                        time.sleep(_RUN_POLL)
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
                    with patient_interrupts(label):
                        # Recorder last: it keeps receiving until the others are gone.
                        stop_processes(processes[1:], label=label)
                        stop_processes(processes[:1], label=label)
                        status = monitor.status
                        monitor.close()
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


#: Seconds between the run loop's looks at the sim time: the end of a run is seen within it.
_RUN_POLL = 0.1
#: Fewer new messages than this over :data:`_SETTLE_WINDOW`: the recorder's queues are empty.
_SETTLED_MESSAGES = 50
#: Seconds over which the count must have settled: two of the recorder's 0.1 s status periods.
#: Every per-sample topic and the plant's final report are waited for by count first
#: (:func:`flm_bringup.system.recorder_shortfall`); what they do not cover (the last /rosout
#: lines) is also taken while the recorder, stopped last, drains. A second here cost every run
#: 0.5 s more, and 0.5 s (with 0.2 s status periods) 0.45 s more than this (2026-12-24).
_SETTLE_WINDOW = 0.2


def _wait_for_recorder(monitor: GraphMonitor, processes: Sequence[NodeProcess], logs: Path,
                       label: str, timeout: float = 15.0,
                       expected: dict[str, int] | None = None,
                       reports: dict[str, float] | None = None) -> None:
    """Wait until the recorder has written what it received: its status shows at least
    ``expected`` distinct samples per topic, a /diagnostics report of each status of ``reports``
    from at least that sim time (s), and its message count has stopped climbing.

    After the plant's last sample only ``/diagnostics`` and ``/rosout`` (a few messages a second)
    are still published, so a count that grew by fewer than :data:`_SETTLED_MESSAGES` over the
    last :data:`_SETTLE_WINDOW` seconds means its queues are empty. That alone is not enough: a
    recorder that gets no CPU for a while sends no report either (seen under load: a bag 250
    answers short), and a reliable sample lost on the way is re-sent only at the writer's next
    heartbeat (seconds later); so the wait goes on while a topic is short, as long as ``timeout``
    allows, before the nodes are stopped and their history lost.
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
        say(f'{label}: {timeout:g} s after the run ended the recorder holds '
             + ', '.join(lacking()) + '; stopping it')
    else:
        say(f'{label}: the recorder was still receiving {timeout:g} s after the run ended; '
             'stopping it')


def _settled(history: Sequence[tuple[float, int]], window: float = _SETTLE_WINDOW) -> bool:
    """Whether the recorder's message count grew by fewer than :data:`_SETTLED_MESSAGES` over the
    last ``window`` seconds (reports come every 0.1 s while it changes, none when it does not).
    """
    if not history:
        return False
    now = time.monotonic()
    last_time, last_count = history[-1]
    if now - last_time >= window:
        return True  # no report for a window: nothing written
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
