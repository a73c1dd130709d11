"""Live copies of the per-sample topics, at a display rate, for viewers (``live_view``, RViz).

A viewer subscribed to a 1 kHz topic is one more reader that every publish inside the loop must
deliver to: watched through ``live_view`` that way (best effort, batched, at the lowest CPU
priority) a lockstep run went at 0.64x its unwatched rate (bench/results.md, 2026-12-16), the
loop's writers delivering each sample once more. So the nodes publish, besides each per-sample
topic ``flm/<name>``, a copy ``flm/live/<name>`` of the samples that open a new ``1 / live_rate``
interval of sim time: the same messages, same stamps, same bytes, for the same sample on every
topic of every node (the choice depends on the stamp alone), best effort and depth 1. A viewer
reads those; the per-sample topics keep only the loop and the recorder as readers. The bag holds
every sample, the live copies are not recorded. ``live_rate`` is 20 a sim second by default: a
viewer of a lockstep run at 50 slowed it to 0.90x, at 20 to 0.955x, later 0.99x (bench figure
``live_view``); raise it for finer plots.
"""

from __future__ import annotations

from flm_core.parameters import ParameterSpec
from flm_ros_common.executor import hot_path
from flm_ros_common.qos import qos_profile

__all__ = ['LIVE_QOS', 'LIVE_RATE_SPEC', 'DisplayGrid', 'LiveCopy', 'live_topic']

#: The live copies' QoS: a viewer that falls behind drops samples, it never holds a writer back.
LIVE_QOS = qos_profile('live')

#: The parameter every node with per-sample topics declares.
LIVE_RATE_SPEC = ParameterSpec(
    'live_rate', 20.0, 'samples per second of sim time copied to flm/live/* for viewers (the first '
    'sample of each 1/live_rate interval; every sample once it is the plant rate or more)', 1.0, 10000.0,
    read_only=True)


def live_topic(topic: str) -> str:
    """The live copy of a per-sample topic: ``flm/joint_states`` -> ``flm/live/joint_states``.

    Works on relative and absolute names (``/rig2/flm/reference`` -> ``/rig2/flm/live/reference``).
    """
    head, marker, tail = topic.rpartition('flm/')
    if not marker:
        raise ValueError(f'{topic!r} is not an flm topic')
    return f'{head}flm/live/{tail}'


class DisplayGrid:
    """Which samples a display takes: the first of each ``1 / rate`` interval of sim time.

    The live copies and the recorder's scene (:mod:`flm_tools.scene_markers`) choose with it, so
    they pick the same samples from the same stamps.

    Parameters
    ----------
    rate : float
        Samples per second of sim time, > 0.
    """

    def __init__(self, rate: float) -> None:
        if not rate > 0.0:
            raise ValueError(f'the display rate must be > 0, got {rate!r}')
        self._interval_ns = max(1, round(1e9 / rate))
        self._last_interval = None
        self._last_stamp = None
        self._due = False

    def due(self, stamp_ns: int) -> bool:
        """Whether the sample stamped ``stamp_ns`` is taken: the first one of its interval.

        The stamps offered rise sample by sample, so every topic of every node picks the same
        samples. The same stamp again (a re-sent sample) gets the same answer; an earlier one (a
        plant reset) starts over.
        """
        if stamp_ns == self._last_stamp:
            return self._due
        interval = stamp_ns // self._interval_ns
        restarted = self._last_stamp is not None and stamp_ns < self._last_stamp
        self._due = restarted or interval != self._last_interval
        if self._due:
            self._last_interval = interval
        self._last_stamp = stamp_ns
        return self._due


class LiveCopy:
    """The live copy of one per-sample topic of a node.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type : type
        The topic's message class.
    topic : str
        The per-sample topic (relative to the node's namespace); the copy goes to
        :func:`live_topic` of it.
    live_rate : float
        Copies per second of sim time (:data:`LIVE_RATE_SPEC`).
    live_only : bool
        ``topic`` is itself a live topic, with no per-sample original (``flm/live/link_shape``):
        published on as named, at the same display grid.

    Examples
    --------
    In the node: ``self._state_live = LiveCopy(self, JointState, TOPICS['joint_states'], rate)``;
    per sample, after publishing ``msg`` on the per-sample topic, ``self._state_live.offer(stamp_ns,
    msg)``.
    """

    def __init__(self, node, msg_type, topic: str, live_rate: float, live_only: bool = False) -> None:
        if not live_rate > 0.0:
            raise ValueError(f'live_rate must be > 0, got {live_rate!r}')
        self.publisher = node.create_publisher(msg_type, topic if live_only else live_topic(topic),
                                               LIVE_QOS, **hot_path())
        self._grid = DisplayGrid(live_rate)

    def due(self, stamp_ns: int) -> bool:
        """Whether the sample stamped ``stamp_ns`` is copied (:meth:`DisplayGrid.due`)."""
        return self._grid.due(stamp_ns)

    def offer(self, stamp_ns: int, msg) -> None:
        """Publish ``msg`` (the sample stamped ``stamp_ns``) on the live topic if it is due."""
        if self._grid.due(stamp_ns):
            self.publisher.publish(msg)
