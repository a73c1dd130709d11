"""A long bag of a realistic run, written with ``flm_tools.bag.BagWriter`` as the recorder would.

Figures 6 and 7 need a 10-minute, 1 kHz bag (600 000 samples per per-sample topic). Recording one
through the nodes would take ten minutes (and a lockstep run several times that), so
:func:`write_synthetic_bag` writes the same messages directly: an offline I-SMC run with the
eq 27 disturbance (:func:`flm_core.simulation.simulate`) becomes, per sample ``t_k``, what the
contract (:data:`flm_ros_common.interface.TOPIC_SPECS`) has the rig publish with the nodes'
defaults: the plant's ``flm/joint_states`` and ``flm/measured_joint_states`` (the voltage applied
over the step that ended at ``t_k`` in ``effort[0]``), its ``/clock`` every ``clock_decimation``
samples (and at the stop), and the controller's ``flm/voltage_command`` (no ``flm/reference`` or
``flm/controller_state``: ``publish_internals`` is off, so ``flm analyze`` recomputes them); plus
the latched ``flm/node_parameters`` snapshots of ``plant_node`` and ``ismc_node``, and 1 Hz
``/diagnostics`` of the plant and the recorder. Log times follow a realtime run (sample ``k`` at
``k`` ms after the start, the topics 20 us apart); chunks are closed every 750 samples, as the
recorder's ``chunk_interval`` of 1 s closes them at 1 kHz.

Each per-sample message is rclpy's own serialization of a template message with its stamp and
values patched in place (the layout of a JointState with fixed names and array lengths does not
depend on the values): rclpy's ``serialize_message`` costs ~15 us a message, 60 s for this bag.

:func:`cached_bag` keeps the file under ``bench/_work/`` (gitignored), keyed by the generator's
version and size, so only the first benchmark run on a clone pays for it.
"""

from __future__ import annotations

import math
import os
import struct
from pathlib import Path

import numpy as np

from flm_ros_common.interface import QOS, TOPIC_SPECS

__all__ = ['VERSION', 'WORK_DIR', 'PER_SAMPLE_TOPICS', 'default_clock_decimation', 'per_sample_messages',
           'write_synthetic_bag', 'cached_bag', 'returned_array_bytes']

#: Bump when the bag's content changes: the cache key carries it.
VERSION = 3
WORK_DIR = Path(__file__).resolve().parent / '_work'
WALL0 = 1_760_000_000_000_000_000  # log-time epoch (ns)
#: Samples per chunk (the recorder closes a chunk ~0.75-1 s after its first message).
CHUNK_SAMPLES = 750
_TOPIC_STEP_NS = 20_000
_SENTINEL = 1234.5678


class _Template:
    """Serialized JointState with fixed names; ``render`` patches the stamp and the values."""

    def __init__(self, names, position: int = 0, velocity: int = 0, effort: int = 0) -> None:
        from rclpy.serialization import serialize_message
        from sensor_msgs.msg import JointState

        msg = JointState()
        msg.name = list(names)
        msg.position = [_SENTINEL] * position
        msg.velocity = [_SENTINEL] * velocity
        msg.effort = [_SENTINEL] * effort
        data = bytearray(serialize_message(msg))
        marker = struct.pack('<d', _SENTINEL)
        offsets = []
        start = 0
        while True:
            found = data.find(marker, start)
            if found < 0:
                break
            offsets.append(found)
            start = found + 8
        if len(offsets) != position + velocity + effort:
            raise RuntimeError(f'unexpected JointState layout for {names}')
        # Each array's doubles are contiguous; between arrays sit a count and padding.
        self._groups = []
        index = 0
        for size in (position, velocity, effort):
            if size:
                first = offsets[index]
                if offsets[index:index + size] != list(range(first, first + 8 * size, 8)):
                    raise RuntimeError(f'unexpected JointState layout for {names}')
                self._groups.append((first, struct.Struct(f'<{size}d'), index, size))
            index += size
        for offset in offsets:
            data[offset:offset + 8] = bytes(8)
        self._data = bytes(data)
        self._stamp = struct.Struct('<iI')

    def render(self, stamp_ns: int, values) -> bytes:
        data = bytearray(self._data)
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        self._stamp.pack_into(data, 4, sec, nanosec)
        for offset, packer, index, size in self._groups:
            packer.pack_into(data, offset, *values[index:index + size])
        return bytes(data)


