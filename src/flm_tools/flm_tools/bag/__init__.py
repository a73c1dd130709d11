"""MCAP bags as rosbag2 writes them, through the ``mcap`` library, and readers that recover truncated files.

The public names of the bag layer, one module per concern:

* :mod:`flm_tools.bag.rosbag2`: what rosbag2's MCAP storage plugin writes beside the messages
  (``ros2msg`` definitions, type hashes, QoS metadata, ``metadata.yaml``);
* :mod:`flm_tools.bag.records`: :class:`Channel`, :class:`BagMessage`, :class:`Bag`;
* :mod:`flm_tools.bag.cdr`: :func:`serialize`, :func:`decode` and the fast decoders of our
  messages (:func:`stamp_from_cdr`, :func:`joint_state_from_cdr`, :class:`JointStateDecoder`);
* :mod:`flm_tools.bag.writer`: :class:`BagWriter` on :class:`mcap.writer.Writer`;
* :mod:`flm_tools.bag.reader`: :class:`BagReader`, one file, truncated ones recovered;
* :mod:`flm_tools.bag.sets`: the files of one recording (folders, split bags) and
  :func:`open_bag` / :func:`read_bag`.

Every problem a reader meets raises :class:`BagError`, a :class:`~flm_core.errors.FlmUsageError`,
so the ``flm`` commands print one line and exit 2. No module here imports rclpy at load time.
"""

from flm_core.errors import BagError
from flm_tools.bag.cdr import (
    JointStateDecoder,
    decode,
    joint_state_from_cdr,
    serialize,
    stamp_from_cdr,
)
from flm_tools.bag.reader import BagReader
from flm_tools.bag.records import Bag, BagMessage, Channel
from flm_tools.bag.rosbag2 import (
    MESSAGE_ENCODING,
    METADATA_VERSION,
    PROFILE,
    RECORDER_METADATA,
    SCHEMA_ENCODING,
    message_definition,
    parse_qos_profiles,
    qos_profile_dict,
    qos_profiles_yaml,
    type_description_hash,
)
from flm_tools.bag.sets import BagSetReader, bag_files, open_bag, read_bag, recorded_order, split_groups
from flm_tools.bag.writer import BagWriter

__all__ = [
    'PROFILE',
    'RECORDER_METADATA',
    'SCHEMA_ENCODING',
    'MESSAGE_ENCODING',
    'METADATA_VERSION',
    'BagError',
    'Channel',
    'BagMessage',
    'Bag',
    'BagWriter',
    'BagReader',
    'BagSetReader',
    'bag_files',
    'recorded_order',
    'split_groups',
    'open_bag',
    'read_bag',
    'message_definition',
    'type_description_hash',
    'qos_profile_dict',
    'qos_profiles_yaml',
    'parse_qos_profiles',
    'serialize',
    'decode',
    'joint_state_from_cdr',
    'JointStateDecoder',
    'stamp_from_cdr',
]
