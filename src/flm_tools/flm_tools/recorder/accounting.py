"""The recorder's accounting: per-topic counters, re-sent copies, stamp gaps, and what it reports.

Plain objects with a method per event and no rclpy (the message types of ``diagnostic_msgs`` only),
so that the rules are read and tested apart from the node:

* :class:`TopicEntry`: one recorded topic's counters. :meth:`TopicEntry.receive` tells a re-sent
  copy (the stamp and the bytes of the message just written on the topic) from a message to
  write; :meth:`TopicEntry.written` counts a written one (a per-sample topic's distinct samples);
  :meth:`TopicEntry.count_gaps` counts the samples missing between two stamps.
* :class:`RecorderLedger`: every entry, the :class:`RecorderStats`, the newest parameter snapshot
  of each node and the newest ``sim_time`` of each ``/diagnostics`` report; it builds the
  recorder's latched :class:`~flm_tools.recorder_status.RecorderStatus` and its ``/diagnostics``
  status.

Samples are counted per per-sample topic from its own stamps, never from ``/clock``: the plant may
send ``/clock`` once per several samples.
"""

from __future__ import annotations

from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from flm_tools.bag import stamp_from_cdr
from flm_tools.recorder.topics import topic_kind
from flm_tools.recorder_status import RecorderStatus

__all__ = ['RecorderStats', 'TopicEntry', 'RecorderLedger', 'parameter_event_node']


