"""CDR: serialization of ROS messages and decoding of recorded ones.

Decoding (:func:`decode`) is mcap-ros2-support's public :class:`mcap_ros2.decoder.DecoderFactory`,
built from the bag's own ``ros2msg`` text. The analysis decodes its JointStates with
:class:`~flm_ros_common.joint_state_cdr.JointStateDecoder` (re-exported here), the hand decoder
the nodes share.

This module has no rclpy import at module level (``rclpy.serialization`` is imported only by
:func:`serialize`, so reading a bag needs no ROS install).
"""

from __future__ import annotations

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from flm_core.errors import BagError
from flm_ros_common.joint_state_cdr import JointStateDecoder, joint_state_from_cdr, stamp_from_cdr
from flm_tools.bag.records import BagMessage, Channel

__all__ = ['serialize', 'decode', 'stamp_from_cdr', 'joint_state_from_cdr', 'JointStateDecoder',
           'type_name_of']


def serialize(message) -> bytes:
    """CDR bytes of a ROS message (rclpy's serialization, the bytes DDS carries)."""
    from rclpy.serialization import serialize_message
    return serialize_message(message)



_DECODERS: dict = {}


def decode(message: BagMessage):
    """Decode a message from the schema stored in the bag.

    mcap-ros2-support's decoder is built from the bag's own ``ros2msg`` text, so a bag stays
    readable whatever message packages are installed.

    Returns
    -------
    object
        The message, its fields as attributes.

    Raises
    ------
    BagError
        If the channel is not CDR with a ``ros2msg`` schema, or the bytes do not decode.
    """
    channel = message.channel
    if not channel.is_ros2:
        raise BagError(f'{channel.topic}: cannot decode {channel.message_encoding!r} messages '
                       f'with schema encoding {channel.schema_encoding!r}')
    key = (channel.schema_name, channel.schema_data)
    decoder = _DECODERS.get(key)
    if decoder is None:
        decoder = _DECODERS[key] = _make_decoder(channel)
    try:
        return decoder(message.data)
    except Exception as error:  # truncated or garbled CDR: struct, index, unicode errors
        raise BagError(f'{channel.topic}: message at log time {message.log_time} does not decode '
                       f'as {channel.schema_name} ({type(error).__name__})') from None


def _make_decoder(channel: Channel):
    schema = Schema(id=channel.schema_id or 1, name=channel.schema_name,
                    encoding=channel.schema_encoding, data=channel.schema_data)
    try:
        # A factory per schema text: a factory caches its decoders by schema id, and ids repeat
        # from bag to bag.
        decoder = DecoderFactory().decoder_for(channel.message_encoding, schema)
    except Exception as error:  # the schema parser raises many types on bad text
        raise BagError(f'{channel.topic}: schema {channel.schema_name} does not parse '
                       f'({error})') from None
    if decoder is None:
        raise BagError(f'{channel.topic}: no decoder for {channel.schema_name}')
    return decoder


def type_name_of(message_or_class) -> str:
    """``pkg/msg/Type`` of a generated ROS message class or instance."""
    cls = message_or_class if isinstance(message_or_class, type) else type(message_or_class)
    package = cls.__module__.split('.')[0]
    return f'{package}/msg/{cls.__name__}'
