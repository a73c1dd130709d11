"""A real `colcon build` of src/ (colcon from PyPI) gives the tree `ros2 run` looks in.

The same command docker/Dockerfile runs (packaging_spec.COLCON_BUILD), from the repository root, with
the build, install and log bases in a temporary directory:

    colcon --log-base LOG build --base-paths src --build-base BUILD --install-base INSTALL
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import packaging_spec as spec
import pytest
import rosutil

pytestmark = pytest.mark.slow


def _colcon_env():
    env = rosutil.isolation_environ(os.environ)
    # Like a shell with no ROS sourced: nothing but the venv (whose prefix has no local_setup.*).
    env.pop('PYTHONPATH', None)
    env.pop('AMENT_PREFIX_PATH', None)
    env['PATH'] = os.pathsep.join([os.fspath(rosutil.venv_bin()), env.get('PATH', '')])
    return env


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """The install base of one colcon build of the workspace."""
    colcon = rosutil.venv_bin() / 'colcon'
    if not colcon.exists():
        rosutil.skip_or_fail(f'colcon is not installed in {rosutil.venv_bin()} (requirements-dev.txt)')
    root = tmp_path_factory.mktemp('colcon')
    argv = [colcon, *spec.colcon_build_args(root / 'log', root / 'build', root / 'install'),
            '--event-handlers', 'console_direct-']
    result = subprocess.run([os.fspath(a) for a in argv], cwd=spec.REPO, env=_colcon_env(),
                            capture_output=True, text=True, timeout=900, check=False)
    assert result.returncode == 0, f'colcon build failed:\n{result.stdout}\n{result.stderr}'
    for package in spec.PACKAGES:
        assert f'Finished <<< {package}' in result.stdout, result.stdout
    return root / 'install'


def _sourced(install, command):
    """Run *command* (bash) after `source install/setup.bash`, as docker/entrypoint.sh does."""
    script = f'source {install / "setup.bash"} && {command}'
    env = _colcon_env()
    result = subprocess.run(['bash', '-c', script], env=env, capture_output=True, text=True, timeout=120,
                            check=False)
    assert result.returncode == 0, f'$ {script}\n{result.stdout}\n{result.stderr}'
    return result.stdout


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_lib_executables(install, package):
    declared = spec.installed_console_scripts(package)
    assert spec.REQUIRED_EXECUTABLES[package] <= declared
    assert spec.lib_executables(install / package, package) == declared
    if declared:
        script = (install / package / 'lib' / package / sorted(declared)[0]).read_text()
        assert script.startswith(f'#!{sys.executable}\n')


def test_ismc_node_is_where_the_issue_says(install):
    assert spec.is_executable_file(install / 'flm_controller' / 'lib' / 'flm_controller' / 'ismc_node')


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_ament_index_and_manifest(install, package):
    share = install / package / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / package).is_file()
    assert (share / package / 'package.xml').read_bytes() == (spec.SRC / package / 'package.xml').read_bytes()


def test_bringup_launch_and_config(install):
    for subdir, pattern in (('launch', '*.launch.py'), ('config', '*.yaml')):
        installed = {p.name: p.read_bytes()
                     for p in (install / 'flm_bringup' / 'share' / 'flm_bringup' / subdir).glob(pattern)}
        assert installed == spec.source_data_files('flm_bringup', subdir, pattern)


def test_sourced_workspace_runs_its_own_copy(install):
    lines = _sourced(install, 'python -c "import flm_bringup, flm_plant; print(flm_bringup.__file__); '
                              'print(flm_plant.__file__)"').split()
    assert all(Path(p).is_relative_to(install) for p in lines), lines
    flm = install / 'flm_bringup' / 'lib' / 'flm_bringup' / 'flm'
    out = _sourced(install, shlex.join(['exec', os.fspath(flm), *spec.SIM_ARGS]))
    reference = rosutil.run_script('flm', *spec.SIM_ARGS, check=True)
    assert spec.parse_sim_json(out) == json.loads(reference.stdout)


def test_sourced_workspace_ament_index(install):
    out = _sourced(install, shlex.join(['python', '-c', spec.AMENT_QUERY, *spec.PACKAGES]))
    found = json.loads(out)
    for package in spec.PACKAGES:
        assert found[package]['prefix'] == os.fspath(install / package)
        assert found[package]['share'] == os.fspath(install / package / 'share' / package)
