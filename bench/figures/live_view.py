"""Figure: a lockstep run with and without a connected live view client (issue 16), same run."""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

from websockets.sync.client import connect

from bench.harness import Row, load_average, median
from bench.procs import Processes, cpu_seconds, python_module
from bench.rosmon import Monitor

NAME = 'live_view'
TITLE = 'Lockstep run watched live (Foxglove client on live_view)'
GOAL = '>= 0.95x the same run unwatched'
METHOD = ('Three processes: `plant_node` (lockstep, 1 kHz, `diagnostics_period` 0.1 s), '
          '`ismc_node` and `live_view` (the executables as shipped; live_view at its default '
          '`--nice 19` and 20 ms batches), running all the time. A repeat '
          'is 8 windows of W wall seconds each (W = 2; 4 windows of 0.75 s under --quick) in ABBA '
          'order, unwatched and watched; the rate of a window is the plant\'s sim time over it '
          '(from its /diagnostics reports). For a watched window the bench connects a WebSocket '
          'client speaking the Foxglove protocol (subprotocol foxglove.sdk.v1, the `websockets` '
          'package, draining in a thread) that subscribes to every channel the shipped layout '
          'shows, read from the layout file (joint_states, whose effort is the applied voltage, '
          'measured_joint_states, reference, controller_state, voltage_command, /diagnostics, '
          'the scene and its transforms; live_view serves the per-sample ones from their live '
          'copies), lets it '
          'settle 1 s, measures, disconnects and lets the graph settle 1 s again (connecting and '
          'disconnecting make and remove live_view\'s subscriptions, which every participant '
          'discovers: that is not watching, and with 0.5 s it fell in the windows). Ours is the '
          'watched rate, the baseline the '
          'unwatched one; the ratio is the median over repeats of each repeat\'s watched / '
          'unwatched medians (the load other work puts on the machine moves both alike).')

_SETTLE = 1.0
_LAYOUT = Path(__file__).resolve().parents[2] / 'src' / 'flm_description' / 'foxglove' / 'flm_layout.json'


def _layout_topics() -> tuple[str, ...]:
    """The channels the shipped Foxglove layout shows live: its plots' topics, the diagnostics
    summary's and the 3D panel's (but the recorder's drawing of the rig, which only a bag has)."""
    from flm_tools.scene_markers import SCENE_TOPIC as BAG_SCENE_TOPIC

    panels = json.loads(_LAYOUT.read_text())['configById']
    topics = {path['value'].split('.')[0] for key, panel in panels.items() if key.startswith('Plot!')
              for path in panel['paths']}
    topics.add(panels['DiagnosticSummary!diag']['topicToRender'])
    topics |= set(panels['3D!rig']['topics']) - {'/' + BAG_SCENE_TOPIC}
    return tuple(sorted(topics))


class _Client:
    """A Foxglove-protocol client subscribed to the layout's channels, draining in a thread."""

    def __init__(self, port: int) -> None:
        self._connection = connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                                   open_timeout=30)
        self.ws = self._connection.__enter__()
        channels = {}
        while not channels:
            op = json.loads(self.ws.recv(timeout=30))
            if op['op'] == 'advertise':
                channels = {c['topic']: c['id'] for c in op['channels']}
        topics = _layout_topics()
        unserved = [t for t in topics if t not in channels]
        if unserved:
            raise RuntimeError(f'live_view does not serve the layout\'s {", ".join(unserved)}')
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': k, 'channelId': channels[t]} for k, t in enumerate(topics)]}))
        self.messages = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._stop.is_set():
            try:
                message = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # closed
                return
            if isinstance(message, bytes):
                self.messages += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._connection.__exit__(None, None, None)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _window(monitor: Monitor, window: float, log: dict | None = None, key: str = '') -> float:
    w0, _, r0 = monitor.latest()
    own0 = time.process_time()
    monitor.spin_for(window)
    w1, _, r1 = monitor.latest()
    if log is not None:  # the bench process's own CPU (the monitor, and the client when watched)
        log.setdefault(key, []).append((time.process_time() - own0) / (w1 - w0))
    return (float(r1['sim_time']) - float(r0['sim_time'])) / (w1 - w0) * 1000.0


def _watched_window(monitor: Monitor, live, port: int, window: float, log: dict) -> float:
    client = _Client(port)
    try:
        monitor.spin_for(_SETTLE)
        cpu0, count0, t0 = cpu_seconds(live.pid), client.messages, time.perf_counter()
        rate = _window(monitor, window, log, 'bench_cpu_watched')
        cpu1, count1, t1 = cpu_seconds(live.pid), client.messages, time.perf_counter()
    finally:
        client.close()
    log['live_cpu'].append((cpu1 - cpu0) / (t1 - t0) if None not in (cpu0, cpu1) else float('nan'))
    log['received'].append((count1 - count0) / (t1 - t0))
    return rate


