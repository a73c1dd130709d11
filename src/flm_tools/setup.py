"""ament_python packaging for flm_tools.

The helpers below repeat in every package's setup.py on purpose: a release (bloom), an sdist
and tests/packaging's wheel build each build a package from its own folder alone, where a
helper shared with its siblings does not exist.

Two install worlds must give what `ros2 run` looks for, `<prefix>/lib/flm_tools/<exe>`:

* colcon (`setup.py install`/`develop`): setup.cfg sends console scripts to lib/flm_tools.
* pip (a wheel): console scripts land in bin/ only, so the wheel also carries small
  shell wrappers in lib/flm_tools that exec the bin/ script (which has the right interpreter).
* pip editable (`pip install -e`, what `make` does): setuptools' editable wheel leaves
  data_files out, so `editable_wheel` is extended to carry them (index marker,
  package.xml, lib/ wrappers, launch and config files are copied, the code is live).
"""
import os
import sys

from setuptools import find_packages, setup

package_name = 'flm_tools'
console_scripts = []


def _ament_lib_wrappers():
    """Write lib/<pkg>/<exe> wrappers for wheel builds; colcon gets real scripts there."""
    if not any(cmd in sys.argv for cmd in ('bdist_wheel', 'editable_wheel')):
        return []
    out_dir = os.path.join('build', 'ament_lib_wrappers', package_name)
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for entry in console_scripts:
        exe = entry.split('=')[0].strip()
        path = os.path.join(out_dir, exe)
        with open(path, 'w') as stream:
            stream.write(
                '#!/bin/sh\n'
                '# pip keeps console scripts in <prefix>/bin; ros2 run looks in <prefix>/lib/<pkg>.\n'
                'prefix=$(cd "$(dirname "$0")/../.." && pwd)\n'
                f'exec "$prefix/bin/{exe}" "$@"\n')
        os.chmod(path, 0o755)
        paths.append(path)
    return [(os.path.join('lib', package_name), paths)] if paths else []


def _cmdclass():
    """Make editable wheels install data_files like regular wheels do."""
    try:
        from setuptools.command.editable_wheel import editable_wheel
    except ImportError:  # setuptools < 64 has no PEP 660 editable installs to fix
        return {}

    class EditableWheelWithData(editable_wheel):
        # setuptools asks the distribution for has_data(), which does not exist (the method is
        # has_data_files), so install_data never runs for an editable wheel.
        def _run_install(self, category):
            if category == 'data' and self.distribution.has_data_files():
                self.run_command('install_data')
            else:
                super()._run_install(category)

    return {'editable_wheel': EditableWheelWithData}


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),

    ] + _ament_lib_wrappers(),
    install_requires=['setuptools', 'numpy'],
    zip_safe=True,
    maintainer='flm_ros maintainers',
    maintainer_email='flm-ros@example.com',
    description='flm_ros tools: MCAP bags, recorder, replay, analysis, figures, reports and the flm CLI.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': console_scripts,
        # the `flm` subcommands this package owns (flm_tools.cli finds them by this group)
        'flm.commands': [
            'sim = flm_tools.commands.sim',
        'sweep = flm_tools.commands.sweep',
        'tune = flm_tools.commands.tune',
        'analyze = flm_tools.commands.analyze',
        'replay = flm_tools.commands.replay',
        'param = flm_tools.commands.param',
        'modes = flm_tools.commands.modes',
        ],
    },
    cmdclass=_cmdclass(),
)
