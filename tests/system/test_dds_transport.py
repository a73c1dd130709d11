"""The rig's processes talk over UDP on the loopback, never Fast DDS shared memory.

Why (flm_ros_common.transport): a process killed inside a shared-memory push, or started again
after a kill, can leave the ports of the processes that outlive it wedged or emptied into a
removed segment. The reset and watchdog tests kill a node and start it again; here, the rig as
the real executables start it under ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the tests', the
Makefile's and ``flm run``'s setting) maps no shared-memory port of Fast DDS and has UDP sockets
on 127.0.0.1 only, while it still talks to a participant of the middleware's own setup (the
in-process probe: shared memory and UDP). Asked for the middleware's setup (or given a profile of
the user's), a node keeps it.
"""

from __future__ import annotations

import os

import pytest
from faultkit import PLANT_STATUS, Probe, start_controller, start_plant
from rosutil import shared_memory_ports, udp_addresses

from flm_bringup import system

pytestmark = pytest.mark.slow


def test_the_rig_uses_udp_on_the_loopback_and_no_shared_memory(ros_context, processes):
    probe = Probe(ros_context)
    plant = start_plant(processes, stop_time=0.2, diagnostics_period=0.2, start_paused=True)
    controller = start_controller(processes, 'ismc', diagnostics_period=0.2)
    probe.start_rig(system.rig('ismc', record=False), [plant, controller])
    probe.wait_sim_time(0.2, timeout=120, key='voltage_command')  # commands flowed both ways
    for node in (plant, controller):
        assert shared_memory_ports(node.pid) == set(), node.name
        addresses = udp_addresses(node.pid)
        assert addresses == {'127.0.0.1'}, (node.name, addresses)
    # the probe is the middleware's own setup: it has shared memory, and heard the rig over UDP
    assert shared_memory_ports(os.getpid())


@pytest.mark.parametrize('how', ['middleware', 'user_profile'])
def test_a_node_keeps_the_middleware_setup_when_asked(ros_context, processes, tmp_path, how):
    if how == 'middleware':
        extra = {'FLM_FASTDDS_TRANSPORT': 'middleware'}
    else:
        profile = tmp_path / 'my_profile.xml'
        profile.write_text(
            '<?xml version="1.0" encoding="UTF-8" ?>\n'
            '<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>'
            '<participant profile_name="mine" is_default_profile="true"><rtps/></participant>'
            '</profiles></dds>\n')
        extra = {'FASTRTPS_DEFAULT_PROFILES_FILE': str(profile)}
    probe = Probe(ros_context)
    plant = start_plant(processes, extra_env=extra, diagnostics_period=0.2, start_paused=True)
    ros_context.depend_on([plant])  # a plant alone, no rig: its death stops every wait
    probe.wait_matched_all([PLANT_STATUS], timeout=120)  # it talks to the probe
    assert shared_memory_ports(plant.pid), 'rmw_fastrtps gives LOCALHOST a shared-memory port'
