"""The flm rig, defined once: which nodes make it, their packages and config files, the start
order and what "ready" means.

``launch/flm.launch.py`` builds its ``LaunchDescription`` from :func:`rig`, and ``flm run`` /
``flm table --ros`` / ``flm table --extended --ros`` (:mod:`flm_bringup.runner`) build their
processes from it; neither repeats what is written here.

A rig, in start order
    1. ``recorder`` (package ``flm_bringup``, optional in the launch file: ``record:=false``);
    2. ``plant_node`` (``flm_plant``);
    3. ``observer_node`` (``flm_controller``), only when the controller feeds back the estimate;
    4. the controller, ``<law>_node`` for a law of :data:`CONTROLLERS` (``flm_controller``).

Each node reads ``share/flm_bringup/config/<executable>.yaml`` (:func:`config_path`, found with
``ament_index_python``), then the run's parameter file, then the run's own overrides.

Ready
    The recorder is ready once its latched status (:data:`STATUS_TOPIC`,
    :mod:`flm_tools.recorder_status`) is on the graph. Every other node is ready once the graph
    shows what :attr:`RigNode.subscribes`, :attr:`RigNode.publishes` and :attr:`RigNode.services`
    list. The plant starts paused (``start_paused``) and is resumed through :data:`PAUSE_SERVICE`
    only when, besides, the recorder's status says it holds the parameter snapshot of every other
    node of the rig and has matched a publisher on every per-sample topic they publish
    (:func:`recorder_problems`), and every node reports on /diagnostics that each of its
    per-sample publishers has matched, on its own side, every subscriber of the topic, and each
    of its per-sample subscriptions every publisher of the rig (:func:`match_problems`): so no
    sample is sent before the bag and the nodes it is for can take it, in lockstep as in realtime.

Recorded
    In a recorded rig the recorder reads none of :data:`TAPPED_TOPICS`: the plant hands it their
    messages in batches on :data:`TAP_TOPIC` (``sample_tap: true`` on both, set by
    :func:`rig_plan`; :mod:`flm_ros_common.sample_tap`), so the plant publishes the tap too and
    the tapped topics need the recorder neither as a subscriber nor as a reader.

Processes
    Each node is a process of its own, or, composed (:func:`rig_processes`), the loop's nodes
    share one ``composed_loop`` process beside the recorder's: the same nodes, so the same
    readiness, topics and bag; ``flm table --ros`` composes (a batch), ``flm run`` and the launch
    file do not unless asked (``--compose``, ``compose:=true``).

Required
    Every node of a rig is required: one that exits ends the run (the launch file's
    ``OnProcessExit`` handlers emit ``Shutdown``; ``flm run`` stops the others and fails).

No rclpy here: the launch file and the offline commands import this module.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from flm_core.errors import FlmUsageError
from flm_core.laws import CONTROLLER_KINDS, LAWS
from flm_ros_common.interface import SERVICES, TOPIC_SPECS, TOPICS, matched_key, matched_publishers_key
from flm_ros_common.sample_tap import TAP_ROLES
from flm_ros_common.scheduling import RIG_REALTIME_PRIORITY
from flm_tools.recorder_status import STATUS_TOPIC as RELATIVE_STATUS_TOPIC
from flm_tools.recorder_status import RecorderStatus

__all__ = [
    'BRINGUP_PACKAGE',
    'CONTROLLERS',
    'PAUSE_SERVICE',
    'LAUNCH_ARGUMENTS',
    'STATUS_TOPIC',
    'RigNode',
    'NODES',
    'rig',
    'TAPPED_TOPICS',
    'TAP_TOPIC',
    'NodeStart',
    'rig_plan',
    'COMPOSED_EXECUTABLE',
    'LOOP_ROLES',
    'ProcessStart',
    'rig_processes',
    'config_path',
    'recorder_problems',
    'match_problems',
    'graph_problems',
    'start_problems',
    'blocked_problems',
    'RigBlockedError',
    'run_samples',
    'recorder_shortfall',
]

#: The package whose share directory holds ``config/`` and ``launch/``.
BRINGUP_PACKAGE = 'flm_bringup'
#: The sliding-mode laws, each a ``<law>_node`` executable of flm_controller.
CONTROLLERS = CONTROLLER_KINDS
#: The plant's pause service (``std_srvs/SetBool``): ``false`` resumes it.
PAUSE_SERVICE = '/' + SERVICES['pause']
#: The recorder's latched status (``diagnostic_msgs/DiagnosticStatus``).
STATUS_TOPIC = '/' + RELATIVE_STATUS_TOPIC


#: The launch file's arguments: name -> (default, description, choices or None). Each maps onto
#: :func:`rig_plan` (``start_timeout`` onto ``rig_starter --timeout``, ``compose`` onto
#: :func:`rig_processes`), as ``flm run``'s options do.
LAUNCH_ARGUMENTS = {
    'controller': ('ismc', 'sliding-mode law: ' + '; '.join(f'{e.kind} ({e.description})'
                                                           for e in LAWS.values()), list(CONTROLLERS)),
    'observer': ('false', 'close the loop through observer_node (the controller feeds back its '
                 'estimate from the encoder, the strain gauge and the applied voltage)',
                 ['true', 'false']),
    'disturbance': ('false', "add the paper's eq 27 disturbance, 0.02 sin(t), to every state "
                    'derivative', ['true', 'false']),
    'mode': ('lockstep', 'plant stepping: lockstep (steps once the command for the sample is in; '
             'deterministic) or realtime (wall-clock timer at the plant rate)', ['lockstep', 'realtime']),
    'duration': ('', "sim seconds the plant runs (its stop_time); empty: the config file's (0, "
                 'until shut down)', None),
    'link_model': ('', "the simulated link: lumped (the paper's model) or beam (N bending modes, "
                   "docs/beam.md); empty: the config file's (lumped)", None),
    'link_modes': ('', "beam: bending modes N (1-8); empty: the config file's (5)", None),
    'modal_damping': ('', "beam: modal damping ratio zeta (0-1); empty: the config file's (0)", None),
    'record': ('true', 'start the MCAP recorder (flm_bringup recorder)', ['true', 'false']),
    'bag': ('', 'path of the MCAP bag the recorder writes (an existing file is never overwritten); '
            "empty: the recorder's default name", None),
    'params_file': ('', 'extra parameter YAML applied after the per-node config files, with a '
                    'node_name: ros__parameters: section per node (or /** for all); empty: none',
                    None),
    'start_timeout': ('60', 'seconds rig_starter waits for the rig to come up before it ends the '
                      'launch, naming what is missing', None),
    'compose': ('false', 'run plant, observer and controller in one composed_loop process beside the '
                "recorder's (the same nodes, topics and bag; a lockstep run in about half the "
                'time); false: a process per node', ['true', 'false']),
}


def _absolute(*roles: str) -> tuple[str, ...]:
    return tuple('/' + TOPIC_SPECS[role].name.lstrip('/') for role in roles)


#: The topics a recorded rig's recorder writes from the plant's tap, not from a subscription
#: (:mod:`flm_ros_common.sample_tap`), and the tap.
TAPPED_TOPICS = _absolute(*TAP_ROLES)
TAP_TOPIC = _absolute('sample_tap')[0]


def _tapped(nodes) -> tuple[str, ...]:
    """The topics the rig's recorder reads from the plant's tap (none in a rig without it)."""
    return TAPPED_TOPICS if any(TAP_TOPIC in node.publishes for node in nodes) else ()


class RigBlockedError(FlmUsageError):
    """A rig that cannot come up as it was started, by its own nodes' reports: waiting is no use."""