def _parameter_snapshot(node: str, values: dict):
    from rcl_interfaces.msg import ParameterEvent
    from rclpy.parameter import Parameter

    event = ParameterEvent(node=node)
    event.new_parameters = [Parameter(name, value=value).to_parameter_msg()
                            for name, value in sorted(values.items())]
    return event


def _diagnostics(stamp_ns: int, name: str, values: dict):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from flm_ros_common.interface import stamp_from_nanoseconds

    status = DiagnosticStatus(name=name, hardware_id='flm_sim', message='running')
    status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
    array = DiagnosticArray(status=[status])
    array.header.stamp = stamp_from_nanoseconds(stamp_ns)
    return array


def _node_parameters(seconds: float, rate: float) -> tuple[dict, dict]:
    from flm_controller.ismc_node import IsmcNode
    from flm_plant.plant_node import plant_node_specs

    plant = plant_node_specs('paper').defaults()
    plant.update({'preset': 'paper', 'rate': rate, 'mode': 'realtime', 'stop_time': seconds,
                  'disturbance.enabled': True, 'use_sim_time': False})
    controller = IsmcNode.parameter_specs().defaults()
    controller['use_sim_time'] = True
    return plant, controller


#: Contract roles of the per-sample topics in the order the graph sends them: the plant's state,
#: sensors and (every clock_decimation samples) /clock, then the controller's answer.
_ROLES = ('joint_states', 'measured', 'clock', 'voltage_command')
#: ``(absolute topic, type)`` of each, from the contract.
PER_SAMPLE_TOPICS = tuple(('/' + TOPIC_SPECS[role].name.lstrip('/'), TOPIC_SPECS[role].type)
                          for role in _ROLES)
_STATE, _MEASURED, _CLOCK, _COMMAND = range(len(_ROLES))


def default_clock_decimation() -> int:
    """The plant's default ``clock_decimation`` (samples per ``/clock``)."""
    from flm_plant.plant_node import NODE_SPECS

    return int(NODE_SPECS['clock_decimation'].default)


def run_result(seconds: float, rate: float = 1000.0):
    """The offline run the bag holds: I-SMC with the eq 27 disturbance."""
    from flm_core.simulation import simulate

    return simulate('ismc', {'duration': seconds, 'rate': rate, 'disturbance.enabled': True})


def per_sample_messages(result, clock_decimation: int | None = None):
    """Yield ``(topic_index, log_time_ns, data, sequence)`` of every per-sample message of a run.

    ``topic_index`` indexes :data:`PER_SAMPLE_TOPICS`. Sample ``k`` of ``N`` gives the state and
    the measurement (``effort[0]``: the voltage applied over ``[t_k-1, t_k)``, 0 at ``k = 0``),
    ``/clock`` when ``k`` is a multiple of ``clock_decimation`` (default: the plant's), and the
    command; the final state at ``t_N`` gives the state, the measurement and ``/clock``.
    """
    from flm_ros_common.interface import JOINT_NAMES, MOTOR_NAMES

    decimation = default_clock_decimation() if clock_decimation is None else int(clock_decimation)
    rate = float(result.settings['rate'])
    n = len(result.time)
    period = round(1e9 / rate)
    state_t = _Template(JOINT_NAMES, position=2, velocity=2, effort=2)
    measured_t = _Template(JOINT_NAMES, position=2, effort=2)
    voltage_t = _Template(MOTOR_NAMES, effort=1)
    clock = struct.Struct('<4siI')
    clock_head = b'\x00\x01\x00\x00'
    states = np.vstack([result.states, result.final_state[None, :]]).tolist()
    command = result.command.tolist()
    applied = [0.0] + result.voltage.tolist()  # applied[k]: held over the step ending at t_k
    # A small deterministic "gauge noise": the measured topic is not a copy of the true state.
    noise = [1e-4 * math.sin(0.37 * k) for k in range(64)]
    step = _TOPIC_STEP_NS
    for k in range(n + 1):
        stamp = k * period
        log = WALL0 + stamp
        x = states[k]
        volts = applied[k]
        seq = k + 1
        yield _STATE, log, state_t.render(stamp, (*x, volts, 0.0)), seq
        yield _MEASURED, log + step, measured_t.render(
            stamp, (x[0], x[1] + noise[k & 63], volts, 0.0)), seq
        if k % decimation == 0 or k == n:
            sec, nanosec = divmod(stamp, 1_000_000_000)
            yield _CLOCK, log + 2 * step, clock.pack(clock_head, sec, nanosec), seq
        if k == n:
            return
        yield _COMMAND, log + 3 * step, voltage_t.render(stamp, (command[k],)), seq


