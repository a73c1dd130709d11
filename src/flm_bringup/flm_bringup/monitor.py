"""The rig seen from outside: graph queries, the sim clock, the recorder's status, the nodes' reports
and the plant's pause service, on a private rclpy context.

``flm run`` and ``flm table --ros`` (:mod:`flm_bringup.runner`) watch their run through a
:class:`GraphMonitor`, and ``rig_starter`` (:mod:`flm_bringup.rig_starter`, what the launch file
starts) resumes a paused rig through one; both resume the plant only once
:meth:`GraphMonitor.start_problems` (:func:`flm_bringup.system.start_problems`) is empty.

rclpy is imported when a monitor is made, so the offline commands that import the runner stay
light.
"""

from __future__ import annotations

import contextlib
import time

from flm_bringup import system as _system
from flm_bringup.errors import RunError
from flm_tools.recorder_status import RecorderStatus

__all__ = ['GraphMonitor', 'PlantPause', 'rig_start_problems']

#: Callbacks one :meth:`GraphMonitor.spin` runs at most (what a poll finds ready is a few).
_SPIN_CALLBACKS = 20


class PlantPause:
    """A node's client of the plant's ``flm/pause`` service (``std_srvs/SetBool``): the one
    definition of the call that pauses and resumes a rig, for the launcher's monitor, the test
    rigs (``tests/rosutil.py``) and the bench's monitor (``bench/rosmon.py``).

    Each caller spins its own executor while the call is out (:meth:`request`, then
    :meth:`check` of the finished future).

    Parameters
    ----------
    node : rclpy.node.Node
        A node on the rig's domain.
    """

    def __init__(self, node) -> None:
        from std_srvs.srv import SetBool

        self._request = SetBool.Request
        self.client = node.create_client(SetBool, _system.PAUSE_SERVICE)

    def ready(self) -> bool:
        """Whether this client sees the service (a call made now reaches the plant)."""
        return self.client.service_is_ready()

    def request(self, paused: bool):
        """Send the call (``paused``: pause, else resume); returns its future."""
        return self.client.call_async(self._request(data=bool(paused)))

    @staticmethod
    def check(future, paused: bool) -> None:
        """The plant's answer to :meth:`request`.

        Raises
        ------
        RunError
            The plant refused (its message says why).
        """
        response = future.result()
        if not response.success:
            raise RunError(f'plant_node refused to {"pause" if paused else "resume"}: '
                           f'{response.message}')


def rig_start_problems(rig: tuple[_system.RigNode, ...], node, status: RecorderStatus | None,
                       reports: dict[str, dict[str, str]], pause: PlantPause) -> list[str]:
    """:func:`flm_bringup.system.start_problems` as the launcher asks it, from any node on the
    rig's domain: the pause service counts once the caller's own client sees it (the call that
    resumes the plant goes through that client), the other services once the graph shows them.

    Parameters
    ----------
    rig : tuple of RigNode
        The rig (:func:`flm_bringup.system.rig`).
    node : rclpy.node.Node
        A node on the rig's domain (graph queries).
    status : RecorderStatus or None
        The recorder's newest status.
    reports : dict
        The newest /diagnostics values per status name.
    pause : PlantPause
        The caller's client of ``flm/pause``.
    """
    def service_ready(service: str) -> bool:
        if service == _system.PAUSE_SERVICE:
            return pause.ready()
        return any(name == service for name, _ in node.get_service_names_and_types())

    return _system.start_problems(tuple(rig), node, status, reports, service_ready)


