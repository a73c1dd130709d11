"""docker/ mirrors the tested build: no Docker engine runs here, so its files are checked statically.

The Dockerfile must run the very colcon command test_packaging_colcon.py runs, the entrypoint must
source the underlay and the overlay before exec'ing its arguments, and every compose service must
`ros2 run` an executable and read config files that the colcon install really has.
"""

from __future__ import annotations

import re
import shlex

import packaging_spec as spec
import pytest

yaml = pytest.importorskip('yaml')

DOCKER = spec.REPO / 'docker'


def _run_instructions():
    """The RUN instructions of the Dockerfile, continuation lines joined."""
    text = (DOCKER / 'Dockerfile').read_text()
    text = re.sub(r'\\\n', ' ', text)
    return [line[4:].strip() for line in text.splitlines() if line.startswith('RUN ')]


def _compose():
    return yaml.safe_load((DOCKER / 'compose.yaml').read_text())


def _with_defaults(text):
    """Compose's ``${NAME:-default}`` with the defaults."""
    return re.sub(r'\$\{[A-Z_]+:-([^}]*)\}', r'\1', text)


def test_base_image_and_entrypoint():
    text = (DOCKER / 'Dockerfile').read_text()
    assert re.search(r'^FROM ros:jazzy-ros-base\s*$', text, re.MULTILINE)
    assert 'COPY src/ src/' in text
    assert 'ENTRYPOINT ["/entrypoint.sh"]' in text


def test_dockerfile_runs_the_tested_colcon_build():
    builds = [r for r in _run_instructions() if 'colcon' in r]
    assert len(builds) == 1
    commands = [shlex.split(c) for c in builds[0].split('&&')]
    assert commands[0] == ['source', '/opt/ros/jazzy/setup.bash']
    assert commands[1] == ['colcon', *spec.colcon_build_args('log', 'build', 'install')]


def test_dockerfile_installs_every_python_exec_depend():
    installs = ' '.join(_run_instructions())
    declared = set()
    for package in spec.PACKAGES:
        declared |= set(re.findall(r'<exec_depend>(python3-[a-z0-9-]+)</exec_depend>',
                                   (spec.SRC / package / 'package.xml').read_text()))
    apt = set(re.findall(r'\bpython3-[a-z0-9-]+', installs.split('pip3 install')[0]))
    pip_args = installs.partition('--break-system-packages')[2]
    names = re.findall(r'\b([a-z0-9-]+)==', pip_args)
    # rosdep's key of a package that only pip has: python3-<name>-pip
    pip = {f'python3-{name}' for name in names} | {f'python3-{name}-pip' for name in names}
    assert declared - apt - pip == set()


def test_entrypoint_sources_underlay_and_overlay_then_execs():
    lines = [line.strip() for line in (DOCKER / 'entrypoint.sh').read_text().splitlines()
             if line.strip() and not line.lstrip().startswith('#')]
    assert lines[0] == 'set -e'
    assert lines[1:] == ['source /opt/ros/jazzy/setup.bash', 'source /ws/install/setup.bash', 'exec "$@"']
    assert (DOCKER / 'entrypoint.sh').stat().st_mode & 0o111


def test_compose_services_run_real_executables_with_real_config():
    compose = _compose()
    assert set(compose['services']) == {'plant', 'controller', 'recorder'}
    expected = {'plant': 'flm_plant', 'controller': 'flm_controller', 'recorder': 'flm_bringup'}
    for name, service in compose['services'].items():
        argv = shlex.split(_with_defaults(service['command']))
        assert argv[:2] == ['ros2', 'run'], name
        package, executable = argv[2], argv[3]
        assert package == expected[name]
        assert executable in spec.REQUIRED_EXECUTABLES[package] | spec.installed_console_scripts(package)
        files = [argv[i + 1] for i, a in enumerate(argv) if a == '--params-file']
        assert files, f'{name} reads no config file'
        for path in files:
            prefix = '/ws/install/flm_bringup/share/flm_bringup/config/'
            assert path.startswith(prefix)
            assert (spec.SRC / 'flm_bringup' / 'config' / path[len(prefix):]).is_file(), path
        assert 'bags:/bags' in service['volumes']
        assert service['environment']['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert 'bags' in compose['volumes']
    assert any(a.startswith('bag:=/bags/') for a in shlex.split(_with_defaults(
        compose['services']['recorder']['command'])))


def test_compose_gives_each_service_the_parameters_every_recorded_rig_forces():
    """What rig_plan sets on a recorded rig whatever the files say, and that no run chooses
    (``sample_tap``), the compose services pass too: the same rig, started by hand.
    """
    system = pytest.importorskip('flm_bringup.system')
    services = _compose()['services']
    forced = {start.node.role: {name: value for name, value in start.overrides.items()
                                if name == 'sample_tap'}
              for start in system.rig_plan('ismc', record=True)}
    assert forced['plant'] == forced['recorder'] == {'sample_tap': True}
    for role, parameters in forced.items():
        argv = shlex.split(_with_defaults(services[role]['command']))
        given = [argv[i + 1] for i, a in enumerate(argv) if a == '-p']
        for name, value in parameters.items():
            assert f'{name}:={str(value).lower()}' in given, (role, name)