def write_synthetic_bag(path, seconds: float = 600.0, rate: float = 1000.0) -> dict:
    """Write the bag of a ``seconds`` long realtime I-SMC run at ``rate`` (see the module docstring).

    Parameters
    ----------
    path : str or Path
        The bag to create (must not exist).
    seconds, rate : float
        Horizon (s) and sample rate (Hz).

    Returns
    -------
    dict
        ``samples``, ``messages`` (total), ``topics`` (``{topic: count}``), ``bytes``, and
        ``metrics`` (the offline run's, which ``flm analyze`` of the bag must reproduce).
    """
    from flm_tools.bag import BagWriter, serialize

    result = run_result(seconds, rate)
    n = len(result.time)
    period = round(1e9 / rate)
    plant_values, controller_values = _node_parameters(seconds, rate)
    qos = [{'history': 'keep_last', 'depth': QOS['data'].depth, 'reliability': 'reliable',
            'durability': 'volatile'}]
    path = Path(path)
    writer = BagWriter(path, chunk_size=1 << 30, compression='zstd')
    channels = [writer.add_topic(topic, type_name, qos) for topic, type_name in PER_SAMPLE_TOPICS]
    counts = [0] * len(PER_SAMPLE_TOPICS)
    params = writer.add_topic('/flm/node_parameters', 'rcl_interfaces/msg/ParameterEvent', qos)
    diagnostics = writer.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', qos)
    extra = {'/flm/node_parameters': 2, '/diagnostics': 0}
    write = writer.write
    log = WALL0 - 2_000_000_000
    write(params, log, log, serialize(_parameter_snapshot('/plant_node', plant_values)))
    log += 1_000_000_000
    write(params, log, log, serialize(_parameter_snapshot('/ismc_node', controller_values)))
    for i, (index, log, data, seq) in enumerate(per_sample_messages(result)):
        write(channels[index], log, log - 30_000, data, seq)
        counts[index] += 1
        if index == _COMMAND and seq % 1000 == 0:
            # 1 Hz health reports of the plant and the recorder, as the bag of a run holds them.
            stamp = seq * period
            write(diagnostics, log + 20_000, log, serialize(_diagnostics(
                stamp, 'plant_node: plant', {
                    'sim_time': stamp * 1e-9, 'rejected_commands': 0, 'late_commands': 0,
                    'missing_commands': 0, 'watchdog_trips': 0, 'saturated_samples': 0,
                    'interlock_trips': 0, 'loop_rate': rate})))
            write(diagnostics, log + 40_000, log, serialize(_diagnostics(
                stamp, 'recorder: bag', {'messages': i + 1, 'lost_events': 0, 'stamp_gaps': 0,
                                         'files': 1, 'chunks': seq // CHUNK_SAMPLES})))
            extra['/diagnostics'] += 2
        if index == _COMMAND and seq % CHUNK_SAMPLES == 0:
            writer.flush()
    writer.close()
    topics = {topic: c for (topic, _), c in zip(PER_SAMPLE_TOPICS, counts)}
    topics.update(extra)
    return {'samples': n, 'messages': sum(topics.values()), 'topics': topics,
            'bytes': os.path.getsize(path), 'metrics': dict(result.metrics),
            'log_time_span_ns': [WALL0, WALL0 + n * period + 2 * _TOPIC_STEP_NS]}


def returned_array_bytes(samples: int) -> int:
    """Bytes of the arrays ``analyze_bag`` returns for ``samples`` samples.

    time, voltage, command, error, sliding (N each), states (N x 4), reference (N x 3): float64.
    """
    return 8 * samples * (5 + 4 + 3)


def cached_bag(seconds: float = 600.0, rate: float = 1000.0, directory: Path = WORK_DIR,
               ) -> tuple[Path, dict]:
    """The synthetic bag under ``directory``, written if missing; ``(path, info)``.

    ``info`` is :func:`write_synthetic_bag`'s, kept beside the bag as JSON.
    """
    import json

    stem = f'synthetic_v{VERSION}_{seconds:g}s_{rate:g}hz'
    path = directory / f'{stem}.mcap'
    meta = directory / f'{stem}.json'
    if path.exists() and meta.exists():
        return path, json.loads(meta.read_text())
    directory.mkdir(parents=True, exist_ok=True)
    partial = directory / f'{stem}.{os.getpid()}.partial.mcap'
    partial.unlink(missing_ok=True)
    try:
        info = write_synthetic_bag(partial, seconds, rate)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    meta.write_text(json.dumps(info, indent=1) + '\n')
    return path, info
