"""The import graph of src/: dependencies point one way and no module cycle hides anywhere.

Built from the sources with :mod:`ast` (standard library only): every ``import``/``from`` statement,
at module level or inside a function body, and every ``importlib.import_module('...')`` call with a
literal name. The layers, lowest first (a module may import its own package and lower layers only)::

    flm_core <- flm_ros_common <- flm_plant, flm_controller, flm_description <- flm_tools <- flm_bringup
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / 'src'

#: package -> layer (same layer: independent, neither may import the other)
LAYERS = {
    'flm_core': 0,
    'flm_ros_common': 1,
    'flm_plant': 2,
    'flm_controller': 2,
    'flm_description': 2,
    'flm_tools': 3,
    'flm_bringup': 4,
}

#: imports that make a module a ROS one (the core has none)
ROS_ROOTS = ('rclpy', 'rosidl_runtime_py', 'launch', 'launch_ros', 'ament_index_python', 'rosbag2_py')


def _module_files() -> dict[str, Path]:
    modules = {}
    for package in LAYERS:
        root = SRC / package
        if not root.is_dir():
            continue
        for path in sorted((root / package).rglob('*.py')):
            parts = list(path.relative_to(root).with_suffix('').parts)
            if parts[-1] == '__init__':
                parts.pop()
            modules['.'.join(parts)] = path
        for path in sorted((root / 'launch').glob('*.py')):
            modules[f'{package}.launch.{path.name.split(".")[0]}'] = path
    return modules


MODULES = _module_files()


def _imports(name: str, path: Path) -> set[str]:
    """Every module name ``path`` imports (absolute, as written or resolved from relative)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == '__init__.py'
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split('.')
                base = base[:len(base) - node.level + (1 if is_package else 0)]
                module = '.'.join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ''
            found.add(module)
            # `from pkg import submodule` imports the submodule
            found.update(name for name in (f'{module}.{alias.name}' for alias in node.names)
                         if name in MODULES)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == 'import_module' and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            found.add(node.args[0].value)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr == 'import_module' and node.args
              and isinstance(node.args[0], ast.JoinedStr) and node.args[0].values
              and isinstance(node.args[0].values[0], ast.Constant)
              and str(node.args[0].values[0].value).startswith('flm_')):
            pytest.fail(f'{path}: importlib.import_module with a computed name hides an import '
                        f'from this test (line {node.lineno}); import the module by name')
    return found


def _graph() -> dict[str, set[str]]:
    graph = {}
    for name, path in MODULES.items():
        targets = set()
        for imported in _imports(name, path):
            # the longest of our modules that the imported name is, or is inside
            parts = imported.split('.')
            while parts and '.'.join(parts) not in MODULES:
                parts.pop()
            if parts and '.'.join(parts) != name:
                targets.add('.'.join(parts))
        graph[name] = targets
    return graph


GRAPH = _graph()


def test_the_sources_were_found():
    assert {'flm_core.laws', 'flm_ros_common.executor', 'flm_plant.plant_node', 'flm_tools.cli',
            'flm_bringup.runner'} <= set(MODULES)


def test_dependencies_point_one_way():
    upward = []
    for name, targets in GRAPH.items():
        layer, package = LAYERS[name.split('.')[0]], name.split('.')[0]
        for target in targets:
            other = target.split('.')[0]
            if other != package and LAYERS[other] >= layer:
                upward.append(f'{name} imports {target} ({other} is not below {package})')
    assert not upward, '\n'.join(sorted(upward))


def test_no_module_cycles():
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(node):  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(GRAPH[node]):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                cycles.append(' <-> '.join(sorted(component)))

    for node in sorted(GRAPH):
        if node not in index:
            visit(node)
    assert not cycles, 'import cycles:\n' + '\n'.join(cycles)


@pytest.mark.parametrize('name', sorted(n for n in MODULES if n.startswith('flm_core')))
def test_the_core_imports_no_ros(name):
    roots = {i.split('.')[0] for i in _imports(name, MODULES[name])}
    ros = sorted(r for r in roots if r in ROS_ROOTS or r.endswith(('_msgs', '_srvs', '_interfaces')))
    assert not ros, f'{name} imports {ros}'


def test_importing_the_whole_core_loads_no_ros():
    import subprocess
    import sys

    names = sorted(n for n in MODULES if n.startswith('flm_core'))
    code = ('import importlib, sys\n'
            f'for name in {names!r}:\n'
            '    importlib.import_module(name)\n'
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            f"{ROS_ROOTS!r} or m.split('.')[0].endswith(('_msgs', '_srvs'))))\n")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=120,
                            check=True)
    assert result.stdout.strip() == '[]', result.stdout