def blocked_problems(nodes: tuple[RigNode, ...], reports: dict[str, dict[str, str]]) -> list[str]:
    """What the rig's nodes report they will never do as started (empty: nothing).

    A node's /diagnostics report lists every per-sample publisher it has (``subscriptions
    <topic>``): a recorded rig's plant whose report has no tap runs with ``sample_tap`` false
    and never sends the recorder a sample.
    """
    return [f'{node.name} runs with sample_tap false, so the recorder would never get a sample '
            '(a recorded rig needs sample_tap:=true on the plant and the recorder, as rig_plan '
            'sets)' for node in nodes if _untapped(node, reports.get(node.status_name))]


def _untapped(node: RigNode, values: dict[str, str] | None) -> bool:
    """Whether ``node`` should publish the tap and its report (``values``) says it has none."""
    return bool(TAP_TOPIC in node.publishes and values and matched_key(TAP_TOPIC) not in values)


def _per_sample(node_role: str) -> tuple[str, ...]:
    """The topics (absolute) a node of ``node_role`` publishes every sample or every
    ``clock_decimation`` samples whatever its settings (:data:`TOPIC_SPECS`).
    """
    return _absolute(*(role for role, spec in TOPIC_SPECS.items()
                       if spec.rate in ('sample', 'clock') and node_role in spec.publishers))


