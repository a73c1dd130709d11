"""What the install trees must hold (issue 5): shared by the packaging tests."""

from __future__ import annotations

import importlib.metadata
import json
import os
import stat
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / 'src'
PACKAGES = ('flm_core', 'flm_ros_common', 'flm_description', 'flm_plant', 'flm_controller', 'flm_tools',
            'flm_bringup')

#: Executables `ros2 run` must find, per package (the issue's list; setup.py may declare more).
REQUIRED_EXECUTABLES = {
    'flm_core': set(),
    'flm_ros_common': set(),
    'flm_description': set(),
    'flm_tools': set(),
    'flm_plant': {'plant_node'},
    'flm_controller': {'csmc_node', 'ismc_node'},
    'flm_bringup': {'flm', 'recorder', 'replay', 'composed_loop', 'live_view', 'rig_starter'},
}

#: The metric names fixed by the issue; `flm sim --json` prints them.
METRICS = ('rms_error', 'max_abs_error', 'peak_voltage', 'peak_deflection', 'rms_voltage', 'chattering')

#: The one colcon command of the test and of docker/Dockerfile (`{...}`: the log/build/install bases).
COLCON_BUILD = ('--log-base', '{log}', 'build', '--base-paths', 'src', '--build-base', '{build}',
                '--install-base', '{install}')

#: Arguments of `flm sim` used to run each install's `flm` end to end (short: no ROS involved).
SIM_ARGS = ('sim', '--duration', '0.1', '--json')


def colcon_build_args(log: str, build: str, install: str) -> list[str]:
    """:data:`COLCON_BUILD` with its bases filled in."""
    return [a.format(log=log, build=build, install=install) for a in COLCON_BUILD]


def source_data_files(package: str, subdir: str, pattern: str) -> dict[str, bytes]:
    """Files ``src/<package>/<subdir>/<pattern>`` by name, with their contents."""
    return {p.name: p.read_bytes() for p in sorted((SRC / package / subdir).glob(pattern))}


def installed_console_scripts(package: str) -> set[str]:
    """Console scripts the installed distribution *package* declares (entry points)."""
    dist = importlib.metadata.distribution(package)
    return {ep.name for ep in dist.entry_points if ep.group == 'console_scripts'}


def is_executable_file(path: Path) -> bool:
    """What ``ros2 pkg executables`` accepts: a regular file with an execute bit."""
    return path.is_file() and bool(path.stat().st_mode & (stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH))


def lib_executables(prefix: Path, package: str) -> set[str]:
    """Executables in ``<prefix>/lib/<package>``, as ``ros2 pkg executables`` lists them."""
    lib = prefix / 'lib' / package
    return {p.name for p in lib.iterdir() if is_executable_file(p)} if lib.is_dir() else set()


def parse_sim_json(stdout: str) -> dict:
    """The JSON object `flm sim --json` prints, checked for the issue's metric names."""
    result = json.loads(stdout)
    missing = [m for m in METRICS if m not in result]
    assert not missing, f'flm sim --json lacks {missing}: {stdout}'
    return result


AMENT_QUERY = """
import json, sys
from ament_index_python.packages import get_package_prefix, get_package_share_directory
from ament_index_python.resources import get_resource
out = {}
for name in sys.argv[1:]:
    out[name] = {'prefix': get_package_prefix(name), 'share': get_package_share_directory(name),
                 'marker': get_resource('packages', name)[1]}
print(json.dumps(out))
"""


def ament_query_env(base: dict[str, str], ament_prefix_path: str) -> dict[str, str]:
    """*base* with AMENT_PREFIX_PATH replaced (and nothing sourced from elsewhere)."""
    env = dict(base)
    env['AMENT_PREFIX_PATH'] = ament_prefix_path
    env.pop('PYTHONPATH', None)
    return env


def venv_python() -> str:
    """This interpreter, unresolved (a venv's python must stay the venv's)."""
    return os.fspath(Path(sys.executable))
