"""The recorder's drawing of the rig: which joint states it draws and with which beam shape.

The drawing itself is :func:`flm_tools.scene_markers.rig_markers` (from the URDF,
:mod:`flm_tools.live_scene`; its bytes from :class:`~flm_tools.scene_markers.RigMarkerEncoder`'s
template); this module decides when: at the samples of ``flm/joint_states`` that
open each ``1 / scene_rate`` of sim time (:class:`flm_ros_common.live.DisplayGrid`, as the live
copies choose), with their stamps and log times. For a beam link the plant's ``flm/live/link_shape``
(its modal coordinates at the live rate) bends the drawn link: while that topic has a writer,
each drawing takes the newest modal coordinates stamped at or before it
(:class:`~flm_tools.live_scene.ShapeHistory`, as the live view's), waiting for those of
its own stamp (another topic) until they, a later shape or the bag's end come. The recorder drains
its topics in turn, in batches, so either topic can run ahead of the other by many display
intervals (the shapes, 20 a sim second, ran more than 1.6 s of sim ahead of a lagging state queue
in a fresh clone's test run, 2026-12-23): a shape is kept until no drawing still to come can
need it (a newer one at or before every state yet to be drawn), and drawings wait for theirs,
each up to :data:`_WAIT_LIMIT` (past it, the oldest is drawn with the newest shape before it).
A shape that is no beam's (more than 8 values, not finite) is recorded, not drawn, and said in a
throttled warning.

:class:`RecorderScene` gets the events (a joint state written, a shape written, the file closing)
and returns the drawings due, serialized, for the writer to put in the bag.
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from flm_ros_common.interface import nanoseconds_from_stamp
from flm_ros_common.joint_state_cdr import JointStateDecoder, header_stamp_from_cdr
from flm_ros_common.live import DisplayGrid
from flm_tools.live_scene import RobotDescription, ShapeHistory, beam_bend_angles, description_path
from flm_tools.scene_markers import SCENE_TOPIC, RigMarkerEncoder

__all__ = ['RecorderScene', 'scene_description']

#: A drawing to write: (log time ns, publish time ns, serialized MarkerArray).
Drawing = tuple[int, int, bytes]
#: Shapes kept by stamp, and drawings that may wait for theirs, at most: at the live rate (20 a sim
#: second) 1200 cover a minute of sim time between the two topics (a held drawing is one joint
#: state, some 150 bytes).
_WAIT_LIMIT = 1200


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
        # The drawings' bytes from a template, the states' values without building messages
        # (flm_tools.scene_markers has the figures).
        self._encode = RigMarkerEncoder(description)
        self._decode_state = JointStateDecoder()
        self._grid = DisplayGrid(scene_rate)
        self._shape_topic = shape_topic
        self._shape_matched = shape_matched
        self._logger = logger
        # A beam run's recent modal coordinates, and the drawings (stamp, joint state bytes, log
        # time, publish time) waiting for those of their stamps.
        self._shapes = ShapeHistory(kept=_WAIT_LIMIT)
        self._held: list[tuple] = []
        # The newest stamp drawn or held: later drawings need no shape older than the newest
        # shape at or before it (nor than one the oldest held drawing needs).
        self._passed: int | None = None

    def on_state(self, stamp: int, data: bytes, log_time: int, publish_time: int) -> list[Drawing]:
        """A new sample of ``flm/joint_states`` (stamped ``stamp`` ns) was written.

        Returns the drawings now due: this state's if it opens a ``1 / scene_rate`` interval and
        needs no shape still on the way, and the oldest waiting one if too many wait.
        """
        if not self._grid.due(stamp):
            return []
        if self._held and stamp < self._held[-1][0]:
            self._held, waiting = [], self._held  # the plant was reset: draw what waits, as it is
            drawings = [d for held in waiting for d in self._draw(*held, self._shapes.at_or_before(held[0]))]
        else:
            drawings = []
        self._passed = stamp
        newest = self._shapes.newest
        beam = newest is not None or self._shape_matched()
        if beam and (newest is None or newest < stamp):
            # A beam run: this instant's modal coordinates may still be queued on their topic.
            self._held.append((stamp, data, log_time, publish_time))
            if len(self._held) > _WAIT_LIMIT:
                oldest = self._held.pop(0)
                drawings += self._draw(*oldest, self._shapes.at_or_before(oldest[0]))
            self._forget_passed_shapes()
            return drawings
        drawings += self._draw(stamp, data, log_time, publish_time, self._shapes.at_or_before(stamp))
        self._forget_passed_shapes()
        return drawings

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
        newest = self._shapes.newest
        if newest is not None and shape[0] < newest:
            # The plant was reset (sim time starts over): what waits is drawn with the old run's.
            drawings = self.finish()
            self._shapes.clear()
            self._passed = None
        self._shapes.add(*shape)
        ready = [held for held in self._held if held[0] <= shape[0]]
        self._held = [held for held in self._held if held[0] > shape[0]]
        for held in ready:
            drawings += self._draw(*held, self._shapes.at_or_before(held[0]))
        self._forget_passed_shapes()
        return drawings

    def _forget_passed_shapes(self) -> None:
        """Drop the shapes no drawing still to come can take (past :data:`_WAIT_LIMIT` the
        history drops its oldest itself).
        """
        if self._passed is not None:
            horizon = min(self._passed, self._held[0][0]) if self._held else self._passed
            needed = self._shapes.at_or_before(horizon)
            if needed is not None:
                self._shapes.forget_before(needed[0])

    def finish(self) -> list[Drawing]:
        """The drawings that waited for their modal coordinates, each with the newest before it.

        Called at a reset of the plant and the end of a file.
        """
        waiting, self._held = self._held, []
        return [d for held in waiting for d in self._draw(*held, self._shapes.at_or_before(held[0]))]

    def _draw(self, stamp: int, data: bytes, log_time: int, publish_time: int, shape) -> list[Drawing]:
        try:
            decoded = self._decode_state(data)
            if decoded is not None:
                _, names, position, _, _ = decoded
                sec, nanosec = header_stamp_from_cdr(data)
            else:  # big-endian CDR: rclpy reads it
                state = deserialize_message(data, JointState)
                names, position = state.name, state.position
                sec, nanosec = state.header.stamp.sec, state.header.stamp.nanosec
            markers = self._encode(dict(zip(names, position)), sec, nanosec,
                                   None if shape is None else shape[1])
        except Exception as error:  # a drawing never costs the recording: the state is written
            self._logger.warning(f'no drawing of the rig at stamp {stamp} ns: {error}',
                                 throttle_duration_sec=10.0)
            return []
        return [(log_time, publish_time, markers)]