class GraphMonitor:
    """Graph queries, the sim clock, the recorder's status and the plant's pause service.

    On a private context. ``status`` is the recorder's latest :class:`RecorderStatus` (``None``
    before the first), ``status_history`` its ``(monotonic time, messages)`` as received.
    """

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        from flm_ros_common.interface import TOPIC_SPECS, QosSpec
        from flm_ros_common.qos import qos_profile

        self.context = Context()
        # No rclpy signal handlers: Ctrl-C must raise KeyboardInterrupt here so the nodes are stopped.
        rclpy.init(context=self.context, domain_id=int(domain_id),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = None
        self.executor = None
        try:
            self.node = Node('flm_run_monitor', context=self.context, start_parameter_services=False,
                             enable_rosout=False)
            self.executor = SingleThreadedExecutor(context=self.context)
            self.executor.add_node(self.node)
            from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
            from rosgraph_msgs.msg import Clock

            self.sim_ns: int | None = None
            self.status: RecorderStatus | None = None
            self.status_history: list[tuple[float, int]] = []
            # Depth 1, best effort: only the newest clock is kept, however fast the plant runs.
            latest = qos_profile(QosSpec(1, reliable=False))
            self.node.create_subscription(Clock, TOPIC_SPECS['clock'].name, self._on_clock, latest)
            # The recorder's status is latched: the newest one arrives however late we join.
            latched = qos_profile('latched')
            self.node.create_subscription(DiagnosticStatus, _system.STATUS_TOPIC, self._on_status,
                                          latched)
            # The nodes' reports: among them, whom each per-sample publisher sends to.
            self.reports: dict[str, dict[str, str]] = {}
            self.node.create_subscription(DiagnosticArray, TOPIC_SPECS['diagnostics'].name,
                                          self._on_diagnostics, 100)
            self.pause = PlantPause(self.node)
        except BaseException:
            self.close()
            raise

    def _on_clock(self, msg) -> None:
        self.sim_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec

    def _on_status(self, msg) -> None:
        self.status = RecorderStatus.from_values((kv.key, kv.value) for kv in msg.values)
        self.status_history.append((time.monotonic(), self.status.messages))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            self.reports[status.name] = {kv.key: kv.value for kv in status.values}

    def start_problems(self, rig: tuple[_system.RigNode, ...]) -> list[str]:
        """:func:`flm_bringup.system.start_problems` from the graph, the recorder's status and the
        nodes' reports now (the pause service: once this monitor's own client sees it).
        """
        return rig_start_problems(rig, self.node, self.status, self.reports, self.pause)

    def spin(self, budget: float = 0.02) -> None:
        """Handle what is ready now: up to :data:`_SPIN_CALLBACKS` callbacks, for at most
        ``budget`` seconds.

        ``spin_once`` runs one callback. With a budget of 0 a poll used to run just one, and the
        diagnostics of three nodes left the /clock callback one turn in four: ``flm run`` saw
        its plant's last sample 0.4-0.8 s late (2026-12-24).
        """
        deadline = time.monotonic() + budget
        for _ in range(_SPIN_CALLBACKS):
            self.executor.spin_once(timeout_sec=0.0)
            if time.monotonic() >= deadline:
                break

    def subscribed(self, node: str, topic: str) -> bool:
        """Whether ``node`` has a subscription on ``topic`` (absolute name)."""
        return any(info.node_name == node for info in self.node.get_subscriptions_info_by_topic(topic))

    def resume(self, timeout: float) -> None:
        """Call ``flm/pause`` with ``false``.

        Raises
        ------
        RunError
            If the plant does not answer within ``timeout`` seconds, or refuses.
        """
        future = self.pause.request(False)
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise RunError(f'plant_node did not answer {_system.PAUSE_SERVICE} within {timeout:g} s')
            self.executor.spin_once(timeout_sec=0.05)
        self.pause.check(future, paused=False)

    def close(self) -> None:
        """Destroy the node and shut the context down (idempotent)."""
        if self.executor is not None:
            with contextlib.suppress(Exception):
                self.executor.shutdown(timeout_sec=1.0)
            self.executor = None
        if self.node is not None:
            with contextlib.suppress(Exception):
                self.node.destroy_node()
            self.node = None
        self.context.try_shutdown()
