"""The rig drawn as ``visualization_msgs/MarkerArray``: the 3D view a bag carries.

Live, :mod:`flm_tools.live_view` draws the rig with Foxglove scene messages built from the URDF and
the live joint state. A bag holds only what was on the graph, and in the pip world nothing on the
graph draws the rig: robot_state_publisher (URDF + joint states -> ``/tf``) comes only with a full
ROS install, and ``tf2_msgs`` has no wheel. So the recorder writes, beside ``flm/joint_states``,
``flm/rig_markers``: for the samples that open each ``1 / scene_rate`` of sim time (the display
grid of the live copies, :class:`flm_ros_common.live.DisplayGrid`), one ``MarkerArray`` with
every visual of ``share/flm_description/urdf/flm.urdf`` as a CUBE or CYLINDER marker, posed in
the root link's frame from that sample's joint positions (:meth:`RobotDescription.link_poses`:
the link bent by alpha through its mimic joints, as live; for a beam run the link's segments on
the deflected shape of the newest ``flm/live/link_shape`` modal coordinates instead,
:func:`flm_tools.live_scene.beam_bend_angles`). Foxglove's 3D panel and RViz's
MarkerArray display draw it with no transforms at all; ``flm replay`` publishes it like any
recorded topic.

No node of its own: the markers are derived from the recorded joint states alone, so they are
written by the process that holds them (the recorder), at the stamps and log times of the samples
they draw.

The recorder writes them with :class:`RigMarkerEncoder`: ``rig_markers(...)`` serialized once as
a template, whose stamps and poses each drawing overwrites. Building the message took 0.81 ms
and serializing it 0.57 ms a drawing (7 markers, 2026-12-24); at 20 drawings a sim second, with
the loop's messages and the bag's writes sharing 2 cores, the drawings cost a recorded lockstep
run about 9 % of its speed (scene_rate 20 against 0, four interleaved pairs of 10 s `flm run`:
2033-2273 against 2315-2445 samples/s).
"""

from __future__ import annotations

import struct

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from flm_ros_common.interface import NAMESPACE
from flm_tools.live_scene import RobotDescription, quaternion_from_matrix, rotation_from_rpy

__all__ = ['SCENE_TOPIC', 'SCENE_TYPE', 'rig_markers', 'RigMarkerEncoder']

#: Relative topic name of the markers (in the recorder's namespace), beside ``flm/joint_states``.
SCENE_TOPIC = f'{NAMESPACE}/rig_markers'
SCENE_TYPE = 'visualization_msgs/msg/MarkerArray'


def _visual_pose(visual) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation_from_rpy(visual.rpy)
    pose[:3, 3] = visual.xyz
    return pose


def _marker_poses(description: RobotDescription, positions: dict[str, float], link_shape,
                  visual_poses) -> list[tuple[float, ...]]:
    """``(x, y, z, qx, qy, qz, qw)`` of every visual in the root frame (``visual_poses``: each
    visual's :func:`_visual_pose`).
    """
    poses = description.link_poses(positions, link_shape)
    out = []
    for visual, local in zip(description.visuals, visual_poses):
        pose = poses[visual.link] @ local
        x, y, z, w = quaternion_from_matrix(pose[:3, :3])
        out.append((float(pose[0, 3]), float(pose[1, 3]), float(pose[2, 3]),
                    float(x), float(y), float(z), float(w)))
    return out


def _marker_array(description: RobotDescription, stamps, poses) -> MarkerArray:
    """The markers of every visual, marker ``i`` stamped ``stamps[i]`` and posed ``poses[i]``."""
    markers = []
    for index, (visual, stamp, pose) in enumerate(zip(description.visuals, stamps, poses)):
        if visual.shape == 'box':
            kind, scale = Marker.CUBE, Vector3(x=float(visual.size[0]), y=float(visual.size[1]),
                                               z=float(visual.size[2]))
        else:
            radius, length = visual.size
            kind, scale = Marker.CYLINDER, Vector3(x=2.0 * radius, y=2.0 * radius, z=float(length))
        x, y, z, qx, qy, qz, qw = pose
        markers.append(Marker(
            header=Header(stamp=stamp, frame_id=description.root), ns=visual.link, id=index,
            type=kind, action=Marker.ADD,
            pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            scale=scale, color=ColorRGBA(r=float(visual.rgba[0]), g=float(visual.rgba[1]),
                                         b=float(visual.rgba[2]), a=float(visual.rgba[3]))))
    return MarkerArray(markers=markers)


