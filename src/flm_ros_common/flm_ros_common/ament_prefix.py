"""Where the ament index is: ``AMENT_PREFIX_PATH``, with the prefix these packages live in.

``ament_index_python`` (the config files of ``flm run``, the URDF of the recorder's scene, the
message definitions of a bag) searches only the prefixes of ``AMENT_PREFIX_PATH`` and raises
``OSError`` when it is unset. A sourced ROS install sets it; a pip install does not: the ROS
wheels and our packages keep their index in the interpreter's prefix (a venv's root), and
``.venv/bin/flm`` run without ``make`` had no index at all.

:func:`use_installed_prefix` therefore puts the prefix these packages are installed in first on
``AMENT_PREFIX_PATH`` when it is not on it already, and keeps whatever was set: a sourced
overlay's prefixes are still searched, in their order, after ours. An installed prefix is one
that holds ``share/ament_index/resource_index/packages/flm_ros_common`` (the marker every
install writes): the interpreter's prefix (a venv, a system Python) or the prefix of this
module's ``site-packages`` (``pip install --user`` or ``--prefix``). Every executable applies it
before it reads the index: :func:`flm_ros_common.startup.init_ros` for the nodes, the recorder,
replay and live_view, ``flm_tools.cli.main`` for ``flm``, and the launcher's children get the
same value in the environment it gives them.

No rclpy here, so ``flm sim`` can call it without loading ROS.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, MutableMapping
from pathlib import Path

__all__ = ['ENV_VAR', 'MARKER_DIR', 'PACKAGE', 'ament_prefix_path', 'installed_prefixes',
           'use_installed_prefix']

#: The variable ament_index_python (and ament_index_cpp, ros2cli) reads.
ENV_VAR = 'AMENT_PREFIX_PATH'
#: The folder of a prefix where each installed package leaves its marker file.
MARKER_DIR = Path('share', 'ament_index', 'resource_index', 'packages')
#: The package whose marker says "our packages are installed here".
PACKAGE = 'flm_ros_common'


def _site_packages_prefix(module_file: Path) -> Path | None:
    """``<prefix>`` of ``<prefix>/lib/pythonX.Y/site-packages/flm_ros_common/<module>``, else None."""
    site = module_file.parent.parent
    if site.name not in ('site-packages', 'dist-packages') or not site.parent.name.startswith('python'):
        return None
    return site.parent.parent.parent


def installed_prefixes(candidates: tuple[str | os.PathLike, ...] | None = None,
                       package: str = PACKAGE) -> list[str]:
    """The prefixes among *candidates* that hold *package*'s ament index marker.

    Parameters
    ----------
    candidates : tuple of path-like, optional
        Default: ``sys.prefix``, then the prefix of this module's ``site-packages`` (if it is in
        one; an editable install's sources are not, and their index is in ``sys.prefix``).
    package : str
        The package whose marker is looked for.

    Returns
    -------
    list of str
        Absolute paths, in the order of *candidates*, each once; empty if none holds the marker.
    """
    if candidates is None:
        own = _site_packages_prefix(Path(__file__).resolve())
        candidates = (sys.prefix,) if own is None else (sys.prefix, own)
    found: list[str] = []
    for candidate in candidates:
        prefix = os.path.abspath(os.fspath(candidate))
        if prefix not in found and (Path(prefix) / MARKER_DIR / package).is_file():
            found.append(prefix)
    return found


def ament_prefix_path(environ: Mapping[str, str], prefixes: list[str] | None = None) -> str:
    """The value of ``AMENT_PREFIX_PATH`` to use: *environ*'s, with *prefixes* first if missing.

    Parameters
    ----------
    environ : mapping
        The environment (read only here).
    prefixes : list of str, optional
        Default :func:`installed_prefixes`.

    Returns
    -------
    str
        *environ*'s entries in their order (empty ones dropped) after the prefixes that are not
        among them; *environ*'s value itself when every prefix is already there.
    """
    prefixes = installed_prefixes() if prefixes is None else prefixes
    existing = [part for part in environ.get(ENV_VAR, '').split(os.pathsep) if part]
    present = {os.path.abspath(part) for part in existing}
    missing = [prefix for prefix in prefixes if os.path.abspath(prefix) not in present]
    return os.pathsep.join([*missing, *existing])


def use_installed_prefix(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """Set :func:`ament_prefix_path` in *environ* (default ``os.environ``); before the index is read.

    Returns
    -------
    dict
        ``{ENV_VAR: value}`` if it changed, else empty.
    """
    target = os.environ if environ is None else environ
    value = ament_prefix_path(target)
    if not value or value == target.get(ENV_VAR):
        return {}
    target[ENV_VAR] = value
    return {ENV_VAR: value}
