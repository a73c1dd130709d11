"""The robot description (issue 16): a valid URDF by a maintained parser, Table 1's numbers, a link
that bends by alpha, and the view files that go with it (RViz config, Foxglove layout).

``yourdfpy`` (requirements-dev.txt) parses and validates the URDF and computes its own forward
kinematics, against which :mod:`flm_tools.live_scene` (what the live view draws with) is checked.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
import yourdfpy

from flm_core.beam import beam_link_model, link_deflection
from flm_core.model import PHYSICAL_SPECS, FlexibleLinkParameters
from flm_tools.live_picture import _link_outline
from flm_tools.live_scene import RobotDescription, ShapeHistory, beam_bend_angles, quaternion_from_matrix

DESCRIPTION = Path(__file__).resolve().parents[2] / 'src' / 'flm_description'
URDF = DESCRIPTION / 'urdf' / 'flm.urdf'
TABLE_1 = {spec.name: spec.default for spec in PHYSICAL_SPECS}
SEGMENTS = [f'link_segment_{k}' for k in range(1, 5)]


@pytest.fixture(scope='module')
def robot():
    return yourdfpy.URDF.load(str(URDF), load_meshes=False, build_collision_scene_graph=False)


@pytest.fixture(scope='module')
def ours():
    return RobotDescription.from_file(URDF)


def test_urdf_is_valid_and_names_the_joint_states_joints(robot, ours):
    assert robot.validate()
    assert robot.base_link == ours.root == 'base_link'
    # The joints a JointState must give are exactly flm/joint_states' names (flm_ros_common.interface).
    assert robot.actuated_joint_names == ours.actuated_joints == ['hub', 'link']
    assert robot.joint_map['hub'].type == 'continuous'
    assert robot.joint_map['link'].type == 'revolute'
    mimics = {name: (j.mimic.joint, j.mimic.multiplier) for name, j in robot.joint_map.items() if j.mimic}
    assert mimics == {'link_bend_1': ('link', 0.34375), 'link_bend_2': ('link', 0.5625),
                      'link_bend_3': ('link', 0.375), 'link_bend_4': ('link', 0.1875)}
    assert 'strain_gauge' in robot.link_map and robot.link_map['strain_gauge'].visuals


def test_table_1_length_masses_and_inertia(robot):
    length = TABLE_1['link_length']
    segments = [robot.link_map[name] for name in SEGMENTS]
    assert sum(s.visuals[0].geometry.box.size[0] for s in segments) == pytest.approx(length, rel=1e-12)
    assert sum(s.inertial.mass for s in segments) == pytest.approx(TABLE_1['link_mass'], rel=1e-12)
    robot.update_cfg({'hub': 0.0, 'link': 0.0})
    tip = robot.get_transform('link_tip', 'link_chord')[:3, 3]
    np.testing.assert_allclose(tip, [length, 0.0, 0.0], atol=1e-15)
    # The segments' inertia about the hub axis is a uniform rod's, m l^2 / 3: Table 1's J_link.
    j_link = 0.0
    for segment in segments:
        pose = robot.get_transform(segment.name, 'hub_link')
        com = (pose @ np.append(segment.inertial.origin[:3, 3], 1.0))[:2]
        j_link += segment.inertial.inertia[2, 2] + segment.inertial.mass * float(com @ com)
    assert j_link == pytest.approx(TABLE_1['link_mass'] * length ** 2 / 3, rel=1e-3)
    assert j_link == pytest.approx(TABLE_1['j_link'], rel=0.01)
    assert robot.link_map['hub_link'].inertial.inertia[2, 2] == TABLE_1['j_eq']


@pytest.mark.parametrize('alpha', [-0.12, -0.01, 0.003, 0.05, 0.12])
def test_link_bends_on_the_cantilever_shape_and_ends_on_the_chord(robot, alpha):
    length = TABLE_1['link_length']
    robot.update_cfg({'hub': 0.7, 'link': alpha})
    hub = robot.get_transform('hub_link', 'base_link')
    to_hub = np.linalg.inv(hub)
    ends = []
    for name in SEGMENTS:
        end = robot.get_transform(name, 'base_link') @ np.array([length / 4, 0.0, 0.0, 1.0])
        ends.append((to_hub @ end)[:2])
    for k, (_, y) in enumerate(ends, start=1):
        xi = k / 4
        # w(x) = l alpha (3 xi^2 - xi^3) / 2: the clamped cantilever under a tip load, to first order.
        assert y == pytest.approx(length * alpha * (3 * xi ** 2 - xi ** 3) / 2, abs=2 * length * alpha ** 2)
    tip = ends[-1]
    assert math.atan2(tip[1], tip[0]) == pytest.approx(alpha, abs=abs(alpha) ** 2)
    chord = robot.get_transform('link_chord', 'hub_link')
    assert math.atan2(chord[1, 0], chord[0, 0]) == pytest.approx(alpha, abs=1e-15)


def test_quaternion_from_matrix_matches_scipy_to_the_last_bits():
    rotation = pytest.importorskip('scipy.spatial.transform').Rotation
    rng = np.random.default_rng(3)
    turns = list(rotation.random(300, random_state=7))
    # about one axis (the rig's joints), and near half turns, where a branch must take over
    turns += [rotation.from_rotvec(axis * angle) for axis in np.eye(3) for angle in rng.uniform(-7, 7, 30)]
    turns += [rotation.from_rotvec(axis * math.pi * f) for axis in np.eye(3) for f in (0.999, 1.0, -1.0)]
    for turn in turns:
        expected = turn.as_quat()
        expected = -expected if expected[3] < 0 else expected
        ours_q = np.array(quaternion_from_matrix(turn.as_matrix()))
        assert np.abs(ours_q - expected).max() <= 1e-15 or np.abs(ours_q + expected).max() <= 1e-15
    # An exact zero stays one (four square roots gave 7e-9 for it).
    assert quaternion_from_matrix(rotation.from_rotvec([0.0, 0.0, 0.3]).as_matrix())[:2] == (0.0, 0.0)


def test_live_scene_kinematics_match_yourdfpy(robot, ours):
    rng = np.random.default_rng(16)
    for theta, alpha in rng.uniform(-3.0, 3.0, size=(20, 2)) * [1.0, 0.1]:
        robot.update_cfg({'hub': theta, 'link': alpha})
        poses = ours.link_poses({'hub': theta, 'link': alpha})
        assert set(poses) == set(robot.link_map)
        for link, pose in poses.items():
            np.testing.assert_allclose(pose, robot.get_transform(link, 'base_link'), atol=1e-14)
        # The per-joint transforms (what the scene sends) compose to the same poses.
        composed = {ours.root: np.eye(4)}
        for joint, xyz, (x, y, z, w) in ours.joint_transforms({'hub': theta, 'link': alpha}):
            rotation = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            local = np.eye(4)
            local[:3, :3], local[:3, 3] = rotation, xyz
            composed[joint.child] = composed[joint.parent] @ local
        for link, pose in composed.items():
            np.testing.assert_allclose(pose, poses[link], atol=1e-14)


def _segment_ends(ours, positions, link_shape):
    """The segments' far ends in the hub's frame (x, y), root to tip."""
    poses = ours.link_poses(positions, link_shape)
    to_hub = np.linalg.inv(poses['hub_link'])
    length = TABLE_1['link_length']
    return np.array([(to_hub @ poses[name] @ np.array([length / 4, 0.0, 0.0, 1.0]))[:2]
                     for name in SEGMENTS])


def test_bend_chain_is_the_four_segments_along_the_link(ours):
    names, x = ours.bend_chain()
    assert names == [f'link_bend_{k}' for k in range(1, 5)]
    np.testing.assert_allclose(x, np.linspace(0.0, TABLE_1['link_length'], 5), atol=1e-15)


@pytest.mark.parametrize('theta', [0.0, 0.7, -2.5])
def test_beam_with_mode_2_draws_a_curve_with_an_inflection_ending_l_alpha_off_the_chord(ours, theta):
    length = TABLE_1['link_length']
    q = [0.0, 0.01]
    alpha = sum(q)
    turns = beam_bend_angles(ours, q)
    # mode 2 bends the link one way near the hub and the other way further out: an inflection
    signs = np.sign([turns[f'link_bend_{k}'] for k in range(1, 5)])
    assert signs[0] == -1.0 and signs[-1] == 1.0
    ends = _segment_ends(ours, {'hub': theta, 'link': alpha}, q)
    # every segment end is the beam's deflection across the link; the tip is L alpha off the hub's
    # undeflected line, where the gauge's chord ends
    w, _ = link_deflection(np.linspace(0.0, length, 5)[1:], q, length)
    np.testing.assert_allclose(ends[:, 1], w, atol=1e-15)
    assert ends[-1, 1] == pytest.approx(length * alpha, abs=1e-15)
    assert ends[-1, 0] == pytest.approx(length, abs=length * 0.03 ** 2)
    assert np.any(ends[:, 1] < 0.0)                      # the curve crosses the undeflected line
    # in the base frame the drawing turned with the hub by theta
    poses = ours.link_poses({'hub': theta, 'link': alpha}, q)
    tip = poses['link_segment_4'] @ np.array([length / 4, 0.0, 0.0, 1.0])
    chord_tip = poses['link_tip'][:3, 3]
    assert np.hypot(*(tip[:2] - chord_tip[:2])) <= length * 0.03 ** 2
    assert math.atan2(tip[1], tip[0]) == pytest.approx(theta + alpha, abs=1e-3)


def test_beam_in_its_static_shape_draws_as_the_lumped_link(ours):
    # The lift's modal coordinates are the static tip-load shape, the curve the URDF's mimic
    # multipliers place the segments on: the two drawings agree to the truncation and O(alpha^2).
    alpha = 0.05
    lift = beam_link_model(FlexibleLinkParameters(), 5).lift
    q = alpha * lift[1:6, 1]
    beam = _segment_ends(ours, {'hub': 0.3, 'link': alpha}, q)
    lumped = _segment_ends(ours, {'hub': 0.3, 'link': alpha}, None)
    np.testing.assert_allclose(beam, lumped, atol=2 * TABLE_1['link_length'] * alpha ** 2)
    assert beam[-1, 1] == pytest.approx(TABLE_1['link_length'] * alpha, abs=1e-15)


def test_beam_scene_transforms_compose_to_the_beam_poses(ours):
    q = [0.004, -0.006, 0.003]
    positions = {'hub': -0.9, 'link': sum(q)}
    poses = ours.link_poses(positions, q)
    composed = {ours.root: np.eye(4)}
    for joint, xyz, xyzw in ours.joint_transforms(positions, q):
        local = np.eye(4)
        local[:3, :3] = _rotation(xyzw)
        local[:3, 3] = xyz
        composed[joint.child] = composed[joint.parent] @ local
    for link, pose in composed.items():
        np.testing.assert_allclose(pose, poses[link], atol=1e-14)
    # the lumped drawing is untouched by the beam's code path
    for link, pose in ours.link_poses(positions).items():
        np.testing.assert_array_equal(pose, ours.link_poses(positions, None)[link])


def _rotation(xyzw):
    x, y, z, w = xyzw
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_a_description_without_bend_joints_cannot_draw_a_beam():
    text = ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute">'
            '<parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint></robot>')
    with pytest.raises(ValueError, match='no mimic joints'):
        beam_bend_angles(RobotDescription.from_string(text), [0.01])


def test_picture_outline_ends_at_the_chord_tip(ours):
    length = TABLE_1['link_length']
    for theta, alpha in ((0.0, 0.0), (0.6, 0.05), (-1.2, -0.1)):
        points = _link_outline(ours, theta, alpha)
        np.testing.assert_allclose(points[0], [0.0, 0.0], atol=1e-15)
        tip = length * np.array([math.cos(theta + alpha), math.sin(theta + alpha)])
        assert np.linalg.norm(points[-1] - tip) <= length * alpha ** 2
        bent = _link_outline(ours, theta, alpha, frame='hub_link')
        assert math.atan2(bent[-1][1], bent[-1][0]) == pytest.approx(alpha, abs=alpha ** 2)


def test_visuals_read_with_their_colours(ours):
    shapes = {(v.link, v.shape) for v in ours.visuals}
    assert shapes == {('base_link', 'box'), ('hub_link', 'cylinder'), ('strain_gauge', 'box'),
                      *((name, 'box') for name in SEGMENTS)}
    assert all(len(v.rgba) == 4 and v.rgba[3] == 1.0 for v in ours.visuals)


@pytest.mark.parametrize(('text', 'message'), [
    ('<robot name="r"><link name="a"/><link name="b"/></robot>', 'expected one root link'),
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="prismatic"><parent link="a"/>'
     '<child link="b"/></joint></robot>', "type 'prismatic' is not drawn"),
    ('<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/>'
     '<child link="b"/><mimic joint="k"/></joint></robot>', "mimics 'k'"),
    ('<urdf/>', 'not <robot>'),
], ids=['two-roots', 'prismatic', 'mimic-unknown', 'not-robot'])
def test_unusable_descriptions_are_refused_with_a_reason(text, message):
    with pytest.raises(ValueError, match=message):
        RobotDescription.from_string(text)


def test_rviz_config_shows_the_model_from_base_link():
    config = yaml.safe_load((DESCRIPTION / 'rviz' / 'flm.rviz').read_text())
    manager = config['Visualization Manager']
    assert manager['Global Options']['Fixed Frame'] == 'base_link'
    model = next(d for d in manager['Displays'] if d['Class'] == 'rviz_default_plugins/RobotModel')
    assert model['Description Topic']['Value'] == '/robot_description'
    assert model['Description Topic']['Durability Policy'] == 'Transient Local'


def test_foxglove_layout_has_the_issue_panels_on_served_topics():
    pytest.importorskip('rclpy')
    from flm_tools.live_view import SCENE_TOPIC, TRANSFORMS_TOPIC, served_topics
    from flm_tools.scene_markers import SCENE_TOPIC as BAG_SCENE_TOPIC

    layout = json.loads((DESCRIPTION / 'foxglove' / 'flm_layout.json').read_text())
    panels = layout['configById']
    kinds = {key.split('!')[0] for key in panels}
    assert {'3D', 'Plot', 'Parameters', 'DiagnosticSummary'} <= kinds

    def placed(node):
        return {node} if isinstance(node, str) else placed(node['first']) | placed(node['second'])

    assert placed(layout['layout']) == set(panels)
    topics = set(served_topics('/')) | {'/' + SCENE_TOPIC, '/' + TRANSFORMS_TOPIC}
    # live: the live view's scene; on a bag: the recorder's drawing of the rig
    assert set(panels['3D!rig']['topics']) == {'/' + SCENE_TOPIC, '/' + TRANSFORMS_TOPIC,
                                               '/' + BAG_SCENE_TOPIC}
    assert panels['3D!rig']['followTf'] == 'base_link'
    plotted = {p['value'] for key, panel in panels.items() if key.startswith('Plot!') for p in panel['paths']}
    # theta and y_d, the error, alpha, commanded and applied voltage (interface: positions by name).
    assert plotted == {'/flm/joint_states.position[0]', '/flm/reference.position[0]',
                       '/flm/controller_state.position[0]', '/flm/joint_states.position[1]',
                       '/flm/measured_joint_states.position[1]', '/flm/voltage_command.effort[0]',
                       '/flm/joint_states.effort[0]'}
    assert {path.split('.')[0] for path in plotted} <= topics
    assert panels['DiagnosticSummary!diag']['topicToRender'] in topics
    from flm_ros_common.interface import CONTROLLER_STATE_NAMES, JOINT_NAMES, REFERENCE_NAMES

    assert (JOINT_NAMES[0], REFERENCE_NAMES[0], CONTROLLER_STATE_NAMES[0]) == ('hub', 'y_d', 'error')


def test_installed_share_matches_the_source():
    ament = pytest.importorskip('ament_index_python.packages')
    try:
        share = Path(ament.get_package_share_directory('flm_description'))
    except ament.PackageNotFoundError:
        pytest.skip('flm_description is not installed (make venv)')
    for sub in ('urdf/flm.urdf', 'rviz/flm.rviz', 'foxglove/flm_layout.json', 'launch/view.launch.py'):
        assert (share / sub).read_bytes() == (DESCRIPTION / sub).read_bytes(), sub


@pytest.mark.skipif(shutil.which('check_urdf') is None,
                    reason="check_urdf (Debian's liburdfdom-tools) is not installed; yourdfpy validates "
                           'the URDF above')
def test_check_urdf_parses_the_tree():
    result = subprocess.run(['check_urdf', str(URDF)], capture_output=True, text=True, timeout=60,
                            check=False)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Successfully Parsed XML' in result.stdout
    assert 'root Link: base_link has 1 child(ren)' in result.stdout
    for link in ('hub_link', 'link_chord', 'link_tip', 'strain_gauge', *SEGMENTS):
        assert f':  {link}' in result.stdout, link


def test_a_state_is_drawn_with_the_newest_shape_at_or_before_it_never_a_later_one():
    shapes = ShapeHistory(kept=3)
    assert shapes.at_or_before(10) is None and shapes.newest is None
    shapes.add(0, [0.0])
    shapes.add(50, [0.5])
    shapes.add(100, [1.0])  # reached the reader before the state of 60
    assert shapes.at_or_before(60) == (50, [0.5]) and shapes.newest == 100
    assert shapes.at_or_before(100) == (100, [1.0]) and shapes.at_or_before(49) == (0, [0.0])
    shapes.add(150, [1.5])  # past `kept` the oldest goes
    assert len(shapes) == 3
    assert shapes.at_or_before(49) is None and shapes.at_or_before(1000) == (150, [1.5])
    shapes.forget_before(100)  # no drawing to come is older than 100
    assert len(shapes) == 2 and shapes.at_or_before(99) is None and shapes.at_or_before(120) == (100, [1.0])
    shapes.add(20, [0.2])  # a reset: sim time starts over, the old run's shapes are forgotten
    assert shapes.at_or_before(10) is None and shapes.at_or_before(120) == (20, [0.2])
    assert len(shapes) == 1
    shapes.clear()
    assert len(shapes) == 0 and shapes.newest is None
