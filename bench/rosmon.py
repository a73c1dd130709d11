"""The benchmark's own ROS node: watches the plant's /diagnostics, pauses it, probes latencies.

:class:`Monitor` runs on a private ``rclpy`` context in the bench process. It keeps every plant
``/diagnostics`` report with the wall time it arrived (so a figure reads sim time against wall
time and the counters at any moment), calls the plant's ``flm/pause`` service, and on request
probes a request/answer topic pair: for each header stamp, the source timestamp of the request
(when its publisher sent it) and the reception timestamp of the answer (when the middleware
delivered it here), both on the system clock, from the message info rclpy hands a two-argument
callback. The probe takes raw (serialized) messages and reads only the stamp, so its own cost per
message is small, and its latency figures do not depend on when this process's executor ran. The
probe's subscriptions sit on a node outside the executor and are drained in bulk every 20 ms
(as the recorder drains its queues), so at 2 kHz of probed messages this process wakes 50 times a
second, not 2000, and takes little CPU from the loop it measures.
"""

from __future__ import annotations

import os
import time

from flm_bringup import system
from flm_bringup.monitor import PlantPause, rig_start_problems
from flm_ros_common.executor import take_queued

__all__ = ['Monitor', 'Probe', 'counter_delta']

PLANT_STATUS_SUFFIX = ': plant'


class Probe:
    """Per-stamp send and receive times of a request topic and its answer topic (ns)."""

    def __init__(self) -> None:
        self.sent: dict[int, int] = {}
        self.answered: dict[int, int] = {}
        self.answer_sent: dict[int, int] = {}

    def clear(self) -> None:
        self.sent.clear()
        self.answered.clear()
        self.answer_sent.clear()

    def latencies(self, sent_ns: tuple[int, int] | None = None,
                  stamps_ns: tuple[int, int] | None = None):
        """``(request->answer received, request->answer sent, unanswered)`` in seconds.

        Over the requests sent within ``sent_ns`` (system clock) or stamped within ``stamps_ns``
        (both inclusive ranges, ns); the arrays are in stamp order.
        """
        import numpy as np

        received, sent_out, unanswered = [], [], 0
        for stamp, sent in sorted(self.sent.items()):
            if sent_ns is not None and not sent_ns[0] <= sent <= sent_ns[1]:
                continue
            if stamps_ns is not None and not stamps_ns[0] <= stamp <= stamps_ns[1]:
                continue
            answer = self.answered.get(stamp)
            if answer is None:
                unanswered += 1
                continue
            received.append(answer - sent)
            sent_out.append(self.answer_sent[stamp] - sent)
        return np.array(received) * 1e-9, np.array(sent_out) * 1e-9, unanswered