@dataclass(frozen=True)
class RigNode:
    """One node of the rig.

    Attributes
    ----------
    executable : str
        Executable, node name and config file stem.
    package : str
        Ament package that installs the executable (``ros2 run <package> <executable>``).
    module : str
        Python module whose ``main`` the executable runs.
    role : {'recorder', 'plant', 'observer', 'controller', 'viewer', 'starter', 'composition'}
    publishes : tuple of str
        Per-sample topics (absolute) it publishes: the recorder must have matched each before
        the plant is resumed; the graph must show them for the node to be ready.
    subscribes : tuple of str
        Topics (absolute) the graph must show it subscribed to for it to be ready.
    services : tuple of str
        Services it must offer to be ready.
    """

    executable: str
    package: str
    module: str
    role: str
    publishes: tuple[str, ...] = ()
    subscribes: tuple[str, ...] = ()
    services: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        """The node's name (no namespace): the executable's."""
        return self.executable

    @property
    def full_name(self) -> str:
        """The node's fully qualified name, as its parameter snapshot carries it."""
        return '/' + self.executable

    @property
    def status_name(self) -> str:
        """The name of its /diagnostics status (``/plant_node: plant``)."""
        return f'{self.full_name}: {self.role}'

    @property
    def config(self) -> str:
        """Its file of ``share/flm_bringup/config``."""
        return f'{self.executable}.yaml'


def _controller(law: str) -> RigNode:
    return RigNode(f'{law}_node', 'flm_controller', f'flm_controller.{law}_node', 'controller',
                   publishes=_per_sample('controller'))


#: The executable that hosts a composed rig's loop nodes (:func:`rig_processes`).
COMPOSED_EXECUTABLE = 'composed_loop'


#: Every node a rig can have, by executable.
NODES: dict[str, RigNode] = {
    'recorder': RigNode('recorder', BRINGUP_PACKAGE, 'flm_tools.recorder', 'recorder'),
    'plant_node': RigNode('plant_node', 'flm_plant', 'flm_plant.plant_node', 'plant',
                          publishes=_per_sample('plant'),
                          subscribes=_absolute('voltage_command'),
                          services=(PAUSE_SERVICE,)),
    'observer_node': RigNode('observer_node', 'flm_controller', 'flm_controller.observer_node',
                             'observer',
                             publishes=_per_sample('observer'),
                             subscribes=_absolute('measured')),
    **{f'{law}_node': _controller(law) for law in CONTROLLERS},
    # not part of a rig: `flm run --live` starts it beside one (a Foxglove WebSocket server); it
    # takes command-line options (--host, --port), no parameters, so it has no config file
    'live_view': RigNode('live_view', BRINGUP_PACKAGE, 'flm_tools.live_view', 'viewer'),
    # not part of a rig either: the launch file starts it beside one to resume the paused plant once
    # start_problems is empty (flm run applies the same rule in-process); options, no parameters
    'rig_starter': RigNode('rig_starter', BRINGUP_PACKAGE, 'flm_bringup.rig_starter', 'starter'),
    # not a node: the process that hosts a composed rig's loop nodes (rig_processes); its nodes
    # read their own config files, so it has none
    COMPOSED_EXECUTABLE: RigNode(COMPOSED_EXECUTABLE, BRINGUP_PACKAGE, 'flm_bringup.composed',
                                 'composition'),
}


