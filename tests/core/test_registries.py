"""One registry per fact: no module of src/ writes the list of laws, or a topic's name, a second time.

The laws are :data:`flm_core.laws.LAWS`; the node executables (``flm_bringup.system``), the CLI
choices, the launch file's choices, the live view's parameter nodes, the composed loop and the table
labels derive from it. This parses every module of src/ (standard library ``ast``) and fails on a
literal tuple, list, set or dict that names two or more laws (as ``'ismc'`` or ``'ismc_node'``):
adding a law must be one entry in the registry plus its code. The topics are
:data:`flm_ros_common.interface.TOPIC_SPECS` (and the plant's services ``SERVICES``): a string
constant outside the docstrings that spells a registered name, relative or absolute, is a second
definition.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from flm_bringup import composed, system
from flm_core import laws, table3, tune_problem
from flm_tools import live_view, report

SRC = Path(__file__).resolve().parents[2] / 'src'
KINDS = set(laws.CONTROLLER_KINDS)
NAMES = KINDS | {f'{kind}_node' for kind in KINDS}


def _law_literals(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            items = node.elts
        elif isinstance(node, ast.Dict):
            items = [key for key in node.keys if key is not None]
        else:
            continue
        named = {item.value for item in items if isinstance(item, ast.Constant) and item.value in NAMES}
        if len(named) >= 2:
            found.append(f'{path.relative_to(SRC)}:{node.lineno}: {sorted(named)}')
    return found


def test_no_module_lists_the_laws_itself():
    found = [line for path in sorted(SRC.rglob('*.py')) for line in _law_literals(path)]
    assert found == [], 'a second list of the laws; derive it from flm_core.laws.LAWS:\n' + '\n'.join(found)


def test_the_scan_finds_a_literal_list(tmp_path):
    module = SRC / 'flm_core' / 'flm_core' / '_scan_probe.py'
    try:
        module.write_text("CHOICES = ('csmc', 'ismc')\nNODES = {'csmc_node': 1, 'dismc_node': 2}\n")
        assert [line.split(': ', 1)[1] for line in _law_literals(module)] == [
            "['csmc', 'ismc']", "['csmc_node', 'dismc_node']"]
    finally:
        module.unlink()


@pytest.mark.parametrize('derived', [
    system.CONTROLLERS, tune_problem.CONTROLLERS, tuple(composed.CONTROLLER_NODES),
    tuple(name.removesuffix('_node') for name in live_view.CONTROLLER_NODES),
    tuple(system.LAUNCH_ARGUMENTS['controller'][2]),
    tuple(name.removesuffix('_node') for name, node in system.NODES.items() if node.role == 'controller'),
], ids=['system', 'tune', 'composed', 'live_view', 'launch', 'nodes'])
def test_every_list_of_laws_is_the_registry(derived):
    assert tuple(derived) == laws.CONTROLLER_KINDS


def test_labels_come_from_the_registry():
    assert report.CONTROLLER_LABELS is laws.CONTROLLER_LABELS
    assert table3.CONTROLLER_LABELS is laws.CONTROLLER_LABELS
    assert laws.CONTROLLER_LABELS == {'csmc': 'C-SMC', 'ismc': 'I-SMC', 'dcsmc': 'D-CSMC', 'dismc': 'D-ISMC'}
    assert all(composed.CONTROLLER_NODES[kind].kind == kind for kind in laws.CONTROLLER_KINDS)


def _topic_literals(path: Path, names: set[str], source: str | None = None) -> list[str]:
    tree = ast.parse(path.read_text() if source is None else source, filename=str(path))
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr)
                  and isinstance(node.body[0].value, ast.Constant)}
    return [f'{path.relative_to(SRC)}:{node.lineno}: {node.value!r}' for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and id(node) not in docstrings and node.value in names]


def test_no_module_spells_a_registered_topic_or_service_name():
    from flm_ros_common import interface

    names = {spec.name for spec in interface.TOPIC_SPECS.values()} | set(interface.SERVICES.values())
    names |= {'/' + name.lstrip('/') for name in names}
    home = SRC / 'flm_ros_common' / 'flm_ros_common' / 'interface.py'
    # Launch files are loaded by launch, not imported: tests/system/test_launch_*.py compare what
    # they spell with the registry.
    found = [hit for path in sorted(SRC.rglob('*.py')) if path != home and path.parent.name != 'launch'
             for hit in _topic_literals(path, names)]
    assert not found, 'topic names written outside flm_ros_common.interface:\n' + '\n'.join(found)
    # The check sees what it looks for: a module that spells one, relative or absolute, and not
    # in a docstring.
    probe = '"""flm/joint_states in a docstring."""\nA = \'flm/joint_states\'\nB = \'/flm/pause\'\n'
    assert len(_topic_literals(home, names, source=probe)) == 2
