"""The rig's robot description as geometry: URDF joints and visuals, forward kinematics.

Reads the subset of URDF that ``share/flm_description/urdf/flm.urdf`` uses (links with box and
cylinder visuals and named materials; fixed, revolute and continuous joints with ``origin``,
``axis`` and ``mimic``) and gives each joint's transform for a JointState, and each link's pose in
the root frame. For a beam link (``link_model`` beam) :func:`beam_bend_angles` sets the visual
link's bend joints from the modal coordinates instead of their mimic rule, so the segments follow
the beam's deflected shape :func:`flm_core.beam.link_deflection`, and :class:`ShapeHistory` picks
the shape that bends the link drawn at a stamp. :mod:`flm_tools.live_view`
builds its Foxglove scene from it and :mod:`flm_tools.scene_markers` a bag's markers; the picture in
``docs/`` draws the rig with it. The URDF is validated by a maintained parser in the tests
(``yourdfpy``), which also checks these poses against its own.

No rclpy here; :func:`description_path` finds the installed file through ``ament_index_python``.
"""

from __future__ import annotations

import collections
import math
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from ament_index_python.packages import get_package_share_directory

from flm_core.beam import link_deflection

__all__ = ['Visual', 'Joint', 'RobotDescription', 'beam_bend_angles', 'ShapeHistory', 'quaternion_about_axis',
           'quaternion_from_matrix', 'quaternion_from_rpy', 'quaternion_multiply', 'rotation_from_rpy',
           'description_path']

_MOVING = ('revolute', 'continuous', 'prismatic')


@dataclass(frozen=True)
class Visual:
    """One visual of a link: a box (``size`` x, y, z) or a cylinder (``size`` = radius, length)."""

    link: str
    shape: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Joint:
    """A URDF joint; ``mimic`` is ``(joint, multiplier, offset)`` or ``None``."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    mimic: tuple[str, float, float] | None = None


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split()) if text else default


def rotation_from_rpy(rpy) -> np.ndarray:
    """3 x 3 rotation of URDF roll-pitch-yaw (fixed axes x, y, z: ``R = Rz(y) Ry(p) Rx(r)``)."""
    roll, pitch, yaw = rpy
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def quaternion_about_axis(axis, angle: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a rotation by ``angle`` (rad) about the unit vector ``axis``."""
    s = math.sin(angle / 2.0)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2.0))


def quaternion_from_rpy(rpy) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of URDF roll-pitch-yaw (the rotation of :func:`rotation_from_rpy`)."""
    roll, pitch, yaw = (v / 2.0 for v in rpy)
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def quaternion_multiply(a, b) -> tuple[float, float, float, float]:
    """Hamilton product ``a b`` of two ``(x, y, z, w)`` quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def quaternion_from_matrix(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """``(x, y, z, w)``, ``w >= 0``, of a 3 x 3 rotation matrix.

    Shepperd's method: the component with the largest magnitude comes from a square root, the
    others from sums of off-diagonal terms divided by it, so no component is the square root of
    rounding noise (four square roots gave 7e-9 for an exact 0 about a vertical axis).
    """
    r = rotation
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace >= max(r[0, 0], r[1, 1], r[2, 2]):
        w = math.sqrt(1.0 + trace) / 2.0
        x, y, z = ((r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                   (r[1, 0] - r[0, 1]) / (4 * w))
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        x = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) / 2.0
        w, y, z = ((r[2, 1] - r[1, 2]) / (4 * x), (r[0, 1] + r[1, 0]) / (4 * x),
                   (r[0, 2] + r[2, 0]) / (4 * x))
    elif r[1, 1] >= r[2, 2]:
        y = math.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2]) / 2.0
        w, x, z = ((r[0, 2] - r[2, 0]) / (4 * y), (r[0, 1] + r[1, 0]) / (4 * y),
                   (r[1, 2] + r[2, 1]) / (4 * y))
    else:
        z = math.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2]) / 2.0
        w, x, y = ((r[1, 0] - r[0, 1]) / (4 * z), (r[0, 2] + r[2, 0]) / (4 * z),
                   (r[1, 2] + r[2, 1]) / (4 * z))
    if w < 0.0:
        x, y, z, w = -x, -y, -z, -w
    return (float(x), float(y), float(z), float(w))


