"""package.xml, setup.cfg and setup.py are what colcon, rosdep and `ros2 run` expect.

A package.xml that does not parse makes colcon treat the package as plain Python, and `ros2 run`
then cannot find it; an import without its exec_depend breaks on a machine that installed the
package with rosdep. Both are checked here.
"""

from __future__ import annotations

import ast
import configparser
import sys
from pathlib import Path

import packaging_spec as spec
import pytest

catkin_pkg = pytest.importorskip('catkin_pkg.package', reason='catkin_pkg comes with colcon-ros '
                                 '(requirements-dev.txt)')

#: rosdep keys of the third-party Python modules our packages import.
THIRD_PARTY_KEYS = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'matplotlib': 'python3-matplotlib',
    'yaml': 'python3-yaml',
    'mcap': 'python3-mcap',
    'mcap_ros2': 'python3-mcap-ros2-support-pip',
    'zstandard': 'python3-zstandard',
    'lz4': 'python3-lz4',
    'foxglove': 'python3-foxglove-sdk-pip',
    # flm tune: pymoo has no system package, rosdep's pip key; Dask and tqdm have
    'pymoo': 'python3-pymoo-pip',
    'dask': 'python3-dask',
    'tqdm': 'python3-tqdm',
}
#: ROS packages that are not in the venv's ament index (no PyPI wheel) but may be imported.
ROS_PACKAGES_OUTSIDE_VENV = {'launch', 'launch_ros', 'launch_testing', 'launch_testing_ros'}


def _manifest(package):
    return catkin_pkg.parse_package(spec.SRC / package / 'package.xml')


def _catches_import_error(handler):
    names = handler.type.elts if isinstance(handler.type, ast.Tuple) else [handler.type]
    return handler.type is None or any(getattr(n, 'id', None) in ('ImportError', 'ModuleNotFoundError')
                                       for n in names)


def _imports(path):
    """Top-level names of the absolute imports in *path*, except optional ones (try/except ImportError)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    optional = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(_catches_import_error(h) for h in node.handlers):
            for stmt in node.body:
                optional.update(id(n) for n in ast.walk(stmt))
    found = set()
    for node in ast.walk(tree):
        if id(node) in optional:
            continue
        if isinstance(node, ast.Import):
            found.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.add(node.module.split('.')[0])
    return found


def _package_sources(package):
    root = spec.SRC / package
    files = [p for p in (root / package).rglob('*.py') if 'build' not in p.relative_to(root).parts]
    return files + sorted((root / 'launch').glob('*.py'))


def _ros_package_names():
    index = Path(sys.prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages'
    return {p.name for p in index.iterdir()} if index.is_dir() else set()


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_package_xml_is_format_3_ament_python(package):
    manifest = _manifest(package)
    manifest.validate()  # raises InvalidPackage: names, versions, maintainer e-mails, licenses
    assert manifest.package_format == 3
    assert manifest.name == package
    assert [e.content for e in manifest.exports if e.tagname == 'build_type'] == ['ament_python']
    assert manifest.exec_depends, 'no exec_depend at all'
    assert all(m.email and '@' in m.email for m in manifest.maintainers)


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_versions_agree(package):
    setup_py = (spec.SRC / package / 'setup.py').read_text()
    assert f"version='{_manifest(package).version}'" in setup_py


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_every_import_has_an_exec_depend(package):
    stdlib = set(sys.stdlib_module_names)
    ros = _ros_package_names() | ROS_PACKAGES_OUTSIDE_VENV | set(spec.PACKAGES)
    declared = {d.name for d in _manifest(package).exec_depends}
    missing, unknown = {}, {}
    for path in _package_sources(package):
        for name in _imports(path) - stdlib - {package, '__future__'}:
            key = name if name in ros else THIRD_PARTY_KEYS.get(name)
            where = path.relative_to(spec.SRC).as_posix()
            if key is None:
                unknown.setdefault(name, where)
            elif key not in declared:
                missing.setdefault(key, where)
    assert not unknown, f'imports with no known package key (add them to THIRD_PARTY_KEYS): {unknown}'
    assert not missing, f'src/{package}/package.xml lacks <exec_depend> for (first import): {missing}'


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_setup_cfg_sends_scripts_to_lib(package):
    config = configparser.ConfigParser()
    config.read(spec.SRC / package / 'setup.cfg')
    # underscores: setuptools rejects the old dashed spellings (script-dir)
    assert config['develop']['script_dir'] == f'$base/lib/{package}'
    assert config['install']['install_scripts'] == f'$base/lib/{package}'


@pytest.mark.parametrize('package', spec.PACKAGES)
def test_resource_marker_exists(package):
    assert (spec.SRC / package / 'resource' / package).is_file()
