"""flm_ros_common.ament_prefix: the ament index of this install, whether AMENT_PREFIX_PATH is set or not.

Pure: the decision on prefixes made in tmp_path and on environment mappings. The console scripts
run without the variable in tests/system/test_ros_environment.py.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from flm_ros_common import ament_prefix
from flm_ros_common.ament_prefix import (
    ENV_VAR,
    MARKER_DIR,
    PACKAGE,
    ament_prefix_path,
    installed_prefixes,
    use_installed_prefix,
)


def _prefix(root: Path, *packages: str) -> str:
    """A prefix holding the ament index markers of *packages*."""
    (root / MARKER_DIR).mkdir(parents=True)
    for package in packages:
        (root / MARKER_DIR / package).write_text('')
    return str(root)


def test_the_venv_of_this_suite_is_an_installed_prefix():
    assert installed_prefixes() == [os.path.abspath(sys.prefix)]
    assert (Path(sys.prefix) / MARKER_DIR / PACKAGE).is_file()


def test_only_prefixes_with_our_marker_count(tmp_path):
    ours = _prefix(tmp_path / 'ours', PACKAGE)
    other = _prefix(tmp_path / 'other', 'rclpy')  # a ROS prefix without our packages
    assert installed_prefixes((other, ours, tmp_path / 'missing', ours)) == [ours]
    assert installed_prefixes((other,)) == []


@pytest.mark.parametrize(('parts', 'expected'), [
    (('lib', 'python3.11', 'site-packages', PACKAGE, 'ament_prefix.py'), ''),
    (('local', 'lib', 'python3.12', 'dist-packages', PACKAGE, 'ament_prefix.py'), 'local'),
    (('src', PACKAGE, PACKAGE, 'ament_prefix.py'), None),  # an editable install's sources
], ids=['site-packages', 'dist-packages', 'editable'])
def test_the_prefix_of_the_modules_site_packages(tmp_path, parts, expected):
    found = ament_prefix._site_packages_prefix(tmp_path.joinpath(*parts))
    assert found == (None if expected is None else tmp_path / expected)


def test_unset_or_empty_gives_our_prefix(tmp_path):
    ours = _prefix(tmp_path / 'venv', PACKAGE)
    assert ament_prefix_path({}, [ours]) == ours
    assert ament_prefix_path({ENV_VAR: ''}, [ours]) == ours
    assert ament_prefix_path({ENV_VAR: os.pathsep}, [ours]) == ours


def test_a_sourced_install_is_kept_in_its_order_after_our_prefix(tmp_path):
    ours = str(tmp_path / 'venv')
    sourced = os.pathsep.join(['/opt/ros/jazzy', str(tmp_path / 'ws' / 'install')])
    assert ament_prefix_path({ENV_VAR: sourced}, [ours]) == os.pathsep.join([ours, sourced])
    # ours already on it, wherever: nothing moves (an overlay sourced before us stays first)
    overlay = os.pathsep.join(['/fake/prefix', ours, '/opt/ros/jazzy'])
    assert ament_prefix_path({ENV_VAR: overlay}, [ours]) == overlay
    assert ament_prefix_path({ENV_VAR: overlay.replace(ours, ours + os.sep)}, [ours]) \
        == overlay.replace(ours, ours + os.sep)  # the same folder spelled with a trailing slash
    # not installed anywhere (a source checkout on PYTHONPATH): the variable as it is
    assert ament_prefix_path({ENV_VAR: sourced}, []) == sourced
    assert ament_prefix_path({}, []) == ''


def test_use_installed_prefix_sets_what_it_reports(monkeypatch, tmp_path):
    ours = _prefix(tmp_path / 'venv', PACKAGE)
    monkeypatch.setattr(sys, 'prefix', ours)
    environ = {'HOME': '/root'}
    assert use_installed_prefix(environ) == {ENV_VAR: ours}
    assert environ == {'HOME': '/root', ENV_VAR: ours}
    # a second call (flm, then a node of the same process) changes nothing
    assert use_installed_prefix(environ) == {}
    # nothing installed: the variable stays unset rather than empty
    monkeypatch.setattr(sys, 'prefix', str(tmp_path / 'elsewhere'))
    bare = {}
    assert use_installed_prefix(bare) == {} and bare == {}
