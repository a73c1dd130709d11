"""The recorder's ROS parameters: their table, their validation and the default bag name.

Every parameter is read-only: it shapes the file being written. :data:`PARAMETERS` is the one
table the node declares, ``flm_bringup.params`` checks params files against and
``flm_tools.reference_docs`` documents.
"""

from __future__ import annotations

from datetime import datetime
from pathlib import Path

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.parameter import Parameter

from flm_core.errors import FlmUsageError
from flm_ros_common.ros_parameters import descriptor_for
from flm_ros_common.sample_tap import SAMPLE_TAP_SPEC
from flm_tools.recorder.topics import EXTRA_TOPICS, NODE_PARAMETERS_TOPIC
from flm_tools.recorder_status import split_path

__all__ = ['PARAMETERS', 'RecorderConfigError', 'default_bag_path', 'recorder_config']


class RecorderConfigError(FlmUsageError):
    """A recorder parameter is invalid (exit code 2)."""


def _string_param(value: str, description: str) -> tuple:
    return value, ParameterDescriptor(type=ParameterType.PARAMETER_STRING, read_only=True,
                                      description=description)


def _double_param(value: float, low: float, high: float, description: str) -> tuple:
    return float(value), ParameterDescriptor(
        type=ParameterType.PARAMETER_DOUBLE, read_only=True, description=description,
        floating_point_range=[FloatingPointRange(from_value=low, to_value=high, step=0.0)])


def _int_param(value: int, low: int, high: int, description: str) -> tuple:
    return int(value), ParameterDescriptor(
        type=ParameterType.PARAMETER_INTEGER, read_only=True, description=description,
        integer_range=[IntegerRange(from_value=low, to_value=high, step=0)])


#: name -> (default, descriptor). All read-only: they shape the file being written.
PARAMETERS = {
    'bag': _string_param('', "bag file (.mcap added if missing) or an existing directory; default "
                             "bags/flm_<timestamp>.mcap; an existing file is never overwritten"),
    'topics': (Parameter.Type.STRING_ARRAY, ParameterDescriptor(
        type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True,
        description='record only these topics (relative names resolve in the node namespace) '
                    f"instead of every flm/ topic; {', '.join((NODE_PARAMETERS_TOPIC, *EXTRA_TOPICS[:-1]))} "
                    f'and {EXTRA_TOPICS[-1]} are always recorded')),
    'max_duration': _double_param(0.0, 0.0, 1.0e7, 'start a new file after this much log time '
                                                    '(s); 0 = never'),
    'max_size': _int_param(0, 0, 2 ** 62, 'start a new file after this many bytes; 0 = never'),
    'chunk_interval': _double_param(1.0, 0.01, 60.0, 'longest time (s, wall) a received message '
                                                      'waits in memory before its chunk is '
                                                      'written: the loss bound on SIGKILL'),
    'chunk_size': _int_param(4 << 20, 1024, 1 << 30, 'a chunk is written once it holds this many '
                                                      'bytes (uncompressed)'),
    'compression': _string_param('zstd', 'chunk compression: zstd, lz4 or none'),
    'discovery_period': _double_param(0.1, 0.01, 60.0, 'how often the graph is searched for new '
                                                        'topics (s)'),
    'scene_rate': _double_param(20.0, 0.0, 10000.0, 'drawings of the rig per second of sim time '
                                'written to flm/rig_markers (visualization_msgs/MarkerArray, from '
                                'the URDF and flm/joint_states) for the 3D view of the bag; 0 = '
                                'none'),
    'sample_tap': (SAMPLE_TAP_SPEC.default, descriptor_for(SAMPLE_TAP_SPEC)),
    'qos_depth': _int_param(10000, 1, 1_000_000, 'history depth of the subscriptions: messages '
                                                 'the middleware holds while the node is busy'),
}


def default_bag_path(directory: str | Path = 'bags', now: datetime | None = None) -> Path:
    """``<directory>/flm_<YYYYmmdd-HHMMSS>.mcap``, with ``_1``, ``_2``... if that exists."""
    stamp = (now or datetime.now()).strftime('%Y%m%d-%H%M%S')
    base = Path(directory) / f'flm_{stamp}'
    path, n = base.with_suffix('.mcap'), 0
    while path.exists() or split_path(path, 0).exists():
        n += 1
        path = Path(f'{base}_{n}.mcap')
    return path


def recorder_config(values: dict, namespace: str) -> dict:
    """The declared parameter values, checked, with the derived ``path`` and ``split``.

    Parameters
    ----------
    values : dict
        ``{name: value}`` of every entry of :data:`PARAMETERS`.
    namespace : str
        The node's namespace: relative names in ``topics`` resolve in it.

    Returns
    -------
    dict
        ``values`` with ``topics`` resolved to absolute names, ``path`` (the bag file, or the
        base name of a split bag's files) and ``split`` (whether files are split).

    Raises
    ------
    RecorderConfigError
        For a compression other than zstd, lz4 or none, or an invalid topic name.
    """
    if values['compression'] not in ('zstd', 'lz4', 'none'):
        raise RecorderConfigError(f"parameter 'compression' = {values['compression']!r} must "
                                  'be zstd, lz4 or none')
    topics = values['topics'] or []
    resolved = []
    for topic in topics:
        if not topic or not all(c.isalnum() or c in '_/~' for c in topic):
            raise RecorderConfigError(f"parameter 'topics' has an invalid topic name {topic!r}")
        resolved.append(topic if topic.startswith('/') else namespace.rstrip('/') + '/' + topic)
    values['topics'] = resolved
    bag = values['bag']
    if not bag:
        path = default_bag_path()
    else:
        path = Path(bag).expanduser()
        if path.is_dir():
            path = default_bag_path(path)
        elif path.suffix != '.mcap':
            path = path.with_name(path.name + '.mcap')
    values['path'] = path
    values['split'] = values['max_duration'] > 0.0 or values['max_size'] > 0
    return values
