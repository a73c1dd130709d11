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
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from flm_ros_common.interface import NAMESPACE
from flm_tools.live_scene import RobotDescription, quaternion_from_matrix, rotation_from_rpy

__all__ = ['SCENE_TOPIC', 'SCENE_TYPE', 'rig_markers']

#: Relative topic name of the markers (in the recorder's namespace), beside ``flm/joint_states``.
SCENE_TOPIC = f'{NAMESPACE}/rig_markers'
SCENE_TYPE = 'visualization_msgs/msg/MarkerArray'


def _visual_pose(visual) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation_from_rpy(visual.rpy)
    pose[:3, 3] = visual.xyz
    return pose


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
    poses = description.link_poses(positions, link_shape)
    markers = []
    for index, visual in enumerate(description.visuals):
        pose = poses[visual.link] @ _visual_pose(visual)
        x, y, z, w = quaternion_from_matrix(pose[:3, :3])
        if visual.shape == 'box':
            kind, scale = Marker.CUBE, Vector3(x=float(visual.size[0]), y=float(visual.size[1]),
                                               z=float(visual.size[2]))
        else:
            radius, length = visual.size
            kind, scale = Marker.CYLINDER, Vector3(x=2.0 * radius, y=2.0 * radius, z=float(length))
        markers.append(Marker(
            header=Header(stamp=stamp, frame_id=description.root), ns=visual.link, id=index,
            type=kind, action=Marker.ADD,
            pose=Pose(position=Point(x=float(pose[0, 3]), y=float(pose[1, 3]), z=float(pose[2, 3])),
                      orientation=Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))),
            scale=scale, color=ColorRGBA(r=float(visual.rgba[0]), g=float(visual.rgba[1]),
                                         b=float(visual.rgba[2]), a=float(visual.rgba[3]))))
    return MarkerArray(markers=markers)
