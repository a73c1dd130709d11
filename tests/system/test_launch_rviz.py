"""rviz:=true (issue 16): flm.launch.py includes flm_description's view.launch.py, read from the AST.

launch/launch_ros are not installable from PyPI here, so, as tests/system/test_launch_file.py does,
these checks parse the files: the argument is declared with a default and a description, both
viewer nodes are conditional on it, they are only built when their packages are installed, and the
files they name exist. Where launch_ros is importable the description is also built for real.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / 'src'
VIEW = SRC / 'flm_description' / 'launch' / 'view.launch.py'
FLM = SRC / 'flm_bringup' / 'launch' / 'flm.launch.py'


def _tree(path):
    return ast.parse(path.read_text(), filename=str(path))


def _calls(tree, name):
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, 'id', getattr(n.func, 'attr', None)) == name]


def _keyword(call, name):
    return next((k.value for k in call.keywords if k.arg == name), None)


def test_rviz_argument_is_declared():
    declared = [c for c in _calls(_tree(VIEW), 'DeclareLaunchArgument')
                if c.args and ast.literal_eval(c.args[0]) == 'rviz']
    assert len(declared) == 1
    call = declared[0]
    assert ast.literal_eval(_keyword(call, 'default_value')) == 'false'
    assert ast.literal_eval(_keyword(call, 'choices')) == ['true', 'false']
    description = ''.join(ast.literal_eval(_keyword(call, 'description')))
    assert 'robot_state_publisher' in description and 'rviz2' in description


def test_viewer_nodes_are_conditional_on_rviz_and_on_their_packages():
    tree = _tree(VIEW)
    nodes = _calls(tree, 'Node')
    packages = sorted(ast.literal_eval(_keyword(n, 'package')) for n in nodes)
    assert packages == ['robot_state_publisher', 'rviz2']
    for node in nodes:
        assert ast.unparse(_keyword(node, 'condition')) == "IfCondition(LaunchConfiguration('rviz'))"
    # Built only where both packages exist: the function that makes them returns early otherwise.
    viewers = next(n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == '_viewers')
    first = viewers.body[0]
    assert ast.unparse(first) == "missing = [package for package in VIEWERS if not _installed(package)]"
    assert isinstance(viewers.body[1], ast.If) and isinstance(viewers.body[1].body[0], ast.Return)
    assert ast.literal_eval(next(n.value for n in tree.body if isinstance(n, ast.Assign)
                                 and n.targets[0].id == 'VIEWERS')) == ('robot_state_publisher', 'rviz2')
    # The description, the remap onto our joint states and the shipped RViz config.
    rsp = next(n for n in nodes if ast.literal_eval(_keyword(n, 'package')) == 'robot_state_publisher')
    from flm_ros_common.interface import TOPICS  # the registry's name, spelled in the launch file

    assert ast.literal_eval(_keyword(rsp, 'remappings')) == [('joint_states', TOPICS['joint_states'])]
    assert "'robot_description'" in ast.unparse(_keyword(rsp, 'parameters'))
    source = VIEW.read_text()
    assert "/urdf/flm.urdf'" in source and (SRC / 'flm_description' / 'urdf' / 'flm.urdf').is_file()
    rviz = next(n for n in nodes if ast.literal_eval(_keyword(n, 'package')) == 'rviz2')
    assert ast.unparse(_keyword(rviz, 'arguments')) == (
        "['-d', PathJoinSubstitution([FindPackageShare('flm_description'), 'rviz', 'flm.rviz'])]")
    assert (SRC / 'flm_description' / 'rviz' / 'flm.rviz').is_file()


def test_flm_launch_includes_the_view():
    tree = _tree(FLM)
    includes = _calls(tree, 'IncludeLaunchDescription')
    assert len(includes) == 1
    assert ast.unparse(includes[0].args[0]) == (
        "PythonLaunchDescriptionSource(PathJoinSubstitution([FindPackageShare('flm_description'), "
        "'launch', 'view.launch.py']))")
    generate = next(n for n in tree.body if isinstance(n, ast.FunctionDef)
                    and n.name == 'generate_launch_description')
    assert '_robot_view()' in ast.unparse(generate)


@pytest.mark.skipif(importlib.util.find_spec('launch_ros') is None,
                    reason='launch_ros is not importable here (not on PyPI); the AST checks above cover '
                           'the file')
def test_view_description_builds_with_launch_ros():
    from launch.actions import DeclareLaunchArgument

    spec = importlib.util.spec_from_file_location('flm_view_launch', VIEW)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    declared = [a for a in module.generate_launch_description().entities
                if isinstance(a, DeclareLaunchArgument)]
    assert [a.name for a in declared] == ['rviz']
    assert ''.join(s.text for s in declared[0].default_value) == 'false'