def rig(controller: str = 'ismc', *, observer: bool = False, record: bool = True,
        state_topic: str | None = None) -> tuple[RigNode, ...]:
    """The nodes of one rig, in start order.

    Parameters
    ----------
    controller : str
        A law of :data:`CONTROLLERS`.
    observer : bool
        Put ``observer_node`` between plant and controller (the controller then feeds back
        ``flm/observer/joint_states``).
    record : bool
        Include the recorder (first).
    state_topic : str, optional
        The controller's feedback topic (absolute) when it is neither default.

    Returns
    -------
    tuple of RigNode

    Raises
    ------
    FlmUsageError
        For an unknown controller.
    """
    if controller not in CONTROLLERS:
        raise FlmUsageError(f'unknown controller {controller!r}; known: {", ".join(CONTROLLERS)}')
    feedback = state_topic or ('/' + TOPICS['observer_state'] if observer
                               else '/' + TOPICS['joint_states'])
    law = NODES[f'{controller}_node']
    law = RigNode(law.executable, law.package, law.module, law.role, law.publishes,
                  subscribes=(feedback,))
    nodes = [NODES['recorder']] if record else []
    plant = NODES['plant_node']
    if record:
        # the recorder reads the plant's tap (rig_plan sets sample_tap on both)
        plant = replace(plant, publishes=plant.publishes + (TAP_TOPIC,))
    nodes.append(plant)
    if observer:
        nodes.append(NODES['observer_node'])
    nodes.append(law)
    return tuple(nodes)


#: The loop's roles: what real time runs under SCHED_FIFO (:func:`rig_plan`) and what a composed
#: rig runs in one process (:func:`rig_processes`; the recorder stays a process of its own).
LOOP_ROLES = ('plant', 'observer', 'controller')


@dataclass(frozen=True)
class NodeStart:
    """How one node of a rig is started: its parameter layers, in the order they apply.

    Attributes
    ----------
    node : RigNode
        The node.
    files : tuple of Path
        Parameter files: its own of ``share/flm_bringup/config``, then the run's params file.
    overrides : dict
        ``{name: value}`` applied after the files (``-p name:=value``; a launch file's dict).
    """

    node: RigNode
    files: tuple[Path, ...]
    overrides: dict


