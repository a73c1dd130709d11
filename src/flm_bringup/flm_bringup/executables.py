"""Where the node executables are: the command that starts each node of the rig, as ``ros2 run``
would find it (a venv's console scripts, an ament prefix's ``lib/<pkg>``, or ``python -m``).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

from flm_bringup import system as _system
from flm_bringup.errors import RunError
from flm_ros_common.ament_prefix import ament_prefix_path

__all__ = ['NODE_PACKAGES', 'find_executable']

#: executable -> (ament package, module whose ``main`` it runs), from :data:`flm_bringup.system.NODES`
NODE_PACKAGES = {node.executable: (node.package, node.module) for node in _system.NODES.values()}


def _is_our_script(path: Path, module: str) -> bool:
    """A console script of ours (pip writes ``from <module> import main``), not a namesake."""
    try:
        with open(path, 'rb') as stream:
            head = stream.read(4096)
    except OSError:
        return False
    return os.access(path, os.X_OK) and module.encode() in head


def find_executable(name: str) -> list[str]:
    """The command that starts node executable ``name``, as ``ros2 run`` would find it.

    Looked up, in order: the console script next to ``sys.executable`` (a venv's ``bin``, the
    path not resolved, so a symlinked interpreter still finds its venv); ``<prefix>/lib/<pkg>/name``
    for each prefix of :func:`~flm_ros_common.ament_prefix.ament_prefix_path` (this install's
    prefix, then ``AMENT_PREFIX_PATH``: colcon installs, the pip wrappers); else
    ``python -m <module>`` with this interpreter, when the module is importable (a source
    checkout on ``PYTHONPATH``).

    Parameters
    ----------
    name : str
        A key of :data:`NODE_PACKAGES`.

    Returns
    -------
    list of str
        argv prefix.

    Raises
    ------
    RunError
        If the executable is nowhere to be found.
    """
    try:
        package, module = NODE_PACKAGES[name]
    except KeyError:
        raise RunError(f'unknown node executable {name!r}; known: {", ".join(NODE_PACKAGES)}') from None
    candidate = Path(sys.executable).parent / name
    if candidate.is_file() and _is_our_script(candidate, module):
        return [os.fspath(candidate)]
    for prefix in filter(None, ament_prefix_path(os.environ).split(os.pathsep)):
        candidate = Path(prefix) / 'lib' / package / name
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return [os.fspath(candidate)]
    if importlib.util.find_spec(module) is not None:
        return [sys.executable, '-m', module]
    raise RunError(f'cannot find the {name!r} executable of {package} (not next to {sys.executable}, '
                   f'not in <prefix>/lib/{package} of AMENT_PREFIX_PATH, module {module} not '
                   'importable): install the packages (make venv, or colcon build and source it)')
