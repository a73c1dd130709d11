"""flm_ros_common.transport: when a process gets UDP on the loopback instead of shared memory.

Pure: the decision on an environment mapping, and the profile file itself. The processes over
real DDS are in tests/system/test_dds_transport.py.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from flm_core.errors import FlmUsageError
from flm_ros_common.transport import PROFILE, loopback_udp_changes, use_loopback_udp

_LOCAL = {'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
_NS = {'f': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_localhost_on_fast_dds_gets_the_profile_and_a_range_rmw_adds_nothing_to(tmp_path):
    assert loopback_udp_changes(_LOCAL, tmp_path) == {
        'FASTRTPS_DEFAULT_PROFILES_FILE': str(PROFILE),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}
    # Jazzy's default middleware is Fast DDS, and the dynamic type support is Fast DDS too
    for rmw in ('', 'rmw_fastrtps_dynamic_cpp'):
        assert loopback_udp_changes({**_LOCAL, 'RMW_IMPLEMENTATION': rmw}, tmp_path)
    assert loopback_udp_changes({**_LOCAL, 'FLM_FASTDDS_TRANSPORT': 'udp_loopback'}, tmp_path)


def test_our_own_profile_inherited_with_localhost_still_gets_the_range(tmp_path):
    # A node started by flm run inherits the launcher's profile and LOCALHOST: without the range,
    # rmw_fastrtps would add shared memory to the profile's UDP.
    inherited = {**_LOCAL, 'FASTRTPS_DEFAULT_PROFILES_FILE': str(PROFILE)}
    assert loopback_udp_changes(inherited, tmp_path) == {
        'FASTRTPS_DEFAULT_PROFILES_FILE': str(PROFILE),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SYSTEM_DEFAULT'}


@pytest.mark.parametrize('change', [
    {'FLM_FASTDDS_TRANSPORT': 'middleware'},
    {'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': ''},
    {'ROS_STATIC_PEERS': '192.0.2.7'},
    {'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/my_profile.xml'},
    {'FASTDDS_DEFAULT_PROFILES_FILE': '/etc/my_profile.xml'},
], ids=lambda change: ','.join(f'{k}={v}' for k, v in change.items()))
def test_every_other_setup_is_left_as_it_is(tmp_path, change):
    assert loopback_udp_changes({**_LOCAL, **change}, tmp_path) == {}


def test_a_profile_in_the_working_folder_is_the_users_choice(tmp_path):
    (tmp_path / 'DEFAULT_FASTRTPS_PROFILES.xml').write_text('<dds/>')
    assert loopback_udp_changes(_LOCAL, tmp_path) == {}


def test_an_unknown_choice_is_refused_with_the_allowed_values(tmp_path):
    with pytest.raises(FlmUsageError, match=r"FLM_FASTDDS_TRANSPORT='shm' must be one of "
                                            r'udp_loopback, middleware'):
        loopback_udp_changes({**_LOCAL, 'FLM_FASTDDS_TRANSPORT': 'shm'}, tmp_path)


def test_use_loopback_udp_sets_what_it_reports(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    environ = dict(_LOCAL)
    changes = use_loopback_udp(environ)
    assert changes and environ == {**_LOCAL, **changes}
    # a second call (the launcher's monitor, then a node of the same process) changes nothing
    assert use_loopback_udp(environ) == {}


def test_the_profile_is_udp_on_the_loopback_and_the_default_participant():
    root = ET.parse(PROFILE).getroot()
    transports = root.findall('.//f:transport_descriptor', _NS)
    assert [t.findtext('f:type', namespaces=_NS) for t in transports] == ['UDPv4']
    assert [a.text for a in transports[0].findall('f:interfaceWhiteList/f:address', _NS)] == ['127.0.0.1']
    participant = root.find('.//f:participant', _NS)
    assert participant.get('is_default_profile') == 'true'
    assert participant.findtext('f:rtps/f:useBuiltinTransports', namespaces=_NS) == 'false'
    peers = participant.findall('f:rtps/f:builtin/f:initialPeersList/f:locator/f:udpv4/f:address', _NS)
    assert [p.text for p in peers] == ['127.0.0.1']
    assert 'SharedMem' not in PROFILE.read_text() and 'SHM' not in PROFILE.read_text()