def rig_plan(controller: str = 'ismc', *, observer: bool = False, record: bool = True,
             params_file: str | Path | None = None, bag: str | Path | None = None,
             duration: float | None = None, mode: str | None = None,
             disturbance: bool | None = None, node_parameters: dict | None = None,
             ) -> tuple[NodeStart, ...]:
    """Every node of a rig with its parameter layers: what ``flm run`` and the launch file start.

    The layers, each over the one before: the node's config file (:func:`config_path`), the
    ``params_file``, the options (the recorder's ``bag``; the plant's ``stop_time`` = ``duration``,
    ``mode``, ``disturbance.enabled`` and always ``start_paused``, since a rig is resumed only once
    :func:`start_problems` is empty; the controller's ``state_topic`` when it feeds back the
    observer; with ``mode='realtime'`` the loop nodes' ``realtime_priority``,
    :data:`~flm_ros_common.scheduling.RIG_REALTIME_PRIORITY`), then ``node_parameters`` per
    executable.

    Parameters
    ----------
    controller, observer, record
        As :func:`rig`.
    params_file : path, optional
        One YAML for every node (``node_name: ros__parameters:`` sections).
    bag : path, optional
        The recorder's bag; ``None`` leaves it to the config file.
    duration : float, optional
        The plant's ``stop_time``; ``None`` leaves it to the files (0: run until stopped).
    mode : {'lockstep', 'realtime'}, optional
        The plant's stepping; ``None`` leaves it to the files.
    disturbance : bool, optional
        The plant's ``disturbance.enabled``; ``None`` leaves it to the files.
    node_parameters : dict, optional
        ``{executable: {name: value}}``, last.

    Returns
    -------
    tuple of NodeStart
        In start order (:func:`rig`).

    Raises
    ------
    FlmUsageError
        For an unknown controller, or flm_bringup's config files not installed.
    """
    node_parameters = node_parameters or {}
    plan = []
    for node in rig(controller, observer=observer, record=record):
        files = [config_path(node)]
        if params_file is not None:
            files.append(Path(params_file))
        overrides: dict = {}
        if node.role == 'recorder' and bag is not None:
            overrides['bag'] = str(bag)
        elif node.role == 'plant':
            if duration is not None:
                overrides['stop_time'] = float(duration)
            overrides['start_paused'] = True
            if mode is not None:
                overrides['mode'] = mode
            if disturbance is not None:
                overrides['disturbance.enabled'] = bool(disturbance)
        elif node.role == 'controller' and observer:
            overrides['state_topic'] = TOPICS['observer_state']
        if mode == 'realtime' and node.role in LOOP_ROLES:
            # A loop with deadlines runs as a real-time controller does (flm_ros_common.scheduling).
            overrides['realtime_priority'] = RIG_REALTIME_PRIORITY
        overrides.update(node_parameters.get(node.executable, {}))
        if record and node.role in ('recorder', 'plant'):
            # Last: the readiness of a recorded rig waits for the tap (rig), whatever the files say.
            overrides['sample_tap'] = True
        plan.append(NodeStart(node, tuple(files), overrides))
    return tuple(plan)


class _QuotedString(str):
    """A string parameter value, written single-quoted: rcl reads an unquoted ``1e3``, ``inf``,
    ``y`` or ``n`` as a number or a bool, and a string parameter must stay a string.
    """


class _ParameterDumper(yaml.SafeDumper):
    """PyYAML's safe dumper, with :class:`_QuotedString` single-quoted."""


_ParameterDumper.add_representer(_QuotedString, lambda dumper, value: dumper.represent_scalar(
    'tag:yaml.org,2002:str', str(value), style="'"))


def _quoted(value):
    """``value`` with its strings (those of a list, the values of a mapping) as
    :class:`_QuotedString`; a mapping's keys stay as they are.
    """
    if isinstance(value, str):
        return _QuotedString(value)
    if isinstance(value, (list, tuple)):
        return [_quoted(item) for item in value]
    if isinstance(value, dict):
        return {key: _quoted(item) for key, item in value.items()}
    return value


@dataclass(frozen=True)
class ProcessStart:
    """One process of a rig and the nodes it hosts.

    Attributes
    ----------
    executable : str
        The executable (a key of :data:`NODES`): the node's own, or :data:`COMPOSED_EXECUTABLE`.
    arguments : tuple of str
        Its options before ``--ros-args`` (the composition's ``--controller LAW``, ``--observer``).
    nodes : tuple of NodeStart
        The nodes it hosts with their parameter layers, in start order.
    """

    executable: str
    arguments: tuple[str, ...]
    nodes: tuple[NodeStart, ...]

    @property
    def name(self) -> str:
        """The process's name in messages: its executable's."""
        return self.executable

    @property
    def files(self) -> tuple[Path, ...]:
        """Every parameter file of its nodes, each once, in order: the nodes' own config files
        (each a ``node_name:`` section), then the run's params file. For one node, its layers.
        """
        own = [start.files[0] for start in self.nodes]
        shared = [path for start in self.nodes for path in start.files[1:]]
        return tuple(dict.fromkeys(own + shared))

    def overrides_by_node(self) -> dict[str, dict]:
        """``{node_name: {'ros__parameters': overrides}}``: the last layer as a parameter file,
        which reaches each node alone (``-p`` reaches every node of a process).
        """
        return {start.node.name: {'ros__parameters': dict(start.overrides)}
                for start in self.nodes if start.overrides}

    def overrides_yaml(self) -> str:
        """:meth:`overrides_by_node` as the text of a parameter file (what ``flm run`` and the
        launch file give a composed process as its last ``--params-file``).
        """
        return yaml.dump(_quoted(self.overrides_by_node()), Dumper=_ParameterDumper,
                         sort_keys=False)


