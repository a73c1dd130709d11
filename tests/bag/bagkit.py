"""Helpers of the bag tests: bags written as the ROS graph would write them, and small fixtures.

:func:`write_run_bag` turns an offline :class:`~flm_core.simulation.SimulationResult` into the
bag the recorder writes for the same run through the nodes, in either topic contract:

``contract='old'`` (bags of before issue 24)
    per sample ``t_k`` the plant's ``/clock``, ``flm/joint_states`` and
    ``flm/measured_joint_states``, the controller's ``flm/voltage_command``, ``flm/reference`` and
    ``flm/controller_state``, the plant's ``flm/applied_voltage`` (stamped ``t_k``);
``contract='new'``
    per sample the states with the voltage held over the step that ended at them in
    ``effort[0]`` (0 V at ``t_0``), ``flm/voltage_command``, ``/clock`` every
    ``clock_decimation`` samples only, and ``flm/reference`` / ``flm/controller_state`` only with
    ``publish_internals``;

the final state at ``t_N``; latched ``flm/node_parameters`` snapshots of ``plant_node`` and the
controller node; ``/diagnostics`` from the plant. The internals are those the controller node
computes (:func:`node_internals`). Options add lockstep re-sends (duplicate stamps) and a plant
reset.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from flm_core.laws import CONTROLLER_SPECS, make_controller, retune_from_values
from flm_core.plant import make_plant
from flm_core.references import REFERENCE_SPECS
from flm_core.simulation import SimulationResult, resolve_run, split_settings
from flm_ros_common.interface import (
    CONTROLLER_STATE_NAMES,
    REFERENCE_NAMES,
    named_values_message,
    stamp_from_nanoseconds,
    state_message,
    voltage_message,
)
from flm_tools.bag import BagWriter

WALL0 = 1_700_000_000_000_000_000  # a wall-clock epoch for log times (ns)
PERIOD_NS = 1_000_000


def snapshot(node: str, values: Mapping[str, object], stamp_ns: int = 0) -> ParameterEvent:
    """What ``ParameterGuard.publish_snapshot`` sends: every parameter in ``new_parameters``."""
    event = ParameterEvent(node=node)
    event.stamp = stamp_from_nanoseconds(stamp_ns)
    event.new_parameters = [Parameter(name, value=value).to_parameter_msg()
                            for name, value in sorted(values.items())]
    return event


def plant_parameters(settings: Mapping[str, object], **node) -> dict:
    """``plant_node``'s parameters for resolved simulation ``settings``."""
    plant, _, sim = split_settings(settings)
    values = dict(plant)
    values.update({'rate': float(sim['rate']), 'mode': 'lockstep', 'command_timeout': 0.5,
                   'resend_period': 0.2, 'stop_time': float(sim['duration']),
                   'start_paused': False, 'diagnostics_period': 1.0, 'use_sim_time': False})
    values.update(node)
    return values


def controller_parameters(settings: Mapping[str, object], **node) -> dict:
    """A controller node's parameters for resolved simulation ``settings``."""
    names = {s.name for s in CONTROLLER_SPECS} | {s.name for s in REFERENCE_SPECS}
    values = {k: v for k, v in settings.items() if k in names}
    values.update({'state_topic': 'flm/joint_states', 'use_sim_time': True})
    values.update(node)
    return values


def node_internals(result) -> list[list[float]]:
    """The seven internals the controller node publishes at each sample of ``result``: its law's
    ``update`` at ``t = stamp_ns * 1e-9``, as ``smc_node`` computes them (the voltage checked
    against the simulated command, so a bag can only hold what the node would send).
    """
    recorded = getattr(result, 'node_internals', None)
    if recorded is not None:
        return recorded
    law = make_controller(result.controller, result.settings)
    period = round(1e9 / float(result.settings['rate']))
    rows = []
    for k, state in enumerate(result.states.tolist()):
        out = law.update(k * period * 1e-9, state)
        assert out.voltage == result.command[k], (k, out.voltage, result.command[k])
        rows.append([out.error, out.error_rate, out.error_integral, out.sliding, out.equivalent,
                     out.switching, out.voltage])
    return rows


