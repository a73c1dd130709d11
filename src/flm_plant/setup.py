"""ament_python packaging for flm_plant.

Two install worlds must give what `ros2 run` looks for, `<prefix>/lib/flm_plant/<exe>`:

* colcon (`setup.py install`/`develop`): setup.cfg sends console scripts to lib/flm_plant.
* pip (a wheel): console scripts land in bin/ only, so the wheel also carries small
  shell wrappers in lib/flm_plant that exec the bin/ script (which has the right interpreter).
"""
import os
import sys

from setuptools import find_packages, setup

package_name = 'flm_plant'
console_scripts = ['plant_node = flm_plant.plant_node:main']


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
    description='Simulated rotary flexible link plant and its ROS 2 node.',
    license='Apache-2.0',
    entry_points={'console_scripts': console_scripts},
)