def rig_processes(plan: tuple[NodeStart, ...], compose: bool = False) -> tuple[ProcessStart, ...]:
    """The processes that run ``plan`` (:func:`rig_plan`), in start order.

    Separate (the default), each node is a process of its own, its executable the node's. Composed,
    the loop's nodes (:data:`LOOP_ROLES`: plant, observer, controller) share one
    :data:`COMPOSED_EXECUTABLE` process, spun by one executor (:mod:`flm_bringup.composed`: the
    same node classes, names, topics, services and parameters; a lockstep run is bit for bit the
    separate one), and the recorder stays a process of its own, writing on the other core. A
    lockstep sample then costs no wake-up of another process: ``flm table --ros``'s four cases ran
    at 2.9-4.3x real time composed against 1.8-1.9x separate, interleaved (2026-12-24, this
    2-core machine, ``flm sweep --runs 1000 --duration 20`` in 4.8 s).

    Parameters
    ----------
    plan : tuple of NodeStart
        The rig's nodes with their layers.
    compose : bool
        Run the loop's nodes in one process.

    Returns
    -------
    tuple of ProcessStart
    """
    if not compose:
        return tuple(ProcessStart(start.node.executable, (), (start,)) for start in plan)
    loop = tuple(start for start in plan if start.node.role in LOOP_ROLES)
    controller = next(start.node.executable for start in loop if start.node.role == 'controller')
    arguments = ('--controller', controller.removesuffix('_node'))
    if any(start.node.role == 'observer' for start in loop):
        arguments += ('--observer',)
    processes = []
    for start in plan:
        if start.node.role not in LOOP_ROLES:
            processes.append(ProcessStart(start.node.executable, (), (start,)))
        elif start is loop[0]:
            processes.append(ProcessStart(COMPOSED_EXECUTABLE, arguments, loop))
    return tuple(processes)


def config_path(node: RigNode | str) -> Path:
    """``share/flm_bringup/config/<file>`` of the installed package.

    Parameters
    ----------
    node : RigNode or str
        A node (its :attr:`RigNode.config`) or a file name.

    Raises
    ------
    FlmUsageError
        If flm_bringup is not installed or the file is not in its share directory.
    """
    name = node.config if isinstance(node, RigNode) else str(node)
    try:
        share = Path(get_package_share_directory(BRINGUP_PACKAGE))
    except PackageNotFoundError:
        raise FlmUsageError(f'package {BRINGUP_PACKAGE} is not in the ament index (AMENT_PREFIX_PATH): '
                            'install it (make venv, or colcon build and source it)') from None
    path = share / 'config' / name
    if not path.is_file():
        raise FlmUsageError(f'config file {name!r} is not in {share / "config"}: reinstall '
                            f'{BRINGUP_PACKAGE} (make venv)')
    return path


def recorder_problems(nodes: tuple[RigNode, ...], status: RecorderStatus | None) -> list[str]:
    """What the recorder still lacks before the plant may be resumed (empty: ready).

    Parameters
    ----------
    nodes : tuple of RigNode
        The rig (:func:`rig`).
    status : RecorderStatus or None
        The recorder's latest status, ``None`` before the first.

    Returns
    -------
    list of str
        One phrase per missing item: a node whose parameter snapshot it does not hold, a
        per-sample topic on which it has matched no publisher.
    """
    if status is None:
        return ['no status from the recorder']
    others = [node for node in nodes if node.role != 'recorder']
    tapped = _tapped(nodes)
    problems = [f'the parameters of {node.name}' for node in others
                if node.full_name not in status.parameters]
    problems += [f'a publisher on {topic}' for node in others for topic in node.publishes
                 if topic not in tapped and status.publishers.get(topic, 0) < 1]
    return problems