def diagnostics(stamp_ns: int, **counters) -> DiagnosticArray:
    """A plant ``/diagnostics`` report with the given counters."""
    status = DiagnosticStatus(name='plant_node: plant', hardware_id='flm_sim', message='running')
    status.values = [KeyValue(key=k, value=str(v)) for k, v in counters.items()]
    array = DiagnosticArray(status=[status])
    array.header.stamp = stamp_from_nanoseconds(stamp_ns)
    return array


def retuned_run(kind: str, settings: Mapping[str, object], at: int,
                changes: Mapping[str, object]) -> SimulationResult:
    """A closed-loop run (no disturbance) whose controller is retuned before it answers sample
    ``at``, as ``smc_node`` applies a ``ros2 param set`` (:func:`retune_from_values`).

    ``settings`` are the run's (as :func:`simulate` takes them, those in force at the start);
    the result carries the node's internals per sample (``node_internals``).
    """
    values, plant_values, controller_values, sim_values, time = resolve_run(settings)
    period = round(1e9 / sim_values['rate'])
    plant = make_plant(plant_values, period * 1e-9)
    law = make_controller(kind, controller_values)
    rows, internals = [], []
    for k in range(len(time)):
        if k == at:
            retune_from_values(law, kind, changes, {**controller_values, **changes})
        state = list(plant.joints)
        out = law.update(k * period * 1e-9, state)
        rows.append((*state, out.voltage, plant.step(out.voltage), *out.reference, out.sliding))
        internals.append([out.error, out.error_rate, out.error_integral, out.sliding,
                          out.equivalent, out.switching, out.voltage])
    table = np.array(rows)
    states = table[:, :4]
    result = SimulationResult(kind, time, states, table[:, 5], table[:, 4], table[:, 6:9],
                              states[:, 0] - table[:, 6], table[:, 9], np.array(plant.joints),
                              settings=values)
    result.node_internals = internals
    return result


class RunBag:
    """Writes the messages of runs into one :class:`BagWriter` with increasing log times."""

    def __init__(self, path: Path | None, namespace: str = '', writer=None, **options) -> None:
        self.writer = writer if writer is not None else BagWriter(path, **options)
        self.prefix = namespace.rstrip('/') + '/flm/'
        self.log_time = WALL0
        self.counts: dict[str, int] = {}

    def topic(self, name: str) -> str:
        return name if name.startswith('/') else self.prefix + name

    def write(self, name: str, message, step_ns: int = 10_000) -> None:
        self.log_time += step_ns
        topic = self.topic(name)
        self.writer.write_message(topic, message, self.log_time, self.log_time - 5_000)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def run(self, result, controller_node: str | None = None, resend: int = 0,
            counters: Mapping[str, int] | None = None, plant_values: Mapping | None = None,
            duplicate_garbage: bool = False, contract: str = 'old',
            publish_internals: bool = False, clock_decimation: int = 10,
            lost_states=()) -> None:
        """Write the messages of one run (``result`` from :func:`simulate`).

        ``controller_node`` defaults to ``/<controller>_node``. ``resend`` re-sends each state
        that many times (lockstep re-sends); with ``duplicate_garbage`` each re-send is first
        preceded by a different message with the same stamp on every aligned topic, which the
        last, correct one must win over. ``contract`` is ``'old'`` or ``'new'`` (see the module
        docstring); ``publish_internals`` and ``clock_decimation`` are the new contract's
        controller and plant parameters. The states numbered in ``lost_states`` (with their
        sensor readings) are left out, as a recorder that lost them would.
        """
        if contract not in ('old', 'new'):
            raise ValueError(f'contract {contract!r} is not old or new')
        new = contract == 'new'
        controller_node = controller_node or f'/{result.controller}_node'
        settings = result.settings
        rate = float(settings['rate'])
        period = round(1e9 / rate)
        plant_node = {**plant_parameters(settings), **(plant_values or {})}
        controller_node_values = controller_parameters(settings)
        if new:
            plant_node['clock_decimation'] = clock_decimation
            controller_node_values['publish_internals'] = publish_internals
        self.write('node_parameters', snapshot('/plant_node', plant_node))
        self.write('node_parameters', snapshot(controller_node, controller_node_values))
        internals = node_internals(result)
        recorded_internals = not new or publish_internals
        n = len(result.time)
        for k in range(n + 1):
            stamp = stamp_from_nanoseconds(k * period)
            state = result.states[k] if k < n else result.final_state
            # new: the voltage held over the step that ended at t_k (0 V at a run's start)
            effort = [float(result.voltage[k - 1]) if k else 0.0, 0.0] if new else []
            if not new or k % clock_decimation == 0 or k == n:
                self.write('/clock', Clock(clock=stamp))
            for _ in range(1 + resend):
                if k in lost_states:
                    break
                if duplicate_garbage:
                    self.write('joint_states', state_message(stamp, [9.0, 9.0, 9.0, 9.0]))
                message = state_message(stamp, state)
                message.effort = effort
                self.write('joint_states', message)
                measured = JointState(name=['hub', 'link'], position=[float(state[0]),
                                                                       float(state[1])],
                                      effort=effort)
                measured.header.stamp = stamp
                self.write('measured_joint_states', measured)
            if k == n:
                break
            reference = result.reference[k]
            if duplicate_garbage:
                self.write('voltage_command', voltage_message(stamp, 99.0))
                if recorded_internals:
                    self.write('reference', named_values_message(stamp, REFERENCE_NAMES,
                                                                 [7, 7, 7]))
            self.write('voltage_command', voltage_message(stamp, result.command[k]))
            if recorded_internals:
                self.write('reference', named_values_message(stamp, REFERENCE_NAMES, reference))
                self.write('controller_state', named_values_message(
                    stamp, CONTROLLER_STATE_NAMES, internals[k]))
            if not new:
                if duplicate_garbage:
                    self.write('applied_voltage', voltage_message(stamp, -99.0))
                self.write('applied_voltage', voltage_message(stamp, result.voltage[k]))
            if k % 250 == 0:
                self.write('/diagnostics', diagnostics(k * period, **(counters or {})))
        self.write('/diagnostics', diagnostics(n * period, **(counters or {})))

    def close(self) -> None:
        self.writer.close()


