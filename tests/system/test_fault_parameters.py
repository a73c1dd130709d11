"""Fault: hostile parameter requests through the parameter services of running nodes.

For every parameter plant_node and ismc_node declare, the test derives the values that must be
refused: each wrong type (and NOT_SET, which would undeclare it), NaN and +-inf, out of range, just
past a bound (rclpy lets values within its relative tolerance of a bound through; the node's own
check must not), an unknown choice, and any value at all for a read-only one; plus names that do not
exist. All go in while plant and controller run a lockstep loop. Promise: each is refused with a
reason, /diagnostics counts every refusal (rclpy's own included), the nodes keep running with their
old values (the loop is still sample for sample the offline one), and a batch set with
set_parameters_atomically applies all or nothing.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from faultkit import (
    ISMC_STATUS,
    PERIOD_NS,
    PLANT_STATUS,
    Probe,
    core_plant,
    offline_loop,
    start_controller,
    start_plant,
)
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from flm_bringup import system
from flm_core.laws import make_controller
from flm_ros_common.interface import TOPICS

pytestmark = pytest.mark.slow

DURATION = 0.25
UNKNOWN_NAMES = ['no_such_parameter', 'switching_gain ', 'Switching_Gain', 'amplifier.', 'x' * 300]

#: A value of each parameter type, for the wrong-type requests.
_SAMPLES = {
    Parameter.Type.BOOL: True,
    Parameter.Type.INTEGER: 3,
    Parameter.Type.DOUBLE: 2.5,
    Parameter.Type.STRING: 'x',
    Parameter.Type.BYTE_ARRAY: [b'a', b'b'],
    Parameter.Type.BOOL_ARRAY: [True, False],
    Parameter.Type.INTEGER_ARRAY: [1, 2],
    Parameter.Type.DOUBLE_ARRAY: [1.0, 2.0],
    Parameter.Type.STRING_ARRAY: ['a', 'b'],
}

#: What a reason must mention, by kind of refusal.
_REASONS = {
    'read_only': ('read-only',),
    'type': ('Wrong parameter type', 'cannot be undeclared'),
    'range': ('out of range', 'outside the allowed range', 'must be finite'),
    'choice': ('must be one of',),
    'unknown': ('undeclared',),
    'rule': ('(0, 1)',),
}


def _call(probe, future, timeout=30.0):
    probe.wait(future.done, timeout, 'parameter service did not answer')
    return future.result()


def _hostile_requests(descriptors) -> list[tuple[Parameter, str]]:
    """Every refusable request for the described parameters, with the kind of refusal expected."""
    requests = [(Parameter(name, value=1.0), 'unknown') for name in UNKNOWN_NAMES]
    for d in descriptors:
        own = Parameter.Type(d.type)
        if d.read_only:
            value = _SAMPLES.get(own, 1.0)
            requests.append((Parameter(d.name, own, value), 'read_only'))
            continue
        requests += [(Parameter(d.name, kind, value), 'type') for kind, value in _SAMPLES.items()
                     if kind != own]
        requests.append((Parameter(d.name, Parameter.Type.NOT_SET, None), 'type'))
        if own == Parameter.Type.DOUBLE:
            requests += [(Parameter(d.name, own, v), 'range') for v in (math.nan, math.inf, -math.inf)]
            for bound in d.floating_point_range:
                lo, hi = bound.from_value, bound.to_value
                if abs(lo) < 1e300:
                    requests.append((Parameter(d.name, own, lo - abs(lo) - 1.0), 'range'))
                    if lo != 0.0:  # inside rclpy's tolerance of the bound, outside the spec
                        requests.append((Parameter(d.name, own, lo - abs(lo) * 1e-7), 'range'))
                if abs(hi) < 1e300:
                    requests.append((Parameter(d.name, own, hi + abs(hi) + 1.0), 'range'))
                    if hi != 0.0:
                        requests.append((Parameter(d.name, own, hi + abs(hi) * 1e-7), 'range'))
        elif own == Parameter.Type.INTEGER:
            for bound in d.integer_range:
                requests.append((Parameter(d.name, own, bound.from_value - 1), 'range'))
                requests.append((Parameter(d.name, own, bound.to_value + 1), 'range'))
        elif own == Parameter.Type.STRING and d.additional_constraints.startswith('one of'):
            requests.append((Parameter(d.name, own, 'bogus'), 'choice'))
        if d.name == 'exponent':  # open bounds: rclpy's closed range lets 0 and 1 through
            requests += [(Parameter(d.name, own, 0.0), 'rule'), (Parameter(d.name, own, 1.0), 'rule')]
    return requests


def _snapshot(client, probe):
    """``({name: value}, [descriptor, ...])`` of every parameter of a node, through its services."""
    names = _call(probe, client.list_parameters()).result.names
    values = _call(probe, client.get_parameters(names)).values
    descriptors = _call(probe, client.describe_parameters(names)).descriptors
    return dict(zip(names, map(parameter_value_to_python, values))), descriptors


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return list(a) == list(b) if hasattr(a, '__len__') and not isinstance(a, str) else a == b


def test_parameter_fuzzing_is_refused_counted_and_leaves_the_loop_alone(ros_context, processes):
    probe = Probe(ros_context, topics=('joint_states', 'voltage_command'))
    snapshots = {}
    probe.node.create_subscription(
        ParameterEvent, TOPICS['node_parameters'],
        lambda m: snapshots.__setitem__(m.node, {p.name: p for p in m.new_parameters}),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    # While the controller works through its few hundred refusals it answers no state; a long
    # watchdog timeout keeps the plant waiting instead of coasting (that fault is tested elsewhere).
    plant = start_plant(processes, stop_time=DURATION, diagnostics_period=0.2, command_timeout=30.0,
                        start_paused=True)
    controller = start_controller(processes, 'ismc', diagnostics_period=0.2)
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    clients = {'/plant_node': AsyncParameterClient(probe.node, '/plant_node'),
               '/ismc_node': AsyncParameterClient(probe.node, '/ismc_node')}
    for client in clients.values():
        assert client.wait_for_services(timeout_sec=60.0)
    before = {name: _snapshot(client, probe) for name, client in clients.items()}
    probe.wait_sim_time(0.02, timeout=120)

    refused = {}
    for node, client in clients.items():
        requests = _hostile_requests(before[node][1])
        results = _call(probe, client.set_parameters([p for p, _ in requests])).results
        assert len(results) == len(requests)
        for (parameter, kind), result in zip(requests, results):
            label = f'{node} {parameter.name!r} = {parameter.value!r} ({kind})'
            assert not result.successful, f'accepted: {label}'
            assert any(text in result.reason for text in _REASONS[kind]), \
                f'{label}: reason {result.reason!r} does not say why ({_REASONS[kind]})'
        refused[node] = len(requests)
        # Still running, and with the old values.
        after, _ = _snapshot(client, probe)
        old = before[node][0]
        assert after.keys() == old.keys()
        changed = [n for n in old if not _same(after[n], old[n])]
        assert not changed, f'{node}: values changed by refused requests: {changed}'

    # All or nothing: a batch with one bad value changes nothing; the same batch without it applies.
    plant, ismc = clients['/plant_node'], clients['/ismc_node']
    bad = [Parameter('command_timeout', value=0.75), Parameter('amplifier.voltage_limit', value=20.0),
           Parameter('deflection_limit', value=-1.0)]
    result = _call(probe, plant.set_parameters_atomically(bad)).result
    assert not result.successful and 'deflection_limit' in result.reason
    refused['/plant_node'] += 1
    bad = [Parameter('lambda', value=3.0), Parameter('switching_gain', value=7.0),
           Parameter('exponent', value=1.0)]
    result = _call(probe, ismc.set_parameters_atomically(bad)).result
    assert not result.successful and 'exponent' in result.reason
    refused['/ismc_node'] += 1
    for node, client in clients.items():
        after, _ = _snapshot(client, probe)
        assert all(_same(after[n], v) for n, v in before[node][0].items()), f'{node}: partial batch applied'

    # The loop ran through all of it on the old values: exactly the offline loop.
    probe.wait_sim_time(DURATION, timeout=120, key='voltage_command')
    samples = round(DURATION * 1000)
    stamps, commands = probe['voltage_command'].series('effort', hi=samples * PERIOD_NS)
    np.testing.assert_array_equal(stamps, np.arange(samples) * PERIOD_NS)
    np.testing.assert_array_equal(commands, offline_loop('ismc', samples)['command'])

    # Every refusal counted, rclpy's own (type, range, read-only, unknown name) included.
    assert probe.fresh_status(PLANT_STATUS, timeout=20)['rejected_parameters'] == refused['/plant_node']
    assert probe.fresh_status(ISMC_STATUS, timeout=20)['rejected_parameters'] == refused['/ismc_node']

    # The valid batch applies whole, and from one sample on: extend the run and replay it.
    good = [Parameter('lambda', value=3.0), Parameter('switching_gain', value=7.0)]
    assert _call(probe, ismc.set_parameters_atomically(good)).result.successful
    after, _ = _snapshot(ismc, probe)
    assert after['lambda'] == 3.0 and after['switching_gain'] == 7.0
    probe.wait(lambda: snapshots.get('/ismc_node', {}).get('lambda') is not None
               and snapshots['/ismc_node']['lambda'].value.double_value == 3.0
               and snapshots['/ismc_node']['switching_gain'].value.double_value == 7.0, timeout=20,
               message='flm/node_parameters does not show the new batch')
    assert _call(probe, plant.set_parameters([Parameter('stop_time', value=DURATION + 0.05)])
                 ).results[0].successful
    extended = samples + 50
    probe.wait_sim_time((extended - 1) * 1e-3, timeout=120, key='voltage_command')
    _, commands = probe['voltage_command'].series('effort', hi=extended * PERIOD_NS)
    np.testing.assert_array_equal(commands, _loop_with_retune(samples, extended,
                                                              {'lambda': 3.0, 'switching_gain': 7.0}))


def _loop_with_retune(at: int, samples: int, values: dict) -> np.ndarray:
    plant = core_plant()
    law = make_controller('ismc')
    out = []
    for k in range(samples):
        if k == at:
            law.retune(gains=make_controller('ismc', values).gains)
        voltage = law.update(plant.t, plant.state).voltage
        out.append(voltage)
        plant.step(voltage)
    return np.array(out)



def test_a_huge_refused_request_does_not_trip_the_plant_watchdog(ros_context, processes):
    """The plant cannot listen to commands while it works through a request: not the controller's fault."""
    command_timeout = 0.3
    probe = Probe(ros_context, topics=('joint_states', 'voltage_command'))
    plant = start_plant(processes, stop_time=DURATION, diagnostics_period=0.2,
                        command_timeout=command_timeout, start_paused=True)
    controller = start_controller(processes, 'ismc')
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    client = AsyncParameterClient(probe.node, '/plant_node')
    assert client.wait_for_services(timeout_sec=60.0)
    probe.wait_sim_time(0.02, timeout=120)
    requests = [Parameter('command_timeout', value=math.nan)] * 8000
    started = time.monotonic()
    results = _call(probe, client.set_parameters(requests), timeout=120).results
    busy = time.monotonic() - started
    assert not any(r.successful for r in results)
    assert busy > command_timeout, f'the request took {busy:.3f} s: too short to test anything'
    probe.wait_sim_time(DURATION, timeout=120, key='voltage_command')
    status = probe.fresh_status(PLANT_STATUS, timeout=20)
    assert status['watchdog_trips'] == 0
    assert status['rejected_parameters'] == len(requests)
    samples = round(DURATION * 1000)
    _, commands = probe['voltage_command'].series('effort', hi=samples * PERIOD_NS)
    np.testing.assert_array_equal(commands, offline_loop('ismc', samples)['command'])
