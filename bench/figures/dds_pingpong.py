"""Baseline of figure 3 (closed loop over DDS, lockstep): bare rclpy ping-pong, two variants.

Ours (plant_node + ismc_node in lockstep, sim-seconds per wall-second) is added by the closed-loop
figure module, which calls ``bench.baselines.rclpy_pingpong.measure_round_trips`` in its own run;
until then this module reports the middleware's limit on its own.
"""

from __future__ import annotations

from bench.baselines.rclpy_pingpong import measure_round_trips
from bench.harness import Row, median

NAME = 'dds_pingpong'
TITLE = 'DDS round trips, bare rclpy ping-pong'
GOAL = 'closed loop >= 0.8x of it'
METHOD = ('A pinger publishes a state-shaped `sensor_msgs/JointState`, an echo answers with a '
          'command-shaped one carrying the same stamp, the next ping goes out on receipt; reliable '
          'keep-last QoS (depth 1000), default `SingleThreadedExecutor`, Fast DDS, localhost '
          'discovery on a leased domain. Round trips per second in each window after a 1 s warm-up; '
          'two processes (the echo is `python -m bench.baselines.rclpy_pingpong echo`) and one '
          'process (both nodes on one executor).')


def measure(ctx) -> list[Row]:
    windows = ctx.repeats
    seconds = 1.0 if ctx.quick else 2.0
    env = ctx.ros_env()
    rows = []
    for two_process, label in ((True, 'two processes'), (False, 'one process')):
        rates = measure_round_trips(windows, seconds, two_process, env)
        rate = median(rates)
        print(f'   {label}: {rate:.0f} round trips/s (windows: ' + ', '.join(f'{r:.0f}' for r in rates) + ')')
        bound = ('Baseline only: the plant_node + ismc_node figure is not measured yet. '
                 f'{label.capitalize()}: {1e6 / rate:.0f} us per round trip, i.e. two '
                 'publish/take cycles through the rclpy executor and Fast DDS (serialization, '
                 'the wait set, the Python callbacks).')
        rows.append(Row(f'{TITLE} ({label})', None, rate, 'rt/s', None, GOAL, None, bound,
                        {'windows_rt_per_s': rates, 'window_s': seconds, 'domain_id': env['ROS_DOMAIN_ID']}))
    return rows
