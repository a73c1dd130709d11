"""A probe for the two-host tests, run as its own process inside the plant's network namespace.

The test process lives in the machine's namespace and cannot join the namespaces' DDS traffic, so
this script does the watching: it records ``flm/joint_states`` (the applied voltage is in their
``effort[0]``), ``flm/voltage_command`` and the plant's ``/diagnostics``, prints one line per event
the test waits for, and on SIGINT (or ``--duration`` s of wall time) writes everything to ``--out``
(.npz: ``applied_voltage`` per step start, read from the states a ``--period-ns`` apart) and exits.

stdout lines: ``sample <stamp_ns>`` every ``--every`` joint-state samples, ``newest <state_ns>
<command_ns>`` (the newest stamps heard) five times a second, ``diag <json>`` per
plant diagnostics message, and with ``--unpause`` ``resumed`` once it has resumed the plant (started
paused) once the launcher's readiness rule holds (:class:`rosutil.RigReadiness`: plant,
controller and this observer's readers matched each way), so no sample is missed; until then
``waiting <what is missing>`` five times a second. ``tests/`` must be on PYTHONPATH (for rosutil).

Usage: ``ip netns exec NS python netns_observer.py --out FILE [--every N] [--duration S] [--unpause]
[--period-ns P]``
"""

from __future__ import annotations

import argparse
import json
import signal
import time

import numpy as np
import rclpy
import rosutil
from diagnostic_msgs.msg import DiagnosticArray
from probing import DATA_QOS, status_entry
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool

from flm_bringup import system
from flm_ros_common.interface import nanoseconds_from_stamp
from flm_tools.alignment import applied_from_efforts


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument('--out', required=True)
    parser.add_argument('--every', type=int, default=50)
    parser.add_argument('--duration', type=float, default=600.0)
    parser.add_argument('--unpause', action='store_true')
    parser.add_argument('--period-ns', type=int, default=1_000_000)
    args = parser.parse_args()

    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('netns_observer')
    data = {'joint_states': {}, 'voltage_command': {}}
    efforts = {}  # state stamp -> effort[0]: the voltage applied over the step that ended there

    def keep(key):
        def on_message(msg):
            stamp = nanoseconds_from_stamp(msg.header.stamp)
            new = stamp not in data[key]
            data[key][stamp] = (list(msg.position) + list(msg.velocity) if key == 'joint_states'
                                else [msg.effort[0] if msg.effort else float('nan')])
            if key == 'joint_states':
                efforts[stamp] = msg.effort[0] if msg.effort else float('nan')
            if key == 'joint_states' and new and len(data[key]) % args.every == 0:
                print(f'sample {stamp}', flush=True)
        return on_message

    subscriptions = {key: node.create_subscription(JointState, f'flm/{key}', keep(key), DATA_QOS)
                     for key in data}
    reports = {}
    # No context of the test's here: only the rule is asked, the resume is this loop's own.
    readiness = rosutil.RigReadiness(None, node, reports, subscriptions)
    rig = system.rig('ismc', record=False)

    def on_diagnostics(msg):
        for status in msg.status:
            reports[status.name] = entry = status_entry(status)
            if status.name.endswith(': plant'):
                print('diag ' + json.dumps(entry), flush=True)

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 100)
    print('ready', flush=True)
    end = time.monotonic() + args.duration
    pending = None
    next_report = 0.0
    try:
        while not stop and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            report = time.monotonic() > next_report
            if report:
                next_report = time.monotonic() + 0.2
                print(f"newest {max(data['joint_states'], default=-1)} "
                      f"{max(data['voltage_command'], default=-1)}", flush=True)
            if not args.unpause:
                continue
            if pending is None:
                problems = readiness.problems(rig)
                if problems and report:
                    print('waiting ' + ', '.join(problems), flush=True)
                if not problems:
                    client = node.create_client(SetBool, 'flm/pause')
                    if client.wait_for_service(timeout_sec=0.0):
                        pending = client.call_async(SetBool.Request(data=False))
            if pending is not None and pending.done():
                print('resumed', flush=True)
                args.unpause = False
    finally:
        arrays = {}
        for key, rows in data.items():
            stamps = sorted(rows)
            arrays[f'{key}_stamps'] = np.array(stamps, dtype=np.int64)
            arrays[key] = np.array([rows[s] for s in stamps], dtype=float)
        state_stamps = arrays['joint_states_stamps']
        steps, applied = applied_from_efforts(
            state_stamps, np.array([efforts[s] for s in state_stamps.tolist()], dtype=float),
            args.period_ns)
        arrays['applied_voltage_stamps'], arrays['applied_voltage'] = steps, applied
        np.savez(args.out, **arrays)
        node.destroy_node()
        rclpy.try_shutdown()
        print('saved', flush=True)


if __name__ == '__main__':
    main()
