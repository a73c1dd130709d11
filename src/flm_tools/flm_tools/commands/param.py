"""``flm param list|get|set NODE [NAME [VALUE]]``: ``ros2 param`` for machines without ros2cli.

A thin wrapper over rclpy's parameter client with the same syntax, value typing and messages as
``ros2 param``: the value is read as YAML, so ``8.0`` is a double, ``8`` an integer, ``true`` a bool
and ``[0.1, 0.0]`` a double array; a double parameter refuses an integer, as in ROS 2.
"""

from __future__ import annotations

import yaml

HELP = 'list, get or set parameters of a running node (same rules as ros2 param)'

#: Longest ``--timeout`` (s) accepted.
MAX_TIMEOUT = 3600.0


def add_arguments(parser) -> None:
    """Add the ``flm param`` arguments."""
    parser.add_argument('verb', choices=('list', 'get', 'set', 'describe'))
    parser.add_argument('node', help='fully qualified node name, e.g. /ismc_node')
    parser.add_argument('name', nargs='?', help='parameter name')
    parser.add_argument('value', nargs='?', help='new value (YAML), for set')
    parser.add_argument('--timeout', type=float, default=5.0,
                        help='seconds to wait for the node, in (0, 3600] (default 5)')


def parameter_value_from_text(text: str):
    """``rcl_interfaces/ParameterValue`` from command-line text, typed like ``ros2 param set``."""
    from rcl_interfaces.msg import ParameterType, ParameterValue

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        value = text
    out = ParameterValue()
    if isinstance(value, bool):
        out.type, out.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        out.type, out.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        out.type, out.double_value = ParameterType.PARAMETER_DOUBLE, value
    elif isinstance(value, list) and value and all(isinstance(v, bool) for v in value):
        out.type, out.bool_array_value = ParameterType.PARAMETER_BOOL_ARRAY, value
    elif isinstance(value, list) and value and all(
            isinstance(v, int) and not isinstance(v, bool) for v in value):
        out.type, out.integer_array_value = ParameterType.PARAMETER_INTEGER_ARRAY, value
    elif isinstance(value, list) and value and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        if not all(isinstance(v, float) for v in value):
            # ros2 param treats a mixed list as strings; keep its rule.
            out.type, out.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, [
                str(v) for v in value]
        else:
            out.type, out.double_array_value = ParameterType.PARAMETER_DOUBLE_ARRAY, value
    elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
        out.type, out.string_array_value = ParameterType.PARAMETER_STRING_ARRAY, value
    else:
        out.type, out.string_value = ParameterType.PARAMETER_STRING, text
    return out


def describe_value(value) -> str:
    """Text of a ParameterValue as ``ros2 param get`` prints it."""
    from rcl_interfaces.msg import ParameterType

    kinds = {
        ParameterType.PARAMETER_BOOL: ('Boolean value is:', value.bool_value),
        ParameterType.PARAMETER_INTEGER: ('Integer value is:', value.integer_value),
        ParameterType.PARAMETER_DOUBLE: ('Double value is:', value.double_value),
        ParameterType.PARAMETER_STRING: ('String value is:', value.string_value),
        ParameterType.PARAMETER_BYTE_ARRAY: ('Byte values are:', list(value.byte_array_value)),
        ParameterType.PARAMETER_BOOL_ARRAY: ('Boolean values are:', list(value.bool_array_value)),
        ParameterType.PARAMETER_INTEGER_ARRAY: ('Integer values are:',
                                                list(value.integer_array_value)),
        ParameterType.PARAMETER_DOUBLE_ARRAY: ('Double values are:',
                                               list(value.double_array_value)),
        ParameterType.PARAMETER_STRING_ARRAY: ('String values are:',
                                               list(value.string_array_value)),
    }
    if value.type not in kinds:
        return 'Parameter not set.'
    label, shown = kinds[value.type]
    return f'{label} {shown}'


def run(args) -> int:
    """Run ``flm param``."""
    import math

    import rclpy
    from rclpy.parameter_client import AsyncParameterClient

    from flm_core.errors import FlmUsageError
    from flm_ros_common.startup import init_ros

    if args.verb in ('get', 'set', 'describe') and not args.name:
        raise FlmUsageError(f'param {args.verb} needs a parameter NAME')
    if args.verb == 'set' and args.value is None:
        raise FlmUsageError('param set needs a VALUE')
    # NaN would make every wait end at once, and the node look absent.
    if not (math.isfinite(args.timeout) and 0.0 < args.timeout <= MAX_TIMEOUT):
        raise FlmUsageError(f'--timeout {args.timeout!r} must be in (0, {MAX_TIMEOUT:g}] s')
    init_ros([])
    node = rclpy.create_node('_flm_param_client', start_parameter_services=False)
    try:
        client = AsyncParameterClient(node, args.node)
        if not client.wait_for_services(timeout_sec=args.timeout):
            raise FlmUsageError(f'node {args.node!r} not found (no parameter services within '
                                f'{args.timeout:g} s; is it running on ROS_DOMAIN_ID?)')

        def wait(future):
            rclpy.spin_until_future_complete(node, future, timeout_sec=args.timeout)
            if not future.done():
                raise FlmUsageError(f'node {args.node!r} did not answer within {args.timeout:g} s')
            return future.result()

        if args.verb == 'list':
            names = sorted(wait(client.list_parameters()).result.names)
            for name in names:
                print(f'  {name}')
            return 0
        if args.verb == 'get':
            values = wait(client.get_parameters([args.name])).values
            if not values or values[0].type == 0:
                print('Parameter not set.')
                return 1
            print(describe_value(values[0]))
            return 0
        if args.verb == 'describe':
            descriptors = wait(client.describe_parameters([args.name])).descriptors
            for d in descriptors:
                print(f'Parameter name: {d.name}\n  Type: {d.type}\n  Description: {d.description}')
                for r in d.floating_point_range:
                    print(f'  Constraints:\n    Min value: {r.from_value}\n    Max value: {r.to_value}')
                for r in d.integer_range:
                    print(f'  Constraints:\n    Min value: {r.from_value}\n    Max value: {r.to_value}')
                if d.read_only:
                    print('  Read only: true')
            return 0
        from rcl_interfaces.msg import Parameter as ParameterMsg

        request = ParameterMsg(name=args.name, value=parameter_value_from_text(args.value))
        result = wait(client.set_parameters([request])).results[0]
        if result.successful:
            print('Set parameter successful')
            return 0
        print('Setting parameter failed' + (f': {result.reason}' if result.reason else ''))
        return 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