class Monitor:
    """A node on a private context: plant diagnostics, pause, optional latency probe.

    Parameters
    ----------
    env : dict
        The ROS environment of the figure (applied to this process).
    probe : tuple of str, optional
        ``(request_topic, answer_topic)`` of ``sensor_msgs/JointState`` to probe.
    name : str
        Node name (the probe's node is ``<name>_probe``).
    probe_best_effort : bool
        Probe best effort (a reliable probe does not match best-effort publishers).
    """

    def __init__(self, env: dict, probe: tuple[str, str] | None = None,
                 name: str = 'bench_monitor', probe_best_effort: bool = False) -> None:
        os.environ.update(env)
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor.add_node(self.node)
        #: (perf_counter, time_ns, values) of each plant report, as it arrived.
        self.reports: list[tuple[float, int, dict]] = []
        #: The newest values per status name, every node's (the rig start reads them).
        self.latest_reports: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50)
        self._pause = PlantPause(self.node)
        self.probe = None
        self._probe_node = None
        self._probe_subs = []
        if probe is not None:
            from sensor_msgs.msg import JointState

            from flm_tools.bag import stamp_from_cdr

            self.probe = Probe()
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                             reliability=(ReliabilityPolicy.BEST_EFFORT if probe_best_effort
                                          else ReliabilityPolicy.RELIABLE))
            sent, answered, answer_sent = self.probe.sent, self.probe.answered, self.probe.answer_sent

            def on_request(data, info):
                sent[stamp_from_cdr(data)] = info['source_timestamp']

            def on_answer(data, info):
                stamp = stamp_from_cdr(data)
                answered[stamp] = info['received_timestamp']
                answer_sent[stamp] = info['source_timestamp']

            # Not added to the executor: drained by drain_probe().
            self._probe_node = rclpy.create_node(f'{name}_probe', context=self.context)
            for topic, handler in ((probe[0], on_request), (probe[1], on_answer)):
                sub = self._probe_node.create_subscription(JointState, topic, lambda *_: None, qos,
                                                           raw=True)
                self._probe_subs.append((sub, handler))

    def drain_probe(self) -> int:
        """Take every queued probe message; return how many."""
        total = 0
        for sub, handler in self._probe_subs:
            for data, info in take_queued(sub):
                handler(data, info)
                total += 1
        return total

    def probe_matched(self, publishers: int = 1) -> bool:
        """Each probe subscription sees ``publishers`` publishers."""
        return all(sub.get_publisher_count() >= publishers for sub, _ in self._probe_subs)

    def _on_diagnostics(self, msg) -> None:
        now, now_ns = time.perf_counter(), time.time_ns()
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.latest_reports[status.name] = values
            if status.name.endswith(PLANT_STATUS_SUFFIX):
                self.reports.append((now, now_ns, values))

    # -- spinning

    def spin_for(self, seconds: float) -> None:
        end = time.perf_counter() + seconds
        step = 0.02 if self._probe_subs else 0.05
        while (left := end - time.perf_counter()) > 0:
            self.executor.spin_once(timeout_sec=min(left, step))
            if self._probe_subs:
                self.drain_probe()

    def spin_until(self, predicate, timeout: float, what: str):
        deadline = time.perf_counter() + timeout
        while True:
            value = predicate()
            if value:
                return value
            if time.perf_counter() > deadline:
                raise TimeoutError(f'{what} within {timeout:g} s')
            self.executor.spin_once(timeout_sec=0.02 if self._probe_subs else 0.05)
            if self._probe_subs:
                self.drain_probe()

    # -- the plant

    def start_problems(self, rig: tuple | None = None) -> list[str]:
        """What the launcher would still wait for before it resumed ``rig`` (default: the plant
        and ``ismc_node``, no recorder): :func:`flm_bringup.monitor.rig_start_problems` on this
        node's graph, its pause client and the nodes' reports (a recorder a figure starts counts
        among the subscribers the plant must have matched, not with its own status)."""
        rig = system.rig('ismc', record=False) if rig is None else rig
        return rig_start_problems(rig, self.node, None, self.latest_reports, self._pause)

    def wait_loop_ready(self, timeout: float = 60.0, rig: tuple | None = None) -> None:
        """Wait until the loop is ready as ``flm run`` decides it (:meth:`start_problems` is
        empty) and a plant report has arrived (the figures read its sim time)."""
        try:
            self.spin_until(lambda: self.reports and not self.start_problems(rig), timeout,
                            'the plant and its controller did not come up')
        except TimeoutError as error:
            missing = ', '.join(self.start_problems(rig)) or 'a plant report'
            raise TimeoutError(f'{error}: still waiting for {missing}') from None

    def set_paused(self, paused: bool, timeout: float = 10.0) -> None:
        future = self._pause.request(paused)
        self.spin_until(future.done, timeout, 'flm/pause did not answer')
        self._pause.check(future, paused)

    def sim_time(self) -> float | None:
        return float(self.reports[-1][2]['sim_time']) if self.reports else None

    def latest(self) -> tuple[float, int, dict]:
        """The last plant report: ``(perf_counter, time_ns, values)`` at its arrival."""
        return self.reports[-1]

    def wait_sim_time(self, target: float, timeout: float) -> tuple[float, int, dict]:
        """Spin until a report shows ``sim_time >= target``; return that report."""
        self.spin_until(lambda: (self.sim_time() or 0.0) >= target, timeout,
                        f'the plant did not reach sim time {target:g} s')
        return self.reports[-1]

    def close(self) -> None:
        if self._probe_node is not None:
            self._probe_node.destroy_node()
        self.executor.remove_node(self.node)
        self.node.destroy_node()
        self.executor.shutdown()
        self._rclpy.try_shutdown(context=self.context)


def counter_delta(before: dict, after: dict, key: str) -> int:
    """Growth of an integer counter between two plant reports."""
    return int(after.get(key, 0)) - int(before.get(key, 0))
