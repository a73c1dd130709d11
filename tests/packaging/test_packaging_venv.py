"""The pip install in the project venv gives what `ros2 run` and ament_index look for.

`make` installs src/* editable into .venv; setup.py adds to plain console scripts (bin/) the
``lib/<pkg>/<exe>`` wrappers, the ament index marker, package.xml, launch and config files.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import packaging_spec as spec
import pytest
import rosutil

PREFIX = Path(sys.prefix)


@pytest.fixture(scope='module', autouse=True)
def _installed():
    for package in spec.PACKAGES:
        try:
            importlib.metadata.distribution(package)
        except importlib.metadata.PackageNotFoundError:
            rosutil.skip_or_fail(f'{package} is not pip-installed in {sys.prefix} (make test installs it)')


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_every_console_script_has_a_lib_executable(package):
    declared = spec.installed_console_scripts(package)
    assert spec.REQUIRED_EXECUTABLES[package] <= declared
    for exe in sorted(declared):
        assert spec.is_executable_file(PREFIX / 'bin' / exe), exe
    # exactly what `ros2 pkg executables <package>` will list
    assert spec.lib_executables(PREFIX, package) == declared


def test_lib_wrapper_runs_the_same_command_as_bin():
    via_lib = subprocess.run([PREFIX / 'lib' / 'flm_bringup' / 'flm', *spec.SIM_ARGS], capture_output=True,
                             text=True, timeout=120, check=False)
    assert via_lib.returncode == 0, via_lib.stderr
    via_bin = rosutil.run_script('flm', *spec.SIM_ARGS, check=True)
    assert spec.parse_sim_json(via_lib.stdout) == json.loads(via_bin.stdout)


def test_lib_wrapper_passes_exit_status_and_errors_through():
    args = ('sim', '--duration', '-1')
    via_lib = subprocess.run([PREFIX / 'lib' / 'flm_bringup' / 'flm', *args], capture_output=True, text=True,
                             timeout=120, check=False)
    via_bin = rosutil.run_script('flm', *args)
    assert via_lib.returncode == via_bin.returncode == 2
    assert (via_lib.stdout, via_lib.stderr) == (via_bin.stdout, via_bin.stderr)
    assert 'duration' in via_lib.stderr


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_ament_index_marker_and_manifest(package):
    assert (PREFIX / 'share' / 'ament_index' / 'resource_index' / 'packages' / package).is_file()
    installed = PREFIX / 'share' / package / 'package.xml'
    assert installed.read_bytes() == (spec.SRC / package / 'package.xml').read_bytes(), \
        f'{installed} differs from the source: stale install, run `make venv`'


@pytest.mark.parametrize(('subdir', 'pattern'), [('launch', '*.launch.py'), ('config', '*.yaml')])
def test_bringup_launch_and_config_files(subdir, pattern):
    sources = spec.source_data_files('flm_bringup', subdir, pattern)
    if not sources:
        pytest.skip(f'src/flm_bringup/{subdir} has no {pattern} yet')
    installed = {p.name: p.read_bytes() for p in (PREFIX / 'share' / 'flm_bringup' / subdir).glob(pattern)}
    assert sorted(installed) == sorted(sources), 'stale install of data files: run `make venv`'
    assert installed == sources, 'stale install of data files: run `make venv`'


def test_ament_index_python_finds_the_venv_prefix():
    env = spec.ament_query_env(rosutil.isolation_environ(os.environ), str(PREFIX))
    result = subprocess.run([spec.venv_python(), '-c', spec.AMENT_QUERY, *spec.PACKAGES], env=env,
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout)
    for package in spec.PACKAGES:
        assert found[package]['prefix'] == str(PREFIX)
        assert found[package]['share'] == str(PREFIX / 'share' / package)
        assert found[package]['marker'] == str(PREFIX)


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_editable_install_runs_the_sources(package):
    module = importlib.import_module(package)
    assert Path(module.__file__).resolve().is_relative_to(spec.SRC / package / package)


def test_the_install_hash_reads_files_only_with_bytecode_beside_the_sources(tmp_path):
    # `make run` after `make test` printed "sha256sum: src/flm_description/launch/__pycache__: Is a
    # directory": a glob of the Makefile's install inputs took the bytecode folder a test left.
    for package in spec.PACKAGES:
        for folder in (spec.SRC / package).glob('launch'):
            (folder / '__pycache__').mkdir(exist_ok=True)
    database = subprocess.run(['make', '-pn', '-f', str(spec.REPO / 'Makefile'), 'run'],
                              cwd=spec.REPO, capture_output=True, text=True, timeout=60)
    assert 'Is a directory' not in database.stderr, database.stderr
    line = next(line for line in database.stdout.splitlines()
                if line.startswith('INSTALL_INPUTS :='))
    inputs = line.split(':=', 1)[1].split()
    assert any(name.endswith('view.launch.py') for name in inputs)
    assert [name for name in inputs if not (spec.REPO / name).is_file()] == []
