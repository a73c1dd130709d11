"""The recorder's drawing of the rig: which joint states it draws and with which beam shape.

The drawing itself is :func:`flm_tools.scene_markers.rig_markers` (from the URDF,
:mod:`flm_tools.live_scene`); this module decides when: at the samples of ``flm/joint_states`` that
open each ``1 / scene_rate`` of sim time (:class:`flm_ros_common.live.DisplayGrid`, as the live
copies choose), with their stamps and log times. For a beam link the plant's ``flm/live/link_shape``
(its modal coordinates at the live rate) bends the drawn link: while that topic has a writer,
each drawing takes the newest modal coordinates stamped at or before it, waiting for those of
its own stamp (another topic, drained in turn) until they, a later drawing or the bag's end come.
A shape that is no beam's (more than 8 values, not finite) is recorded, not drawn, and said in a
throttled warning.

:class:`RecorderScene` gets the events (a joint state written, a shape written, the file closing)
and returns the drawings due, serialized, for the writer to put in the bag.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from flm_ros_common.interface import nanoseconds_from_stamp
from flm_ros_common.live import DisplayGrid
from flm_tools.live_scene import RobotDescription, beam_bend_angles, description_path
from flm_tools.scene_markers import SCENE_TOPIC, rig_markers

__all__ = ['RecorderScene', 'scene_description']

#: A drawing to write: (log time ns, publish time ns, serialized MarkerArray).
Drawing = tuple[int, int, bytes]


def scene_description(scene_rate: float, logger) -> RobotDescription | None:
    """The robot description to draw, None if ``scene_rate`` is 0 or the URDF cannot be read.

    A missing or broken URDF costs the bag its drawing only, said in a warning on ``logger``.
    """
    if scene_rate == 0.0:
        return None
    try:
        return RobotDescription.from_file(description_path())
    except (LookupError, OSError, ValueError, SyntaxError) as error:  # missing or broken URDF
        logger.warning(f'no {SCENE_TOPIC} in this bag: the robot description cannot be read ({error})')
        return None


class RecorderScene:
    """When and with which shape the recorder draws the rig (see the module docstring).

    Parameters
    ----------
    description : RobotDescription
        The rig to draw.
    scene_rate : float
        Drawings per second of sim time, > 0.
    shape_topic : str
        The beam's modal coordinates topic (absolute), for the warnings.
    shape_matched : callable
        ``() -> bool``: whether a writer of ``shape_topic`` has been matched (a beam run, whose
        modal coordinates a drawing waits for).
    logger
        The node's logger (throttled warnings).
    """

    def __init__(self, description: RobotDescription, scene_rate: float, shape_topic: str,
                 shape_matched: Callable[[], bool], logger) -> None:
        self._description = description
        self._grid = DisplayGrid(scene_rate)
        self._shape_topic = shape_topic
        self._shape_matched = shape_matched
        self._logger = logger
        # A beam run's newest modal coordinates (stamp ns, q) and the one before, and a drawing
        # (stamp, joint state bytes, log time, publish time) waiting for those of its stamp.
        self._shape: tuple[int, list[float]] | None = None
        self._previous_shape: tuple[int, list[float]] | None = None
        self._held: tuple | None = None

    def on_state(self, stamp: int, data: bytes, log_time: int, publish_time: int) -> list[Drawing]:
        """A new sample of ``flm/joint_states`` (stamped ``stamp`` ns) was written.

        Returns the drawings now due: the one held for its modal coordinates, and this state's
        if it opens a ``1 / scene_rate`` interval and needs no shape still on the way.
        """
        if not self._grid.due(stamp):
            return []
        drawings = self.finish()
        beam = self._shape is not None or self._shape_matched()
        if beam and (self._shape is None or self._shape[0] < stamp):
            # A beam run: this instant's modal coordinates may still be queued on their topic.
            self._held = (stamp, data, log_time, publish_time)
            return drawings
        return drawings + self._draw(stamp, data, log_time, publish_time, self._shape)

    def on_shape(self, data: bytes) -> list[Drawing]:
        """A message of the beam's modal coordinates was written: the drawings it completes."""
        try:
            msg = deserialize_message(data, JointState)
        except Exception as error:  # the shape is written; only the drawing goes without it
            self._logger.warning(f'unreadable {self._shape_topic}: {error}', throttle_duration_sec=10.0)
            return []
        shape = (nanoseconds_from_stamp(msg.header.stamp), list(msg.position))
        try:
            beam_bend_angles(self._description, shape[1])
        except ValueError as error:  # not a beam's shape (a foreign writer): drawn without it
            self._logger.warning(f'{self._shape_topic} at stamp {shape[0]} ns not drawn: {error}',
                                 throttle_duration_sec=10.0)
            return []
        drawings = []
        if self._shape is not None and shape[0] < self._shape[0]:
            # The plant was reset (sim time starts over): what waits is drawn with the old run's.
            drawings = self.finish()
            self._previous_shape = None
        else:
            self._previous_shape = self._shape
        self._shape = shape
        if self._held is not None and shape[0] >= self._held[0]:
            drawings += self._draw_held(shape if shape[0] == self._held[0] else self._previous_shape)
        return drawings

    def finish(self) -> list[Drawing]:
        """The drawing that waited for its modal coordinates, with the newest ones.

        Called at a later drawing, a reset of the plant and the end of a file.
        """
        return self._draw_held(self._shape)

    def _draw_held(self, shape) -> list[Drawing]:
        if self._held is None:
            return []
        held, self._held = self._held, None
        return self._draw(*held, shape)

    def _draw(self, stamp: int, data: bytes, log_time: int, publish_time: int, shape) -> list[Drawing]:
        try:
            state = deserialize_message(data, JointState)
            markers = rig_markers(self._description, dict(zip(state.name, state.position)),
                                  state.header.stamp, None if shape is None else shape[1])
        except Exception as error:  # a drawing never costs the recording: the state is written
            self._logger.warning(f'no drawing of the rig at stamp {stamp} ns: {error}',
                                 throttle_duration_sec=10.0)
            return []
        return [(log_time, publish_time, serialize_message(markers))]