@dataclass
class RecorderStats:
    """Counters of one recording (all files of a split bag)."""

    messages: int = 0
    lost_events: int = 0
    stamp_gaps: int = 0
    #: Messages on flm/joint_states written with the stamp of the one before and other content.
    duplicate_stamps: int = 0
    #: Re-sent copies on the per-sample topics and /clock, received and not written.
    resent: int = 0
    files: int = 0
    chunks: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name."""
        return dict(self.__dict__)


class TopicEntry:
    """A recorded topic: its subscription, channel and per-topic counters.

    Parameters
    ----------
    topic : str
        Absolute name.
    type_name : str
        Message type (empty for a topic not recorded because it has several).
    msg_type : type or None
        The message class; None for a topic that is not recorded (type not installed).
    gaps : bool
        Whether stamp gaps are counted on it (:data:`flm_tools.recorder.topics.GAP_TOPIC`).
    live_only : bool
        A display-rate topic: its re-sends are told as on a per-sample topic, but its messages
        are not counted as samples.
    """

    __slots__ = ('topic', 'type_name', 'msg_type', 'subscription', 'channel', 'count', 'matches',
                 'per_sample', 'stamped', 'samples', 'resent', 'gaps', 'last_stamp', 'last_data',
                 'min_step')

    def __init__(self, topic: str, type_name: str, msg_type, gaps: bool, live_only: bool = False) -> None:
        self.topic = topic
        self.type_name = type_name
        self.msg_type = msg_type
        self.subscription = None
        self.channel: int | None = None
        self.count = 0
        # Publishers matched since the subscription was made (the matched event's total_count):
        # unlike the current count it rises when a restarted publisher is matched even while
        # its killed predecessor still counts (until its lease runs out).
        self.matches = 0
        # A per-sample topic (a JointState per plant sample) counts its distinct samples. A message
        # that repeats the stamp and the bytes of the one just written (in order: one writer per
        # topic) is a re-send and is not written, only counted in `resent`; one with the same
        # stamp and other content is not a copy (a second writer, say) and is written.
        # /clock's time is where a header's stamp is (the first field), so its copies are told
        # the same way; it is not counted as samples (it may go out once per several samples).
        self.per_sample, self.stamped = topic_kind(type_name, live_only)
        self.samples = 0
        self.resent = 0
        self.gaps = gaps
        self.last_stamp: int | None = None
        self.last_data: bytes | None = None
        self.min_step: int | None = None

    def receive(self, data: bytes, stats: RecorderStats) -> tuple[int | None, int | None] | None:
        """A message received: ``(stamp, previous stamp)`` to write it, None for a re-sent copy.

        A copy (the lockstep plant's re-send of the sample it waits on, or an answer to that
        copy) is counted in ``resent`` here and in ``stats``, and is not written: the bag holds
        each sample once, so a reader needs no de-duplication. Both stamps are None on a topic
        that is not stamped.
        """
        if not self.stamped:
            return None, None
        stamp = stamp_from_cdr(data)
        previous = self.last_stamp
        if stamp is not None and stamp == previous and data == self.last_data:
            self.resent += 1
            stats.resent += 1
            return None
        return stamp, previous

    def written(self, data: bytes, stamp: int | None, previous: int | None,
                stats: RecorderStats) -> bool:
        """Count a message written; True if it is a new sample of a stamped per-sample topic."""
        self.count += 1
        stats.messages += 1
        if self.stamped:
            self.last_data = data
            if stamp is not None:
                self.last_stamp = stamp
        if not self.per_sample:
            return False
        new = stamp is None or stamp != previous
        if new:
            self.samples += 1
        return new and stamp is not None

    def count_gaps(self, previous: int | None, stamp: int, stats: RecorderStats) -> None:
        """Count the samples missing between ``previous`` and ``stamp`` (ns) in ``stats``.

        A step larger than 1.5 times the smallest step seen on the topic counts the missing
        samples; a repeated stamp counts a duplicate; a step back (a plant reset) nothing.
        """
        if previous is None:
            return
        step = stamp - previous
        if step < 0:
            return  # the plant was reset: time starts again
        if step == 0:
            stats.duplicate_stamps += 1
            return
        if self.min_step is None or step < self.min_step:
            self.min_step = step
        if step > 1.5 * self.min_step:
            stats.stamp_gaps += round(step / self.min_step) - 1


def parameter_event_node(data: bytes) -> str | None:
    """The node name of a serialized ``rcl_interfaces/ParameterEvent``, None if unreadable."""
    # The node name is the second field of ParameterEvent, after the stamp (8 bytes).
    try:
        length = int.from_bytes(data[12:16], 'little')
        return data[16:16 + length].rstrip(b'\0').decode('utf-8')
    except UnicodeDecodeError:
        return None


class RecorderLedger:
    """Everything the recorder counts and remembers of one recording (all files).

    Attributes
    ----------
    stats : RecorderStats
    entries : dict
        ``{topic: TopicEntry}`` of every topic met, recorded or not.
    subscribed : list of TopicEntry
        The recorded topics, in the order they were subscribed.
    parameters : dict
        ``{node full name: (serialized ParameterEvent, publish time)}``: the newest snapshot.
    reported_sim_time : dict
        ``{status name: sim time}``: the newest ``sim_time`` of each ``/diagnostics`` status.
    """

    def __init__(self) -> None:
        self.stats = RecorderStats()
        self.entries: dict[str, TopicEntry] = {}
        self.subscribed: list[TopicEntry] = []
        self.parameters: dict[str, tuple[bytes, int]] = {}
        self.reported_sim_time: dict[str, float] = {}

    def remember_parameters(self, data: bytes, publish_time: int) -> bool:
        """Keep a node's newest snapshot; True if it is the first of that node."""
        node = parameter_event_node(data)
        if node is None:
            return False
        new = node not in self.parameters
        self.parameters[node] = (bytes(data), publish_time)
        return new

    def remember_report(self, statuses) -> None:
        """Keep the newest ``sim_time`` of each ``DiagnosticStatus`` in ``statuses``."""
        for status in statuses:
            for value in status.values:
                if value.key == 'sim_time':
                    try:
                        sim_time = float(value.value)
                    except ValueError:
                        break
                    if sim_time > self.reported_sim_time.get(status.name, -1.0):
                        self.reported_sim_time[status.name] = sim_time
                    break

    def status(self, state: str, bag: str, files, publishers: dict[str, int]) -> RecorderStatus:
        """The latched status (:mod:`flm_tools.recorder_status`).

        Parameters
        ----------
        state : str
            ``recording`` or ``closed``.
        bag : str
            The file being written.
        files : list of Path
            Every file written so far.
        publishers : dict
            ``{topic: publishers matched now}`` of the subscribed topics.
        """
        subscribed = self.subscribed
        return RecorderStatus(
            state=state, bag=bag, files=list(files), parameters=frozenset(self.parameters),
            messages=self.stats.messages, publishers=publishers,
            matches={e.topic: e.matches for e in subscribed},
            topic_messages={e.topic: e.count for e in subscribed},
            topic_samples={e.topic: e.samples for e in subscribed if e.per_sample},
            topic_stamps={e.topic: e.last_stamp for e in subscribed
                          if e.per_sample and e.last_stamp is not None},
            reported_sim_time=dict(self.reported_sim_time))

    def diagnostic_status(self, name: str, bag: str, size: int) -> DiagnosticStatus:
        """The counters as a ``DiagnosticStatus`` named ``name`` (WARN once anything was lost)."""
        stats = self.stats
        lost = stats.lost_events + stats.stamp_gaps
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if lost else DiagnosticStatus.OK,
            name=name, hardware_id=bag, message=f'{lost} messages lost' if lost else 'recording')
        subscribed = self.subscribed
        values = {**stats.as_dict(), 'topics': len(subscribed), 'file': bag, 'bytes': size}
        values.update({f'messages {e.topic}': e.count for e in subscribed})
        values.update({f'samples {e.topic}': e.samples for e in subscribed if e.per_sample})
        values.update({f'resent {e.topic}': e.resent for e in subscribed if e.resent})
        values.update({f'stamp {e.topic}': e.last_stamp for e in subscribed
                       if e.per_sample and e.last_stamp is not None})
        values.update({f'matches {e.topic}': e.matches for e in subscribed})
        values.update({f'sim_time {report}': t for report, t in self.reported_sim_time.items()})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return status
