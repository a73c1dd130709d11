"""The parameters of a run's nodes: the installed config files, the names and specs each node
declares, and the parameter files (``flm run --params``) read and checked against them before
anything starts (ROS silently ignores a parameter a node does not declare).
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from flm_bringup import system as _system
from flm_bringup.errors import RunError
from flm_bringup.executables import NODE_PACKAGES
from flm_core.errors import FlmParameterError, FlmUsageError

__all__ = [
    'config_file',
    'node_parameter_names',
    'node_parameter_specs',
    'flatten_parameters',
    'load_params_file',
    'check_params_file',
]

def config_file(name: str) -> Path:
    """A file of the installed ``share/flm_bringup/config`` (:func:`flm_bringup.system.config_path`).

    Raises
    ------
    RunError
        If flm_bringup is not installed or the file is not there.
    """
    try:
        return _system.config_path(name)
    except FlmUsageError as error:
        raise RunError(str(error)) from None


#: Parameters rclpy declares on every node.
_RCLPY_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})


def node_parameter_names(node: str) -> frozenset[str]:
    """Every parameter name node executable ``node`` declares (the node modules' spec tables).

    Raises
    ------
    RunError
        For a node that is not one of ours.
    """
    return frozenset(set(node_parameter_specs(node)) | _RCLPY_PARAMETERS)


def node_parameter_specs(node: str) -> dict:
    """``{name: ParameterSpec}`` of node executable ``node`` (``None`` for the recorder's, which
    validates its own).

    Raises
    ------
    RunError
        For a node that is not one of ours.
    """
    if node == 'plant_node':
        from flm_plant.plant_node import plant_node_specs
        specs = list(plant_node_specs())
    elif node in _system.NODES and _system.NODES[node].role == 'controller':
        module = importlib.import_module(NODE_PACKAGES[node][1])
        node_class = next(value for value in vars(module).values()
                          if getattr(value, 'executable', None) == node)
        specs = list(node_class.parameter_specs())
    elif node == 'observer_node':
        from flm_controller.observer_node import OBSERVER_NODE_SPECS
        from flm_core.model import PHYSICAL_SPECS
        from flm_core.observers import OBSERVER_SPECS
        specs = list(OBSERVER_SPECS + PHYSICAL_SPECS + OBSERVER_NODE_SPECS)
    elif node == 'recorder':
        from flm_tools.recorder import PARAMETERS
        return dict.fromkeys(PARAMETERS)
    else:
        raise RunError(f'unknown node {node!r}')
    return {spec.name: spec for spec in specs}


def flatten_parameters(tree: Mapping, prefix: str = '') -> dict:
    """``{'disturbance': {'enabled': True}}`` -> ``{'disturbance.enabled': True}``, as rcl does."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, name + '.'))
        else:
            flat[name] = value
    return flat


def load_params_file(path: str | os.PathLike[str]) -> dict[str, dict]:
    """Read a ROS parameter YAML: ``{section: {flat_name: value}}``.

    ``section`` is the node name as written, without a leading ``/`` (``/**`` stays ``/**``).

    Raises
    ------
    RunError
        If the file cannot be read, is not YAML, or a section lacks ``ros__parameters``.
    """
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as error:
        raise RunError(f'cannot read parameter file {path}: {error.strerror or error}') from None
    except yaml.YAMLError as error:
        where = getattr(error, 'problem_mark', None)
        line = f' (line {where.line + 1})' if where is not None else ''
        raise RunError(f'parameter file {path} is not valid YAML{line}') from None
    if not isinstance(data, Mapping):
        raise RunError(f'parameter file {path} must map node names to {{ros__parameters: ...}}')
    sections = {}
    for node, body in data.items():
        if not isinstance(body, Mapping) or not isinstance(body.get('ros__parameters'), Mapping):
            raise RunError(f'parameter file {path}: section {node!r} needs a ros__parameters: mapping')
        name = str(node)
        sections[name if name == '/**' else name.lstrip('/')] = flatten_parameters(
            body['ros__parameters'])
    return sections


def check_params_file(path: str | os.PathLike[str], nodes: Sequence[str]) -> dict[str, dict]:
    """Check that every name in a parameter file is declared by the node it is meant for.

    ROS silently ignores a parameter a node does not declare, so a misspelt gain would run with the
    default; this catches it before anything starts. Values are left to the nodes, which validate
    them at start-up (type, range, cross-parameter rules) and refuse to start on a bad one.

    Parameters
    ----------
    path : path
        The YAML file.
    nodes : sequence of str
        The node executables of the run; sections for our other nodes are allowed (one file can
        serve both controllers), ``/**`` must name parameters of at least one of ``nodes``.

    Returns
    -------
    dict
        :func:`load_params_file`'s sections.

    Raises
    ------
    RunError
        For an unknown section or parameter name.
    """
    sections = load_params_file(path)
    known = set(NODE_PACKAGES)
    specs = {}  # node -> {name: spec}, built once per node: spec tables are not cheap

    def specs_of(node):
        if node not in specs:
            specs[node] = node_parameter_specs(node)
        return specs[node]

    for section, values in sections.items():
        if section == '/**':
            targets = list(nodes)
            owner = ' or '.join(nodes)
        elif section in known:
            targets = [section]
            owner = section
        else:
            raise RunError(f'parameter file {path}: section {section!r} is not a node of this run '
                           f'(known: {", ".join(sorted(known))}, /**)')
        declared = frozenset().union(*(specs_of(n) for n in targets)) | _RCLPY_PARAMETERS
        for name, value in values.items():
            if name not in declared:
                raise RunError(f"parameter file {path}: {owner} has no parameter '{name}'")
            # rcl merges this file over config/<node>.yaml and silently keeps the first value of
            # a parameter whose type differs (`rate: fast`): check the values here.
            for node in targets:
                spec = specs_of(node).get(name)
                if spec is not None:
                    try:
                        spec.validate(value)
                    except FlmParameterError as error:
                        raise RunError(f'parameter file {path}: {node}: {error}') from None
    return sections
