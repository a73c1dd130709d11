"""What a read bag is made of: :class:`Channel`, :class:`BagMessage` and the loaded :class:`Bag`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from flm_tools.bag.rosbag2 import MESSAGE_ENCODING, SCHEMA_ENCODING, parse_qos_profiles

__all__ = ['Channel', 'BagMessage', 'Bag']


@dataclass(frozen=True)
class Channel:
    """A channel and its schema."""

    id: int
    topic: str
    message_encoding: str
    metadata: dict
    schema_id: int
    schema_name: str
    schema_encoding: str
    schema_data: bytes

    @property
    def type_name(self) -> str:
        """The ROS type, e.g. ``'sensor_msgs/msg/JointState'``."""
        return self.schema_name

    @property
    def is_ros2(self) -> bool:
        """True for CDR messages with a ``ros2msg`` schema (the only kind we decode)."""
        return self.message_encoding == MESSAGE_ENCODING and self.schema_encoding == SCHEMA_ENCODING

    @property
    def offered_qos_profiles(self) -> list[dict]:
        """The recorded publishers' QoS, parsed."""
        return parse_qos_profiles(self.metadata.get('offered_qos_profiles', ''))


class BagMessage:
    """One recorded message: its channel, times (ns), publisher sequence and CDR bytes."""

    __slots__ = ('channel', 'log_time', 'publish_time', 'sequence', 'data')

    def __init__(self, channel: Channel, log_time: int, publish_time: int, sequence: int,
                 data: bytes) -> None:
        self.channel = channel
        self.log_time = log_time
        self.publish_time = publish_time
        self.sequence = sequence
        self.data = data

    @property
    def topic(self) -> str:
        """The channel's topic."""
        return self.channel.topic

    def __repr__(self) -> str:
        return (f'BagMessage({self.channel.topic!r}, log_time={self.log_time}, '
                f'{len(self.data)} bytes)')


@dataclass
class Bag:
    """Everything in one bag, loaded (see :func:`read_bag`)."""

    path: Path
    size: int
    profile: str
    library: str
    channels: dict[int, Channel]
    messages: list[BagMessage]
    metadata: list[tuple[str, dict]] = field(default_factory=list)
    complete: bool = True
    chunks: int = 0
    warning: str | None = None

    @property
    def topics(self) -> dict[str, str]:
        """``{topic: type}`` of every channel."""
        return {c.topic: c.schema_name for c in self.channels.values()}

    def by_topic(self, topic: str) -> list[BagMessage]:
        """The messages of one topic, in file order."""
        return [m for m in self.messages if m.channel.topic == topic]
