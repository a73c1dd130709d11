"""A plain (non-editable) `pip install` of our wheels gives the same tree as the project venv.

The wheels are built from copies of src/* and installed into a throw-away venv that sees the
project venv's site-packages (numpy, ament_index_python, ...) through a .pth line, so nothing is
downloaded and the editable install of the project venv is not involved.
"""

from __future__ import annotations

import configparser
import importlib.metadata
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import packaging_spec as spec
import pytest
import rosutil

pytestmark = pytest.mark.slow


def _run(argv, **kwargs):
    result = subprocess.run([os.fspath(a) for a in argv], capture_output=True, text=True, timeout=600,
                            check=False, **kwargs)
    assert result.returncode == 0, f'$ {" ".join(map(str, argv))}\n{result.stdout}\n{result.stderr}'
    return result


def _site_packages(venv):
    return sysconfig.get_path('purelib', vars={'base': os.fspath(venv), 'platbase': os.fspath(venv)})


@pytest.fixture(scope='module')
def wheels(tmp_path_factory):
    """One wheel per package, built from a copy of its source without build isolation."""
    out = tmp_path_factory.mktemp('wheels')
    copies = []
    for package in spec.PACKAGES:
        copy = tmp_path_factory.mktemp('src') / package
        shutil.copytree(spec.SRC / package, copy, ignore=shutil.ignore_patterns('build', '*.egg-info',
                                                                                '__pycache__'))
        copies.append(copy)
    # one pip for the seven: each pip start-up costs about a second
    _run([sys.executable, '-m', 'pip', 'wheel', '--quiet', '--no-deps', '--no-build-isolation',
          '--wheel-dir', out, *copies])
    return {package: next(out.glob(f'{package}-*.whl')) for package in spec.PACKAGES}


@pytest.fixture(scope='module')
def plain_venv(tmp_path_factory, wheels):
    """A fresh venv holding a plain install of the three wheels."""
    root = tmp_path_factory.mktemp('plain') / 'venv'
    _run([sys._base_executable, '-m', 'venv', '--without-pip', root])
    site = Path(_site_packages(root))
    (site / '_flm_project_venv.pth').write_text(sysconfig.get_path('purelib') + '\n')
    _run([sys.executable, '-m', 'pip', '--python', root / 'bin' / 'python', 'install', '--quiet',
          '--no-deps', '--no-index', *wheels.values()])
    return root


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_wheel_carries_ament_files_and_executable_wrappers(wheels, package):
    with zipfile.ZipFile(wheels[package]) as wheel:
        names = set(wheel.namelist())
        data = f'{package}-0.1.0.data/data/'
        assert f'{data}share/ament_index/resource_index/packages/{package}' in names
        assert wheel.read(f'{data}share/{package}/package.xml') == \
            (spec.SRC / package / 'package.xml').read_bytes()
        entry_points = configparser.ConfigParser(delimiters=('=',))
        if f'{package}-0.1.0.dist-info/entry_points.txt' in names:  # a package with no executables has none
            entry_points.read_string(wheel.read(f'{package}-0.1.0.dist-info/entry_points.txt').decode())
        declared = (set(entry_points['console_scripts'])
                    if entry_points.has_section('console_scripts') else set())
        assert spec.REQUIRED_EXECUTABLES[package] <= declared
        for exe in declared:
            info = wheel.getinfo(f'{data}lib/{package}/{exe}')
            assert (info.external_attr >> 16) & 0o111, f'lib/{package}/{exe} is not executable'
            assert wheel.read(info).decode().endswith(f'exec "$prefix/bin/{exe}" "$@"\n')


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_plain_install_tree(plain_venv, package):
    (dist,) = importlib.metadata.distributions(name=package, path=[_site_packages(plain_venv)])
    declared = {ep.name for ep in dist.entry_points if ep.group == 'console_scripts'}
    assert spec.REQUIRED_EXECUTABLES[package] <= declared
    assert all(spec.is_executable_file(plain_venv / 'bin' / exe) for exe in declared)
    assert spec.lib_executables(plain_venv, package) == declared
    assert (plain_venv / 'share' / 'ament_index' / 'resource_index' / 'packages' / package).is_file()
    assert (plain_venv / 'share' / package / 'package.xml').is_file()


def test_plain_install_bringup_data_files(plain_venv):
    for subdir, pattern in (('launch', '*.launch.py'), ('config', '*.yaml')):
        sources = spec.source_data_files('flm_bringup', subdir, pattern)
        installed = {p.name: p.read_bytes()
                     for p in (plain_venv / 'share' / 'flm_bringup' / subdir).glob(pattern)}
        assert installed == sources


def test_plain_install_runs_its_own_copy(plain_venv):
    python = plain_venv / 'bin' / 'python'
    where = _run([python, '-c', 'import flm_bringup, flm_plant; print(flm_bringup.__file__); '
                  'print(flm_plant.__file__)']).stdout.split()
    assert all(Path(p).is_relative_to(plain_venv) for p in where), where
    via_lib = _run([plain_venv / 'lib' / 'flm_bringup' / 'flm', *spec.SIM_ARGS])
    reference = rosutil.run_script('flm', *spec.SIM_ARGS, check=True)
    assert spec.parse_sim_json(via_lib.stdout) == json.loads(reference.stdout)


def test_plain_install_ament_index(plain_venv):
    env = spec.ament_query_env(rosutil.isolation_environ(os.environ), os.fspath(plain_venv))
    found = json.loads(_run([plain_venv / 'bin' / 'python', '-c', spec.AMENT_QUERY, *spec.PACKAGES],
                            env=env).stdout)
    for package in spec.PACKAGES:
        assert found[package]['prefix'] == os.fspath(plain_venv)
        assert found[package]['share'] == os.fspath(plain_venv / 'share' / package)
