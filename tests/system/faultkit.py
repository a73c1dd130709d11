"""Shared helpers of the fault suite: a probe node that records the rig's topics, and process starters.

The fault tests run the real executables (``plant_node``, ``ismc_node``, ...) as processes through the
``processes`` fixture and watch them from a :class:`Probe` node in the test's private context
(``ros_context``), both on the test's leased ROS_DOMAIN_ID. The probe keeps, per topic, the last
message of each header stamp (lockstep re-sends duplicates: keep last) and the arrival order, and the
newest ``/diagnostics`` status of each node with its values parsed back to numbers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping

import numpy as np
import rosutil
from diagnostic_msgs.msg import DiagnosticArray
from probing import DATA_QOS, status_entry, status_values
from rclpy.event_handler import SubscriptionEventCallbacks
from sensor_msgs.msg import JointState

from flm_core.laws import make_controller
from flm_core.plant import FlexibleLinkPlant, PlantSettings
from flm_ros_common.interface import CONTROLLER_STATE_NAMES, TOPICS, nanoseconds_from_stamp
from flm_tools.alignment import applied_from_efforts

PERIOD_NS = 1_000_000  # the plant's default rate, 1 kHz

#: /diagnostics status names: the node's full name and the report's kind.
PLANT_STATUS = '/plant_node: plant'
ISMC_STATUS = '/ismc_node: controller'
CSMC_STATUS = '/csmc_node: controller'


class StampLog:
    """Messages of one JointState topic: the last one per header stamp, and every arrival in order."""

    def __init__(self) -> None:
        self.by_stamp: dict[int, JointState] = {}
        self.arrivals: list[tuple[int, JointState]] = []
        self.first_arrival: dict[int, float] = {}  # stamp -> time.monotonic() it first came

    def on_message(self, msg: JointState) -> None:
        stamp = nanoseconds_from_stamp(msg.header.stamp)
        self.by_stamp[stamp] = msg
        self.arrivals.append((stamp, msg))
        self.first_arrival.setdefault(stamp, time.monotonic())

    def clear(self) -> None:
        """Forget everything received so far."""
        self.by_stamp.clear()
        self.arrivals.clear()
        self.first_arrival.clear()

    def since(self, index: int) -> StampLog:
        """A log of the messages that arrived after the first *index* ones (last per stamp)."""
        log = StampLog()
        for stamp, msg in self.arrivals[index:]:
            log.by_stamp[stamp] = msg
            log.arrivals.append((stamp, msg))
        return log

    @property
    def newest(self) -> int:
        """Largest stamp seen (ns), -1 before any message."""
        return max(self.by_stamp, default=-1)

    def stamps(self, lo: int | None = None, hi: int | None = None) -> np.ndarray:
        """Sorted stamps in ``[lo, hi)`` (ns)."""
        return np.array(sorted(k for k in self.by_stamp
                               if (lo is None or k >= lo) and (hi is None or k < hi)), dtype=np.int64)

    def series(self, field: str, index: int = 0, lo: int | None = None,
               hi: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(stamps, values)`` of ``msg.<field>[index]`` for the stamps in ``[lo, hi)``."""
        stamps = self.stamps(lo, hi)
        return stamps, np.array([getattr(self.by_stamp[k], field)[index] for k in stamps], dtype=float)

    def states(self, lo: int | None = None, hi: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(stamps, [theta, alpha, theta_dot, alpha_dot] rows)`` of a joint-state log."""
        stamps = self.stamps(lo, hi)
        rows = [list(self.by_stamp[k].position[:2]) + list(self.by_stamp[k].velocity[:2]) for k in stamps]
        return stamps, np.array(rows, dtype=float).reshape(-1, 4)

    def applied(self, lo: int | None = None, hi: int | None = None,
                period_ns: int = PERIOD_NS) -> tuple[np.ndarray, np.ndarray]:
        """``(stamps, volts)`` of the voltage the amplifier held over each step ``[t_k, t_k+1)``
        whose start ``t_k`` is in ``[lo, hi)``, read from a state log's ``effort[0]``.

        State ``k+1`` carries the voltage of the step that ended at it; a step is known when both of
        its states arrived one period apart (the analysis' rule, ``flm_tools.alignment``).
        """
        stamps = self.stamps()
        efforts = np.array([self.by_stamp[k].effort[0] for k in stamps], dtype=float)
        steps, volts = applied_from_efforts(stamps, efforts, period_ns)
        keep = (steps >= (lo if lo is not None else steps.min(initial=0))) & \
            (steps < (hi if hi is not None else np.iinfo(np.int64).max))
        return steps[keep], volts[keep, 0]

    def named(self, name: str, lo: int | None = None, hi: int | None = None):
        """``(stamps, values)`` of one named value (``flm/controller_state``, ``flm/reference``)."""
        return self.series('position', CONTROLLER_STATE_NAMES.index(name), lo, hi)


class Probe:
    """A test node recording the rig's topics and ``/diagnostics``.

    Parameters
    ----------
    ros : rosutil.RosTestContext
        The test's private context (``ros_context`` fixture).
    topics : iterable of str
        Keys of :data:`flm_ros_common.interface.TOPICS` to record.
    """

    def __init__(self, ros: rosutil.RosTestContext,
                 topics=('joint_states', 'voltage_command'),
                 name: str = 'fault_probe') -> None:
        self.ros = ros
        self.node = ros.node(name)
        self.logs: dict[str, StampLog] = {}
        self.subscriptions = {}
        # Publishers each subscription has matched since it was made (the matched event's
        # total_count): unlike the current count it rises when a restarted node's writer is
        # matched while its killed predecessor still counts (until its lease runs out).
        self.matches: dict[str, int] = {}
        for key in topics:
            log = StampLog()
            self.matches[key] = 0
            self.subscriptions[key] = self.node.create_subscription(
                JointState, TOPICS[key], log.on_message, DATA_QOS,
                event_callbacks=SubscriptionEventCallbacks(
                    matched=lambda status, key=key: self.matches.__setitem__(key, status.total_count)))
            self.logs[key] = log
        self.status: dict[str, dict] = {}
        self.readiness = rosutil.RigReadiness(ros, self.node, self.status, self.subscriptions)
        self.status_history: list[tuple[float, str, int, str, dict]] = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 100)

    def __getitem__(self, key: str) -> StampLog:
        return self.logs[key]

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            values = status_values(status)
            entry = status_entry(status, values)
            self.status[status.name] = entry
            self.status_history.append((time.monotonic(), status.name, entry['level'],
                                        status.message, values))

    def wait(self, predicate, timeout: float, message='') -> object:
        """Spin until ``predicate()`` is truthy (wall-clock *timeout*, seconds)."""
        return self.ros.spin_until(predicate, timeout, message)

    def wait_matched_all(self, names, timeout: float, since: int = 0) -> None:
        """Spin until each status of ``names``, in a report at or after index ``since`` of
        :attr:`status_history`, says its per-sample publishers have matched every subscriber
        the graph shows and its per-sample subscriptions every publisher
        (:func:`rosutil.matched_all`): a subscriber on the graph may still miss what is published
        next.

        For a node that (re)joins a running rig (a restarted plant, a new controller, a second
        rig); a rig is started with :meth:`start_rig`. ``since`` leaves out the reports of a
        killed predecessor of the same name (they said it had matched everything).
        """
        def ready(name):
            return any(entry[1] == name and rosutil.matched_all(self.node, entry[4])
                       for entry in reversed(self.status_history[since:]))

        self.wait(lambda: all(ready(name) for name in names), timeout,
                  lambda: 'endpoints short of their matches: '
                          f'{ {name: self.status.get(name) for name in names} }')

    def wait_sim_time(self, seconds: float, timeout: float, key: str = 'joint_states') -> None:
        """Spin until a sample stamped at or after *seconds* (sim time) has arrived on *key*."""
        target = round(seconds * 1e9)
        self.wait(lambda: self.logs[key].newest >= target, timeout,
                  lambda: f'{key} reached only {self.logs[key].newest * 1e-9:.3f} s of sim time '
                          f'({self.subscriptions[key].get_publisher_count()} publishers matched, '
                          f'{len(self.node.get_publishers_info_by_topic("/" + TOPICS[key]))} on the graph)')

    def wait_status(self, name: str, predicate, timeout: float) -> dict:
        """Spin until the newest status *name* on /diagnostics satisfies ``predicate(values)``."""
        self.wait(lambda: name in self.status and predicate(self.status[name]), timeout,
                  lambda: f'diagnostics {name!r}: {self.status.get(name)}')
        return self.status[name]

    def fresh_status(self, name: str, timeout: float) -> dict:
        """The first status *name* published after this call (so counters are up to date)."""
        count = len(self.status_history)
        self.wait(lambda: any(h[1] == name for h in self.status_history[count:]), timeout,
                  lambda: f'no new diagnostics {name!r} within {timeout} s')
        return self.status[name]

    def wait_commands_taken(self, timeout: float, name: str = ISMC_STATUS) -> None:
        """Spin until the probe has taken every command the controller *name* had published when
        it sent a report after this call.

        The plant's last applied voltage reaching the probe says nothing about the commands: they
        come from another writer, and a probe starved of CPU takes each topic's queue at its own
        pace (a command the plant applied mid-run was not yet in the probe's log when the applied
        voltages were all in). Call it once the plant has stopped: every command it applied was
        published before a report sent now.
        """
        start = len(self.status_history)

        def taken():
            reports = [h[4] for h in self.status_history[start:] if h[1] == name]
            return bool(reports) and len(self.logs['voltage_command'].arrivals) >= reports[-1]['samples']

        self.wait(taken, timeout, lambda: f"the probe took {len(self.logs['voltage_command'].arrivals)} "
                                          f"commands; {name!r} reports {self.status.get(name)}")

    def wait_subscribers(self, topic: str, count: int, timeout: float) -> None:
        """Spin until *topic* (relative names resolve in the root namespace) has *count* subscribers."""
        name = '/' + topic.lstrip('/')
        self.wait(lambda: self.node.count_subscribers(name) >= count, timeout,
                  lambda: f'{name} has {self.node.count_subscribers(name)} subscribers, expected {count}')

    def wait_publishers(self, topic: str, count: int, timeout: float) -> None:
        """Spin until *topic* has *count* publishers."""
        name = '/' + topic.lstrip('/')
        self.wait(lambda: self.node.count_publishers(name) >= count, timeout,
                  lambda: f'{name} has {self.node.count_publishers(name)} publishers, expected {count}')

    def wait_rig_gone(self, timeout: float) -> None:
        """Spin until the graph shows no publisher on the probe's topics and ``/diagnostics``: the
        rig's nodes have left this participant's view (at once when they stop cleanly, when their
        lease runs out when killed).

        Before a second rig is started for a fresh :class:`Probe` in the same context: a
        subscription made while a stopped writer is still known matches it, and a stopped node's
        last reports (same status name as its successor's) say it matched everything, so
        :meth:`start_rig` could pass before the new probe hears the new plant (ci-v: the
        probe of a second run missed its sample 0).
        """
        names = ['/diagnostics'] + ['/' + TOPICS[key] for key in self.logs]

        def left():
            counts = {name: self.node.count_publishers(name) for name in names}
            return {name: count for name, count in counts.items() if count}

        self.wait(lambda: not left(), timeout, lambda: f'publishers still on the graph: {left()}')

    def wait_matched_since(self, before: dict[str, int], keys, timeout: float) -> None:
        """Spin until each subscription of ``keys`` has matched a publisher since ``before`` (a copy
        of :attr:`matches`): a restarted node's writer, heard on the probe's side while the
        current count still holds its killed predecessor.
        """
        self.wait(lambda: all(self.matches[key] > before[key] for key in keys), timeout,
                  lambda: f'the probe matched {self.matches}, before the restart {before}')

    def publisher_gids(self, topic: str) -> set[tuple]:
        """Identities of the publishers the probe's participant knows on *topic* (dead ones included)."""
        return {tuple(info.endpoint_gid) for info in
                self.node.get_publishers_info_by_topic('/' + topic.lstrip('/'))}

    def start_problems(self, rig) -> list[str]:
        """:meth:`rosutil.RigReadiness.problems` from this probe's view of the graph now."""
        return self.readiness.problems(rig)

    def start_rig(self, rig, processes, timeout: float = 120.0, resume: bool = True) -> None:
        """:meth:`rosutil.RigReadiness.start`: resume a paused rig once the launcher's readiness
        rule holds and this probe's subscriptions are matched like any subscriber; fails at once,
        with its output, if one of ``processes`` (the rig's) exits (then and in every later wait).
        """
        self.readiness.start(rig, processes, timeout, resume)

    def set_paused(self, paused: bool, timeout: float = 30.0) -> None:
        """Pause or resume the plant through ``flm/pause``."""
        self.readiness.set_paused(paused, timeout)

    def call(self, client, request, timeout: float = 10.0):
        """Call a service from the probe node and return the response."""
        assert client.wait_for_service(timeout_sec=timeout), f'service {client.srv_name} not available'
        future = client.call_async(request)
        self.wait(future.done, timeout, f'{client.srv_name} did not answer')
        return future.result()


def ros_args(**params) -> list[str]:
    """``--ros-args -p name:=value ...``; ``name__x`` spells ``name.x`` (dotted parameter names)."""
    return rosutil.ros_param_args(params={k.replace('__', '.'): v for k, v in params.items()})


def start_plant(processes, extra_env: Mapping[str, str] | None = None, **params):
    """Start ``plant_node`` with parameters (``amplifier__voltage_limit=`` for dotted names)."""
    return processes.start('plant_node', *ros_args(**params), extra_env=extra_env)


def start_controller(processes, kind: str = 'ismc', extra_env: Mapping[str, str] | None = None, **params):
    """Start ``ismc_node`` or ``csmc_node`` with parameters."""
    return processes.start(f'{kind}_node', *ros_args(**params), extra_env=extra_env)


def core_plant(period_ns: int = PERIOD_NS, **settings) -> FlexibleLinkPlant:
    """The plant core the node wraps (1 kHz by default), for replaying what the node should have done."""
    return FlexibleLinkPlant(PlantSettings.from_mapping(settings), period_ns * 1e-9)


def replay_states(applied: np.ndarray, period_ns: int = PERIOD_NS, **settings) -> np.ndarray:
    """States ``x_0 .. x_N`` of the core plant driven by the voltages *applied* (one per sample)."""
    plant = core_plant(period_ns, **settings)
    states = [plant.state.copy()]
    for volts in applied:
        plant.step(float(volts))
        states.append(plant.state.copy())
    return np.array(states)


def replay_law(kind: str, stamps: np.ndarray, states: np.ndarray, **values) -> np.ndarray:
    """Voltages a fresh controller computes when it sees *states* at *stamps* (ns), in order."""
    law = make_controller(kind, values)
    return np.array([law.update(t * 1e-9, x).voltage for t, x in zip(stamps, states)])


def offline_loop(kind: str, samples: int, plant: Mapping | None = None,
                 law: Mapping | None = None, period_ns: int = PERIOD_NS) -> dict[str, np.ndarray]:
    """The lockstep loop on the cores alone: what plant and controller nodes must reproduce exactly.

    Returns ``stamps`` (ns), ``states`` (x_0 .. x_N-1), ``final_state`` (x_N), ``command``,
    ``applied``, ``error`` and ``error_integral`` per sample.
    """
    rig = core_plant(period_ns, **dict(plant or {}))
    controller = make_controller(kind, dict(law or {}))
    rows = {name: [] for name in ('states', 'command', 'applied', 'error', 'error_integral')}
    for _ in range(samples):
        out = controller.update(rig.t, rig.state)
        rows['states'].append(rig.state.copy())
        rows['command'].append(out.voltage)
        rows['error'].append(out.error)
        rows['error_integral'].append(out.error_integral)
        rows['applied'].append(rig.step(out.voltage))
    result = {name: np.array(values) for name, values in rows.items()}
    result['stamps'] = np.arange(samples, dtype=np.int64) * period_ns
    result['final_state'] = rig.state.copy()
    return result


def assert_grid(stamps: np.ndarray, first: int = 0, period_ns: int = PERIOD_NS) -> None:
    """The stamps are the unbroken sample grid ``first, first + period, ...``."""
    expected = first + np.arange(len(stamps), dtype=np.int64) * period_ns
    np.testing.assert_array_equal(stamps, expected, err_msg='samples missing from the sample grid')


def classify_realtime(stamps, applied, command_at: Mapping[int, float], period_ns: int) -> dict[str, int]:
    """Which command each realtime sample applied: its own (on time), the previous sample's (late),
    or an older one / none / the watchdog's 0 V (other).

    The plant counts ``late_commands`` for the second kind and ``missing_commands`` or
    ``watchdog_samples`` for the third; the counts must match these exactly.
    """
    counts = {'on_time': 0, 'late': 0, 'other': 0}
    older = sorted(command_at)
    for stamp, volts in zip(np.asarray(stamps).tolist(), np.asarray(applied).tolist()):
        if command_at.get(stamp) == volts:
            counts['on_time'] += 1
        elif command_at.get(stamp - period_ns) == volts:
            counts['late'] += 1
        else:
            held = {command_at[k] for k in older if k < stamp - period_ns}
            assert volts == 0.0 or volts in held, f'sample {stamp}: {volts} V was never commanded'
            counts['other'] += 1
    return counts


def busy_loop_code(seconds: float) -> str:
    """Python source of a process that burns one core for *seconds* of wall time, then exits."""
    return ('import time\n'
            f'end = time.monotonic() + {float(seconds)!r}\n'
            'x = 0\n'
            'while time.monotonic() < end:\n'
            '    for _ in range(10000):\n'
            '        x += 1\n')


def finite(values) -> bool:
    """Every entry is a finite float."""
    return all(math.isfinite(float(v)) for v in np.ravel(values))