def rig_markers(description: RobotDescription, positions: dict[str, float], stamp: Time,
                link_shape=None) -> MarkerArray:
    """Every visual of the description as a marker, posed in the root frame for ``positions``.

    Parameters
    ----------
    description : RobotDescription
        The rig's URDF (:func:`flm_tools.live_scene.description_path`).
    positions : dict
        ``{joint: position}`` of the actuated joints (a JointState's names and positions).
    stamp : builtin_interfaces.msg.Time
        The sample's stamp; every marker carries it.
    link_shape : array_like, optional
        A beam link's modal coordinates :math:`q_1..q_N`: the link's segments follow its deflected
        shape (:meth:`RobotDescription.link_poses`); ``None`` (a lumped link) bends them by alpha.

    Returns
    -------
    visualization_msgs.msg.MarkerArray
        One marker per visual, namespace the link's name, ids in the URDF's order (the same ids
        every time, so each array replaces the previous drawing).
    """
    visual_poses = [_visual_pose(visual) for visual in description.visuals]
    poses = _marker_poses(description, positions, link_shape, visual_poses)
    return _marker_array(description, [stamp] * len(poses), poses)


class RigMarkerEncoder:
    """:func:`rig_markers`, serialized, for one description, from a template.

    Everything of the array but the markers' stamps and poses is the same at every drawing (the
    frame, namespaces, ids, shapes, sizes, colours), so the array is serialized once with a
    distinct placeholder in each stamp and pose; each drawing copies those bytes and writes its
    stamp and its poses where the placeholders were (the module docstring has the figures). The
    result deserializes to ``rig_markers(...)`` field for field, every float to the bit; its
    alignment padding is the template's (rclpy's serialization leaves padding bytes as it finds
    its buffer, so they may differ from those of another serialization of the same message).

    Parameters
    ----------
    description : RobotDescription

    Raises
    ------
    ValueError
        If a placeholder is not found exactly once in the template (never for a MarkerArray
        serialized as CDR; checked so that a change of the message cannot go unseen).
    """

    _STAMP = struct.Struct('<iI')
    _POSE = struct.Struct('<7d')

    def __init__(self, description: RobotDescription) -> None:
        self._description = description
        self._visual_poses = [_visual_pose(visual) for visual in description.visuals]
        count = len(description.visuals)
        stamps = [Time(sec=0x5EC00000 + i, nanosec=0x0A5E0000 + i) for i in range(count)]
        poses = [tuple(1.0e6 + 100.0 * i + j + 0.5 for j in range(7)) for i in range(count)]
        template = serialize_message(_marker_array(description, stamps, poses))
        self._template = template
        self._stamp_offsets = [self._find(template, self._STAMP.pack(s.sec, s.nanosec)) for s in stamps]
        self._pose_offsets = [self._find(template, self._POSE.pack(*pose)) for pose in poses]

    @staticmethod
    def _find(template: bytes, placeholder: bytes) -> int:
        offset = template.find(placeholder)
        if offset < 0 or template.find(placeholder, offset + 1) >= 0:
            raise ValueError('a placeholder of the marker template is not in its bytes exactly once')
        return offset

    def __call__(self, positions: dict[str, float], sec: int, nanosec: int, link_shape=None) -> bytes:
        """:func:`rig_markers` for ``positions`` at stamp ``sec``, ``nanosec``, serialized."""
        poses = _marker_poses(self._description, positions, link_shape, self._visual_poses)
        out = bytearray(self._template)
        stamp, pose_struct = self._STAMP, self._POSE
        for stamp_at, pose_at, pose in zip(self._stamp_offsets, self._pose_offsets, poses):
            stamp.pack_into(out, stamp_at, sec, nanosec)
            pose_struct.pack_into(out, pose_at, *pose)
        return bytes(out)
