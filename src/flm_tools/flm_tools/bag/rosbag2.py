"""rosbag2 compatibility: what rosbag2's MCAP storage plugin (Jazzy) writes beside the messages.

* one schema per type, named ``pkg/msg/Type``, encoding ``ros2msg``, holding the type's ``.msg``
  text followed by every dependency after a line of 80 ``=`` and ``MSG: pkg/Type``
  (:func:`message_definition`, the algorithm of rosbag2's ``LocalMessageDefinitionSource``; the
  files are found through :mod:`ament_index_python`);
* channels with message encoding ``cdr`` and the metadata ``offered_qos_profiles`` (the
  publishers' QoS as a YAML list, :func:`qos_profiles_yaml`) and ``topic_type_hash``
  (:func:`type_description_hash` for a writer without a graph);
* the ``rosbag2`` metadata record holding the bag's ``metadata.yaml``, version
  :data:`METADATA_VERSION` (:func:`bagfile_information`).

No pip package provides these; :class:`flm_tools.bag.writer.BagWriter` writes them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

from flm_ros_common.ament_prefix import MARKER_DIR, installed_prefixes

__all__ = [
    'PROFILE',
    'SCHEMA_ENCODING',
    'MESSAGE_ENCODING',
    'RECORDER_METADATA',
    'METADATA_VERSION',
    'message_definition',
    'type_description_hash',
    'qos_profile_dict',
    'qos_profiles_yaml',
    'parse_qos_profiles',
    'bagfile_information',
]

PROFILE = 'ros2'
SCHEMA_ENCODING = 'ros2msg'
MESSAGE_ENCODING = 'cdr'
#: Name of the metadata record the recorder writes when it opens a file: ``node``, ``started``,
#: ``file_index`` (the file's place in a split recording, 0 for the first), ``topics``, ...
RECORDER_METADATA = 'flm_recorder'
#: rosbag2's metadata.yaml version in Jazzy (offered_qos_profiles as a YAML list, string policies).
METADATA_VERSION = 9

_SEPARATOR = '=' * 80
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16',
                         'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})
# rosbag2's MSG_FIELD_TYPE_REGEX: the type at the start of a line, before an optional [..] and a name.
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_INFINITE_NS = 9223372036854775807


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split('/')
    if len(parts) == 2:
        return parts[0], 'msg', parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f'type name {type_name!r} is not pkg/Type or pkg/msg/Type')


def _share_directory(package: str) -> Path | None:
    """``share/<package>`` from the ament index (this install's too, if AMENT_PREFIX_PATH lacks it)."""
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError:
        pass
    except (OSError, ValueError):
        pass  # no AMENT_PREFIX_PATH: a library call outside an flm executable
    # The ROS wheels install their share/ into the prefix our packages are installed in.
    for prefix in installed_prefixes():
        if (Path(prefix) / MARKER_DIR / package).is_file():
            return Path(prefix) / 'share' / package
    return None


def _interface_file(type_name: str, extension: str) -> Path | None:
    package, kind, name = _split_type(type_name)
    share = _share_directory(package)
    if share is None:
        return None
    path = share / kind / f'{name}{extension}'
    return path if path.is_file() else None


def _msg_dependencies(text: str, package: str) -> list[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    # rosbag2 keeps them in a std::set: sorted byte-wise.
    return sorted(found)


def message_definition(type_name: str) -> str:
    """The full ``ros2msg`` definition text of a message type, as rosbag2 stores it.

    The type's ``.msg`` text, then each dependency not yet written (depth first, dependencies of
    one type in sorted order), each introduced by a line of 80 ``=`` and ``MSG: pkg/Type``.

    Parameters
    ----------
    type_name : str
        ``'sensor_msgs/msg/JointState'`` (or ``'sensor_msgs/JointState'``).

    Returns
    -------
    str

    Raises
    ------
    FileNotFoundError
        If a ``.msg`` file is not installed under any ``share/<pkg>/msg`` directory.
    ValueError
        If the type name is malformed.
    """
    seen: set[str] = set()

    def text_of(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f'message definition of {type_name} nests too deeply')
        package, _, short = _split_type(name)
        path = _interface_file(name, '.msg')
        if path is None:
            raise FileNotFoundError(f'no {package}/msg/{short}.msg under any share/ directory')
        text = path.read_text(encoding='utf-8')
        for dependency in _msg_dependencies(text, package):
            if dependency not in seen:
                seen.add(dependency)
                text += f'\n{_SEPARATOR}\nMSG: {dependency}\n' + text_of(dependency, depth - 1)
        return text

    return text_of(type_name, 50)




def type_description_hash(type_name: str) -> str:
    """``RIHS01_...`` hash of an installed type, for writers without a ROS graph; ``''`` if unknown.

    The recorder takes the hash from the graph (``TopicEndpointInfo.topic_type_hash`` of the
    publishers); a bag written offline (tests, benchmarks) has no graph, so this reads the one
    rosidl generates next to the ``.msg`` file (``share/<pkg>/msg/<Type>.json``).
    """
    import json

    try:
        path = _interface_file(type_name, '.json')
        if path is None:
            return ''
        package, kind, name = _split_type(type_name)
        full = f'{package}/{kind}/{name}'
        for entry in json.loads(path.read_text(encoding='utf-8')).get('type_hashes', []):
            if entry.get('type_name') == full:
                return str(entry.get('hash_string', ''))
    except (OSError, ValueError, AttributeError):
        pass
    return ''


def _duration_dict(duration) -> dict[str, int]:
    nanoseconds = getattr(duration, 'nanoseconds', duration)
    nanoseconds = _INFINITE_NS if nanoseconds is None else int(nanoseconds)
    sec, nsec = divmod(nanoseconds, 1_000_000_000)
    return {'sec': sec, 'nsec': nsec}


def qos_profile_dict(profile) -> dict:
    """rosbag2's description of one QoS profile (an rclpy ``QoSProfile``, duck-typed).

    Policies are the rmw short names (``keep_last``, ``reliable``, ``transient_local``, ...,
    ``unknown``), durations ``{sec, nsec}`` with rmw's infinity ``{9223372036, 854775807}``.
    """
    def name(policy) -> str:
        key = getattr(policy, 'short_key', None)
        return str(key) if key else str(policy).lower()

    return {
        'history': name(profile.history),
        'depth': int(profile.depth),
        'reliability': name(profile.reliability),
        'durability': name(profile.durability),
        'deadline': _duration_dict(profile.deadline),
        'lifespan': _duration_dict(profile.lifespan),
        'liveliness': name(profile.liveliness),
        'liveliness_lease_duration': _duration_dict(profile.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions),
    }


def qos_profiles_yaml(profiles: Sequence[Mapping]) -> str:
    """The channel metadata ``offered_qos_profiles``: a YAML list laid out as yaml-cpp dumps it.

    An empty list (no publisher known) is ``[]``.
    """
    if not profiles:
        return '[]'
    lines = []
    for profile in profiles:
        prefix = '- '
        for key, value in profile.items():
            if isinstance(value, Mapping):
                lines.append(f'{prefix}{key}:')
                lines.extend(f'    {k}: {_yaml_scalar(v)}' for k, v in value.items())
            else:
                lines.append(f'{prefix}{key}: {_yaml_scalar(value)}')
            prefix = '  '
    return '\n'.join(lines)


def _yaml_scalar(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    return str(value)


def parse_qos_profiles(text: str) -> list[dict]:
    """Parse ``offered_qos_profiles`` (ours, rosbag2's of any version); ``[]`` if unusable."""
    try:
        value = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    if isinstance(value, list):
        return [v for v in value if isinstance(v, dict)]
    return []


def bagfile_information(file_name: str, topics: Sequence[Mapping], start: int, end: int,
                        ros_distro: str) -> str:
    """rosbag2's ``metadata.yaml`` content of one file (version :data:`METADATA_VERSION`).

    Parameters
    ----------
    file_name : str
        The file's name (``relative_file_paths``).
    topics : sequence of dict
        Per topic: ``name``, ``type``, ``offered_qos_profiles`` (list of dict),
        ``type_description_hash`` and ``message_count``.
    start, end : int
        First and last log time (ns); both 0 for a file without messages.
    ros_distro : str
        rosbag2's ``ros_distro``.
    """
    duration = end - start
    count = sum(int(t['message_count']) for t in topics)
    info = {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [{
            'topic_metadata': {
                'name': t['name'],
                'type': t['type'],
                'serialization_format': MESSAGE_ENCODING,
                'offered_qos_profiles': t['offered_qos_profiles'],
                'type_description_hash': t['type_description_hash'],
            },
            'message_count': t['message_count'],
        } for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name,
                   'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration},
                   'message_count': count}],
        'custom_data': None,
        'ros_distro': ros_distro,
    }
    return yaml.safe_dump(info, sort_keys=False, default_flow_style=False)