def run_samples(duration: float, rate: float, lockstep: bool) -> dict[str, int]:
    """The distinct samples per topic a recorder holds once a run has ended.

    Every sample ``t_0 .. t_N`` of ``flm/joint_states`` (the final state at ``duration``
    included; its effort is the voltage of the step before it) and, in lockstep, every step's
    command. Counted as the recorder's ``samples <topic>`` counts them: a re-sent sample
    (and each answer to it) once, so that a copy cannot stand in for a sample still on the way.
    A recorder's own silence does not say it is done (starved of CPU it sends no report either):
    waiting until it holds these does.

    Parameters
    ----------
    duration : float
        The run's sim time (s).
    rate : float
        The plant's rate (Hz).
    lockstep : bool
        Whether the plant waited for each answer.

    Returns
    -------
    dict
        ``{absolute topic: samples}``.
    """
    samples = round(duration * rate) + 1
    # The state's effort carries the voltage of the step before it, so the bag holds the run's
    # last applied voltage once it holds the last state.
    expected = {'/' + TOPICS['joint_states']: samples}
    if lockstep:
        expected['/' + TOPICS['voltage_command']] = samples - 1
    return expected


def recorder_shortfall(status: RecorderStatus | None, expected: dict[str, int],
                       reports: dict[str, float] | None = None) -> list[str]:
    """What a recorder's status says its bag still lacks of a run.

    Parameters
    ----------
    status : RecorderStatus or None
        The recorder's newest status (None: none yet, everything is lacking).
    expected : dict
        ``{absolute topic: distinct samples}`` (:func:`run_samples`).
    reports : dict, optional
        ``{status name: sim time (s)}``: the bag must hold a /diagnostics report of each from at
        least that sim time (the plant's from the end of the run carries its counters).

    Returns
    -------
    list of str
        One phrase per topic short of its samples and per report not yet held; empty when the
        bag holds the run.
    """
    status = status if status is not None else RecorderStatus()
    lacking = []
    for topic, count in expected.items():
        held = status.topic_samples.get(topic, 0)
        if held < count:
            lacking.append(f'{held} of the {count} samples on {topic}')
    lacking += [f'no report of {name} from the end of the run' for name, sim_time in (reports or {}).items()
                if status.reported_sim_time.get(name, -1.0) < sim_time]
    return lacking


def match_problems(nodes: tuple[RigNode, ...], reports: dict[str, dict[str, str]],
                   graph_subscribers: dict[str, int]) -> list[str]:
    """The per-sample publishers that do not yet send to every subscriber of their topic, and the
    per-sample subscriptions that do not yet hear every publisher of the rig on theirs.

    A subscription the recorder reports matched, or the graph shows, may still miss what is
    published next: the publisher sends only to the subscriptions it has matched itself, and a
    subscription takes only what publishers it has matched itself send
    (:class:`flm_ros_common.executor.EndpointMatches`); each node reports both on /diagnostics.

    Parameters
    ----------
    nodes : tuple of RigNode
        The rig (:func:`rig`).
    reports : dict
        The newest /diagnostics values per status name (``{'/plant_node: plant': {key: value}}``).
    graph_subscribers : dict
        ``{topic: subscriptions the graph shows}`` for the rig's per-sample topics.

    Returns
    -------
    list of str
        One phrase per endpoint short of its matches (empty: every one is matched). A published
        topic needs at least the recorder and the rig's nodes that subscribe to it, and at least as
        many as the graph shows; a subscribed topic needs the rig's nodes that publish it (the
        recorder's own side is :func:`recorder_problems`).
    """
    recording = any(node.role == 'recorder' for node in nodes)
    tapped = _tapped(nodes)
    members = [node for node in nodes if node.role not in ('recorder', 'viewer')]
    problems = []

    def count(values, key):
        try:
            return int(values.get(key, 0))
        except ValueError:
            return 0

    for node in members:
        values = reports.get(node.status_name, {})
        for topic in node.publishes:
            if topic == TAP_TOPIC and _untapped(node, values):
                problems.append(f'{node.name} tapping its samples for the recorder (it runs with '
                                'sample_tap false)')  # never to come: blocked_problems
                continue
            need = max(int(recording and topic not in tapped)
                       + sum(topic in other.subscribes for other in nodes),
                       graph_subscribers.get(topic, 0))
            have = count(values, matched_key(topic))
            if have < need:
                problems.append(f'{node.name} sending {topic} to all {need} subscribers '
                                f'({have} matched)')
        for topic in node.subscribes:
            need = sum(topic in other.publishes for other in members)
            have = count(values, matched_publishers_key(topic))
            if have < need:
                problems.append(f'{node.name} hearing {topic} from all {need} publishers '
                                f'({have} matched)')
    return problems