def measure(ctx) -> list[Row]:
    window = 0.75 if ctx.quick else 2.0
    pairs = 2 if ctx.quick else 4
    env = ctx.ros_env()
    load0 = load_average()
    port = _free_port()
    watched, unwatched, ratios = [], [], []
    log = {'live_cpu': [], 'received': []}
    with Processes(env, ctx.scratch / 'live_view') as procs:
        live = procs.start('live_view', python_module('flm_tools.live_view', '--port', str(port)))
        procs.start('ismc_node', python_module('flm_controller.ismc_node'))
        procs.start('plant_node', python_module(
            'flm_plant.plant_node', '--ros-args', '-p', 'diagnostics_period:=0.1',
            '-p', 'command_timeout:=5.0'))
        monitor = Monitor(env)
        try:
            monitor.wait_loop_ready(60.0)
            monitor.spin_for(_SETTLE)
            for _ in range(ctx.repeats):
                # ABBA order: a drift of the machine's load over the repeat falls on both alike.
                ours, theirs = [], []
                for index in range(2 * pairs):
                    if index % 4 in (1, 2):
                        ours.append(_watched_window(monitor, live, port, window, log))
                        monitor.spin_for(_SETTLE)
                    else:
                        theirs.append(_window(monitor, window, log, 'bench_cpu_unwatched'))
                watched += ours
                unwatched += theirs
                ratios.append(median(ours) / median(theirs))
                print(f'   unwatched {median(theirs):.0f} samples/s, watched {median(ours):.0f} '
                      f'samples/s ({ratios[-1]:.3f}x); live_view {100 * median(log["live_cpu"]):.0f} % '
                      f'of a core, client {median(log["received"]):.0f} messages/s; bench process '
                      f'{100 * median(log["bench_cpu_unwatched"]):.0f} % / '
                      f'{100 * median(log["bench_cpu_watched"]):.0f} % of a core', flush=True)
        finally:
            monitor.close()
    load1 = load_average()
    ratio = median(ratios)
    rate, baseline = median(watched), median(unwatched)
    live_cpu, received = log['live_cpu'], log['received']
    bound = (f'Watched {rate:.0f} samples/s against {baseline:.0f} unwatched (median per-repeat '
             f'ratio {ratio:.3f}, per repeat {min(ratios):.2f}-{max(ratios):.2f}). live_view used '
             f'{100 * median(live_cpu):.0f} % of a core while the client received '
             f'{median(received):.0f} messages/s. It reads the nodes\' live copies '
             '(flm/live/*: the samples opening each 1/live_rate of sim time, live_rate 20 as '
             'shipped, best effort), never the 1 kHz topics, so the loop\'s writers gain no reader '
             '(reading the 1 kHz topics themselves, best effort and batched, it was 0.64x on '
             '2026-12-16; waking per message 0.69-0.82x at 40-70 % of a core; with live_rate 50 '
             '0.90x, and 0.91x with --batch 0.05 --scene-rate 15 besides, which halves its CPU: '
             'the cost is the deliveries, not the viewer\'s CPU); it takes what has queued every '
             '20 ms, forwards the CDR bytes undecoded, decodes one joint state per scene update (at '
             'most 30 a second), and runs at the lowest CPU priority. What remains on the loop is '
             'the live copies\' deliveries (3 per node per 50 ms of sim time, each waking the '
             'viewer) and the viewer\'s share '
             'of a 2-core machine; the per-repeat spread is the load other work puts on the '
             f'machine. Load average {load0:.1f} at the start, {load1:.1f} at the end.')
    details = {'watched_samples_per_s': watched, 'unwatched_samples_per_s': unwatched,
               'live_view_cpu_share': live_cpu, 'client_messages_per_s': received,
               'bench_cpu_share_unwatched': log['bench_cpu_unwatched'],
               'bench_cpu_share_watched': log['bench_cpu_watched'], 'per_repeat_ratio': ratios,
               'pairs_per_repeat': pairs,
               'window_wall_s': window, 'load_average': [load0, load1],
               'domain_id': env['ROS_DOMAIN_ID']}
    return [Row(TITLE, rate, baseline, 'samples/s', ratio, GOAL, ratio >= 0.95, bound, details)]