def _homogeneous(rotation: np.ndarray, translation) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation
    return out


def _axis_rotation(axis, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    return np.array([[t * x * x + c, t * x * y - s * z, t * x * z + s * y],
                     [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
                     [t * x * z - s * y, t * y * z + s * x, t * z * z + c]])


@dataclass
class RobotDescription:
    """Links, joints and visuals of a URDF, with forward kinematics.

    Parameters
    ----------
    name : str
        The robot's name.
    root : str
        The link no joint has as child.
    joints : list of Joint
        In the file's order.
    visuals : list of Visual
    """

    name: str
    root: str
    joints: list[Joint]
    visuals: list[Visual]
    _by_child: dict = field(default_factory=dict, repr=False)
    _bends: tuple | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._by_child = {j.child: j for j in self.joints}

    @classmethod
    def from_file(cls, path: str | Path) -> RobotDescription:
        """Read a URDF file.

        Raises
        ------
        ValueError
            If the file is not a URDF this reader understands (no single root link, an unknown
            material, a mimic of a joint that does not exist, a joint type it cannot move).
        """
        return cls.from_string(Path(path).read_text(encoding='utf-8'), str(path))

    @classmethod
    def from_string(cls, text: str, where: str = '<urdf>') -> RobotDescription:
        """Read URDF text (see :meth:`from_file`)."""
        robot = ElementTree.fromstring(text)
        if robot.tag != 'robot':
            raise ValueError(f'{where}: the root element is <{robot.tag}>, not <robot>')
        materials = {}
        for material in robot.iter('material'):
            color = material.find('color')
            if color is not None and material.get('name'):
                materials[material.get('name')] = _floats(color.get('rgba'), (0.5, 0.5, 0.5, 1.0))
        visuals = []
        links = []
        for link in robot.findall('link'):
            links.append(link.get('name'))
            for visual in link.findall('visual'):
                origin = visual.find('origin')
                geometry = visual.find('geometry')
                material = visual.find('material')
                rgba = (0.5, 0.5, 0.5, 1.0)
                if material is not None:
                    color = material.find('color')
                    if color is not None:
                        rgba = _floats(color.get('rgba'), rgba)
                    elif material.get('name') in materials:
                        rgba = materials[material.get('name')]
                    else:
                        raise ValueError(f'{where}: link {link.get("name")}: unknown material '
                                         f'{material.get("name")!r}')
                box, cylinder = geometry.find('box'), geometry.find('cylinder')
                if box is not None:
                    shape, size = 'box', _floats(box.get('size'), ())
                elif cylinder is not None:
                    shape, size = 'cylinder', (float(cylinder.get('radius')), float(cylinder.get('length')))
                else:
                    raise ValueError(f'{where}: link {link.get("name")}: only box and cylinder visuals '
                                     'are drawn')
                visuals.append(Visual(
                    link.get('name'), shape, size,
                    _floats(origin.get('xyz') if origin is not None else None, (0.0, 0.0, 0.0)),
                    _floats(origin.get('rpy') if origin is not None else None, (0.0, 0.0, 0.0)),
                    rgba))
        joints = []
        for joint in robot.findall('joint'):
            origin = joint.find('origin')
            axis = joint.find('axis')
            mimic = joint.find('mimic')
            if joint.get('type') not in ('revolute', 'continuous', 'fixed'):
                raise ValueError(f'{where}: joint {joint.get("name")}: type {joint.get("type")!r} '
                                 'is not drawn (fixed, revolute, continuous only)')
            joints.append(Joint(
                joint.get('name'), joint.get('type'), joint.find('parent').get('link'),
                joint.find('child').get('link'),
                _floats(origin.get('xyz') if origin is not None else None, (0.0, 0.0, 0.0)),
                _floats(origin.get('rpy') if origin is not None else None, (0.0, 0.0, 0.0)),
                _floats(axis.get('xyz') if axis is not None else None, (1.0, 0.0, 0.0)),
                None if mimic is None else (mimic.get('joint'), float(mimic.get('multiplier', 1.0)),
                                            float(mimic.get('offset', 0.0)))))
        names = {j.name for j in joints}
        for joint in joints:
            if joint.mimic is not None and joint.mimic[0] not in names:
                raise ValueError(f'{where}: joint {joint.name} mimics {joint.mimic[0]!r}, which does '
                                 'not exist')
        children = {j.child for j in joints}
        roots = [name for name in links if name not in children]
        if len(roots) != 1:
            raise ValueError(f'{where}: expected one root link, found {roots}')
        return cls(robot.get('name', ''), roots[0], joints, visuals)

    @property
    def actuated_joints(self) -> list[str]:
        """Names of the moving joints that mimic none (what a JointState must give)."""
        return [j.name for j in self.joints if j.type in _MOVING and j.mimic is None]

    def joint_positions(self, positions: dict[str, float], link_shape=None) -> dict[str, float]:
        """Every moving joint's position, mimic joints included (missing ones at 0).

        With ``link_shape`` (a beam's modal coordinates :math:`q_1..q_N`) the link's bend joints
        are :func:`beam_bend_angles`, not their mimic rule.
        """
        out = {}
        for joint in self.joints:
            if joint.type not in _MOVING:
                continue
            if joint.mimic is None:
                out[joint.name] = float(positions.get(joint.name, 0.0))
            else:
                source, multiplier, offset = joint.mimic
                out[joint.name] = multiplier * float(positions.get(source, 0.0)) + offset
        if link_shape is not None:
            out.update(beam_bend_angles(self, link_shape))
        return out

    def bend_chain(self) -> tuple[list[str], np.ndarray]:
        """The visual link's bend joints, root to tip, and where each segment starts and the last ends.

        The bend joints are the mimic joints, chained parent to child; the positions (m, along the
        undeflected link) are the joints' offsets from the first one at rest, the end the farthest
        frame hanging off the chain's parent (the tip). Cached: the description does not change.

        Raises
        ------
        ValueError
            If the description has no mimic joints, or they do not form one chain along x bending
            about z.
        """
        if self._bends is None:
            bends = [j for j in self.joints if j.mimic is not None]
            if not bends:
                raise ValueError(f'{self.name}: no mimic joints: the link cannot be drawn bent')
            for before, after in zip(bends, bends[1:]):
                if after.parent != before.child:
                    raise ValueError(f'{self.name}: the mimic joints {before.name}, {after.name} '
                                     'are not one chain')
            if any(tuple(j.axis) != (0.0, 0.0, 1.0) for j in bends):
                raise ValueError(f'{self.name}: the bend joints must turn about z')
            rest = self.link_poses({})
            frame = np.linalg.inv(rest[bends[0].parent])
            starts = [(frame @ rest[j.child])[:3, 3] for j in bends]
            origin = starts[0]
            along = [p - origin for p in starts]
            if any(abs(p[1]) > 1e-12 or abs(p[2]) > 1e-12 for p in along):
                raise ValueError(f'{self.name}: the bend joints must lie along x')
            end = max((frame @ pose)[0, 3] - origin[0] for pose in rest.values())
            self._bends = ([j.name for j in bends],
                           np.array([p[0] for p in along] + [end]))
        return self._bends

    def joint_transforms(self, positions: dict[str, float], link_shape=None):
        r"""``(joint, translation xyz, quaternion xyzw)`` of each joint: child frame in parent frame.

        .. math:: T = T_{origin}(xyz, rpy) \; R_{axis}(q)

        ``link_shape``: as in :meth:`joint_positions`.
        """
        values = self.joint_positions(positions, link_shape)
        out = []
        for joint in self.joints:
            # Composed as quaternions, not through a matrix: the angle comes back to the last bit.
            rotation = quaternion_from_rpy(joint.rpy)
            if joint.name in values:
                turn = quaternion_about_axis(joint.axis, values[joint.name])
                rotation = quaternion_multiply(rotation, turn)
            out.append((joint, joint.xyz, rotation))
        return out

    def link_poses(self, positions: dict[str, float], link_shape=None) -> dict[str, np.ndarray]:
        """4 x 4 pose of every link in the root frame (``link_shape``: see :meth:`joint_positions`)."""
        values = self.joint_positions(positions, link_shape)
        local = {}
        for joint in self.joints:
            rotation = rotation_from_rpy(joint.rpy)
            if joint.name in values:
                rotation = rotation @ _axis_rotation(joint.axis, values[joint.name])
            local[joint.child] = (joint.parent, _homogeneous(rotation, joint.xyz))
        poses = {self.root: np.eye(4)}

        def pose(link):
            if link not in poses:
                parent, transform = local[link]
                poses[link] = pose(parent) @ transform
            return poses[link]

        for link in local:
            pose(link)
        return poses


class ShapeHistory:
    """A beam run's modal coordinates by stamp, newest last: which shape bends a state's drawing.

    The plant's shapes (``flm/live/link_shape``, its modal coordinates at the live rate) and the
    joint states they bend travel on separate topics, so either can reach a reader first: a state
    stamped ``t`` is drawn with the newest shape stamped at or before ``t``, never a later one
    (the bend would be the future's). The live view (:mod:`flm_tools.live_view`) and the
    recorder's drawing (:mod:`flm_tools.recorder.scene`) both draw with it.

    Parameters
    ----------
    kept : int
        Shapes kept at most; past it the oldest goes.
    """

    def __init__(self, kept: int) -> None:
        self._shapes: collections.OrderedDict[int, list[float]] = collections.OrderedDict()
        self._kept = kept

    def __len__(self) -> int:
        return len(self._shapes)

    @property
    def newest(self) -> int | None:
        """The newest shape's stamp (ns); None if none is kept."""
        return next(reversed(self._shapes)) if self._shapes else None

    def add(self, stamp: int, q: list[float]) -> None:
        """Keep the shape stamped ``stamp`` (ns); an older stamp than the newest (the plant was
        reset, sim time starts over) forgets the others first.
        """
        if self._shapes and stamp < next(reversed(self._shapes)):
            self._shapes.clear()
        self._shapes[stamp] = q
        while len(self._shapes) > self._kept:
            self._shapes.popitem(last=False)

    def at_or_before(self, stamp: int) -> tuple[int, list[float]] | None:
        """``(stamp, q)`` of the newest shape stamped at or before ``stamp`` (ns); None if none is."""
        for kept in reversed(self._shapes):
            if kept <= stamp:
                return kept, self._shapes[kept]
        return None

    def forget_before(self, stamp: int) -> None:
        """Drop the shapes stamped before ``stamp`` (ns): no drawing still to come needs them."""
        while self._shapes and next(iter(self._shapes)) < stamp:
            self._shapes.popitem(last=False)

    def clear(self) -> None:
        """Forget every shape."""
        self._shapes.clear()


def beam_bend_angles(description: RobotDescription, q) -> dict[str, float]:
    r"""The bend joints' angles that lay the visual link's segments on a beam's deflected shape.

    The shape is :func:`flm_core.beam.link_deflection` of the modal coordinates ``q`` over the
    drawn link's length :math:`L` (the model's shapes scale with the link, so the picture's
    length serves for any ``link_length``). Segment k, from :math:`x_k` to :math:`x_{k+1}`
    (:meth:`RobotDescription.bend_chain`), of length :math:`l_k`, turns to the absolute angle

    .. math:: a_k = \arcsin\frac{w(x_{k+1}) - w(x_k)}{l_k}

    so that its end rises by exactly the beam's rise over it: every segment end lies at the beam's
    deflection :math:`w(x_{k+1})` across the link (the tip at :math:`w(L) = L\alpha`, on the
    gauge's chord), and short of :math:`x_{k+1}` along it by :math:`O(l_k a_k^2/2)`. The joint
    angles are the turns between segments, :math:`a_k - a_{k-1}` (:math:`a_0` after the hub: the
    root is clamped). Mode 2 or above bends the segments both ways: the curve's inflections.

    Parameters
    ----------
    description : RobotDescription
        The rig, with a bend chain (:meth:`RobotDescription.bend_chain`).
    q : array_like, shape (N,)
        The modal coordinates (``flm/live/link_shape``'s positions).

    Returns
    -------
    dict
        ``{bend joint: angle (rad)}``.
    """
    names, x = description.bend_chain()
    w, _ = link_deflection(x, q, float(x[-1]))
    rise = np.clip(np.diff(w) / np.diff(x), -1.0, 1.0)
    absolute = np.arcsin(rise)
    turns = np.diff(absolute, prepend=0.0)
    return {name: float(turn) for name, turn in zip(names, turns)}


def description_path() -> Path:
    """``share/flm_description/urdf/flm.urdf`` of the installed package (via the ament index)."""
    return Path(get_package_share_directory('flm_description')) / 'urdf' / 'flm.urdf'
