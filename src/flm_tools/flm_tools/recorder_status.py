"""The recorder's latched status: what it holds, as key/values of a ``DiagnosticStatus``.

The recorder publishes it on :data:`STATUS_TOPIC` (reliable, transient local, depth 1: a late
subscriber gets the newest at once) when it starts, whenever a publisher is matched or lost or a
node's parameter snapshot arrives, a few times a second while messages are written, and once the
bag is closed. ``flm run`` learns from it that the recorder is ready for the plant to be resumed
and when it has written every sample, without opening the growing bag.

Keys
    ``state``                 ``recording`` or ``closed``
    ``bag``                   the file being written
    ``file <i>``              every file written so far, in order (split bags have several)
    ``parameters``            comma-separated full names of the nodes whose parameter snapshot it holds
    ``messages``              messages written, all topics
    ``publishers <topic>``    publishers its subscription on ``<topic>`` has matched now
    ``matches <topic>``       publishers it has matched on ``<topic>`` since it subscribed (a
                              restarted publisher raises it even while the middleware still
                              counts the dead one it replaces)
    ``messages <topic>``      messages of ``<topic>`` written
    ``samples <topic>``       samples of a per-sample topic (``sensor_msgs/JointState``) written:
                              its messages less those that repeat the stamp just before them
                              with other content (the recorder writes no re-sent copy: a
                              lockstep plant re-sends a sample it waits on, a controller
                              answers each copy), so nothing but a new stamp stands in for a
                              sample still on the way
    ``stamp <topic>``         the header stamp (ns) of the last message written on a per-sample
                              topic: delivery is reliable and in order per writer, so with one
                              writer on the topic the bag holds every sample up to it
    ``sim_time <status>``     the latest ``sim_time`` in a ``/diagnostics`` report of the status
                              named ``<status>`` (``/plant_node: plant``) written: ``flm run``
                              stops the rig only once the bag holds the plant's report from the
                              end of the run (a report lost on the way is re-sent only at the
                              writer's next heartbeat, seconds later)

No rclpy here: :mod:`flm_bringup.system` reads it in processes that never load ROS.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from flm_ros_common.interface import TOPIC_SPECS

__all__ = ['STATUS_TOPIC', 'RecorderStatus', 'split_path']

#: Relative topic name of the status (in the recorder's namespace).
STATUS_TOPIC = TOPIC_SPECS['recorder_status'].name


@dataclass
class RecorderStatus:
    """One status of the recorder (see the module docstring for the keys).

    Attributes
    ----------
    state : str
    bag : str
    files : list of Path
    parameters : frozenset of str
    messages : int
    publishers : dict
        ``{topic: matched publishers}``.
    matches : dict
        ``{topic: publishers matched since subscribing}``.
    topic_messages : dict
        ``{topic: messages written}``.
    topic_samples : dict
        ``{per-sample topic: distinct samples written}`` (a re-sent sample counts once).
    topic_stamps : dict
        ``{per-sample topic: header stamp (ns) of the last message written}``.
    reported_sim_time : dict
        ``{status name: latest sim time (s) its reports in the bag carry}``.
    """

    state: str = 'recording'
    bag: str = ''
    files: list = field(default_factory=list)
    parameters: frozenset = frozenset()
    messages: int = 0
    publishers: dict = field(default_factory=dict)
    matches: dict = field(default_factory=dict)
    topic_messages: dict = field(default_factory=dict)
    topic_samples: dict = field(default_factory=dict)
    topic_stamps: dict = field(default_factory=dict)
    reported_sim_time: dict = field(default_factory=dict)

    def to_values(self) -> list[tuple[str, str]]:
        """``(key, value)`` pairs, in the order of the module docstring."""
        values = [('state', self.state), ('bag', str(self.bag))]
        values += [(f'file {i}', str(path)) for i, path in enumerate(self.files)]
        values += [('parameters', ','.join(sorted(self.parameters))),
                   ('messages', str(int(self.messages)))]
        values += [(f'publishers {topic}', str(int(n))) for topic, n in sorted(self.publishers.items())]
        values += [(f'matches {topic}', str(int(n))) for topic, n in sorted(self.matches.items())]
        values += [(f'messages {topic}', str(int(n)))
                   for topic, n in sorted(self.topic_messages.items())]
        values += [(f'samples {topic}', str(int(n))) for topic, n in sorted(self.topic_samples.items())]
        values += [(f'stamp {topic}', str(int(n))) for topic, n in sorted(self.topic_stamps.items())]
        values += [(f'sim_time {name}', repr(float(t)))
                   for name, t in sorted(self.reported_sim_time.items())]
        return values

    @classmethod
    def from_values(cls, values: Iterable[tuple[str, str]] | Mapping[str, str]) -> RecorderStatus:
        """Parse :meth:`to_values` (unknown keys are ignored, malformed counts read as 0,
        malformed times are left out).
        """
        items = values.items() if isinstance(values, Mapping) else values
        status = cls()
        files = {}
        for key, value in items:
            key, value = str(key), str(value)
            if key == 'state':
                status.state = value
            elif key == 'bag':
                status.bag = value
            elif key.startswith('file '):
                files[_count(key[5:])] = Path(value)
            elif key == 'parameters':
                status.parameters = frozenset(name for name in value.split(',') if name)
            elif key == 'messages':
                status.messages = _count(value)
            elif key.startswith('publishers '):
                status.publishers[key[11:]] = _count(value)
            elif key.startswith('matches '):
                status.matches[key[8:]] = _count(value)
            elif key.startswith('messages '):
                status.topic_messages[key[9:]] = _count(value)
            elif key.startswith('samples '):
                status.topic_samples[key[8:]] = _count(value)
            elif key.startswith('stamp '):
                status.topic_stamps[key[6:]] = _count(value)
            elif key.startswith('sim_time '):
                try:
                    status.reported_sim_time[key[9:]] = float(value)
                except ValueError:
                    pass
        status.files = [files[i] for i in sorted(files)]
        return status


def split_path(path: Path, index: int) -> Path:
    """File ``index`` of a split bag: ``run.mcap`` -> ``run_0.mcap``, ``run_1.mcap``, ..."""
    path = Path(path)
    return path.with_name(f'{path.stem}_{index}{path.suffix}')


def _count(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        return 0