def graph_problems(nodes: tuple[RigNode, ...], graph, service_ready=None) -> list[str]:
    """What the graph does not yet show of the rig's nodes (empty: every node is up).

    Parameters
    ----------
    nodes : tuple of RigNode
        The rig (:func:`rig`).
    graph : rclpy.node.Node
        Any node on the rig's domain: its ``get_publishers_info_by_topic``,
        ``get_subscriptions_info_by_topic`` and ``get_service_names_and_types`` are asked.
    service_ready : callable, optional
        ``service -> bool`` where a client's own readiness should decide (the launcher's
        pause client); default: the graph has a server of it.

    Returns
    -------
    list of str
        One phrase per missing endpoint: ``plant_node publishing /clock``.
    """
    def names(endpoints):
        return {info.node_name for info in endpoints}

    services = None
    problems = []
    for node in nodes:
        if node.role == 'recorder':
            continue
        problems += [f'{node.name} subscribing to {topic}' for topic in node.subscribes
                     if node.name not in names(graph.get_subscriptions_info_by_topic(topic))]
        problems += [f'{node.name} publishing {topic}' for topic in node.publishes
                     if node.name not in names(graph.get_publishers_info_by_topic(topic))]
        for service in node.services:
            if service_ready is not None:
                ready = service_ready(service)
            else:
                if services is None:
                    services = {name for name, _ in graph.get_service_names_and_types()}
                ready = service in services
            if not ready:
                problems.append(f'{node.name} serving {service}')
    return problems


def start_problems(nodes: tuple[RigNode, ...], graph, status: RecorderStatus | None,
                   reports: dict[str, dict], service_ready=None) -> list[str]:
    """Everything the plant's resume waits for (empty: resume it): the one readiness rule.

    ``flm run``, ``flm table --ros`` and the system tests start a rig paused and resume it only
    once this is empty: the graph shows every node's endpoints (:func:`graph_problems`), the
    recorder holds every snapshot and has matched every per-sample publisher
    (:func:`recorder_problems`, only for a rig with a recorder), and every node reports its
    per-sample endpoints matched on its own side (:func:`match_problems`).

    Parameters
    ----------
    nodes : tuple of RigNode
        The rig (:func:`rig`).
    graph : rclpy.node.Node
        A node on the rig's domain (graph queries only).
    status : RecorderStatus or None
        The recorder's newest status.
    reports : dict
        The newest /diagnostics values per status name.
    service_ready : callable, optional
        As :func:`graph_problems`.

    Raises
    ------
    RigBlockedError
        When a node's own report says the rig never comes up as started
        (:func:`blocked_problems`): the waiters stop at once, naming it.
    """
    blocked = blocked_problems(nodes, reports)
    if blocked:
        raise RigBlockedError('the rig cannot come up as started: ' + '; '.join(blocked))
    problems = graph_problems(nodes, graph, service_ready)
    if any(node.role == 'recorder' for node in nodes):
        problems += recorder_problems(nodes, status)
    topics = {topic for node in nodes for topic in node.publishes}
    problems += match_problems(nodes, reports, {topic: graph.count_subscribers(topic) for topic in topics})
    return problems