def write_run_bag(path: Path, result, **options) -> Path:
    """A complete bag of one run (see :meth:`RunBag.run` for ``options``)."""
    namespace = options.pop('namespace', '')
    writer = {k: options.pop(k) for k in ('chunk_size', 'compression') if k in options}
    bag = RunBag(path, namespace, **writer)
    bag.run(result, **options)
    bag.close()
    return Path(path)


class _Messages:
    """Stands in for a :class:`BagWriter`: keeps what is written as ``(topic, message)``, in order."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, object]] = []

    def write_message(self, topic: str, message, log_time: int, publish_time: int | None = None) -> None:
        self.messages.append((topic, message))

    def close(self) -> None:
        pass


def run_messages(result, **options) -> list[tuple[str, object]]:
    """The ``(topic, message)`` pairs :meth:`RunBag.run` writes for ``result``, in order."""
    collected = _Messages()
    RunBag(None, writer=collected).run(result, **options)
    return collected.messages


def write_interleaved_bag(path: Path, first, second, lead: int = 800, burst: int = 40) -> Path:
    """Two plants on one graph without namespaces, as the recorder takes them in: ``first``'s
    messages alone for ``lead`` messages, then ``burst`` messages of ``second`` and of ``first``
    in turn until both runs are written (a recorder takes each writer's queue a burst at a time).
    Each run's messages are those of :meth:`RunBag.run`.
    """
    queues = [run_messages(first), run_messages(second)]
    bag = RunBag(path)
    order = [(0, 0, lead)]
    taken = [lead, 0]
    while taken[0] < len(queues[0]) or taken[1] < len(queues[1]):
        for which in (1, 0):
            order.append((which, taken[which], taken[which] + burst))
            taken[which] += burst
    for which, start, end in order:
        for topic, message in queues[which][start:end]:
            bag.write(topic, message)
    bag.close()
    return Path(path)


def joint_states(count: int, start: int = 0, period_ns: int = PERIOD_NS, skip=()):
    """JointStates numbered ``start..start+count-1``: ``position[0]`` = number, stamp = number * period."""
    out = []
    for k in range(start, start + count):
        if k in skip:
            continue
        msg = state_message(stamp_from_nanoseconds(k * period_ns), [float(k), 0.5 * k, 1.0, -1.0])
        out.append(msg)
    return out
