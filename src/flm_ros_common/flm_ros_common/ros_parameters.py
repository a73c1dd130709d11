"""ROS parameter plumbing shared by every flm node: specs -> declared parameters, validation, snapshots.

:func:`declare_specs` declares each :class:`~flm_core.parameters.ParameterSpec` with a
``ParameterDescriptor`` (description, ``FloatingPointRange``/``IntegerRange``, read-only flag), so
``ros2 param describe`` shows the same meaning and range as ``flm sim --help``.
:class:`ParameterGuard` validates runtime changes in ``add_on_set_parameters_callback`` (NaN, inf,
list lengths, choices and cross-parameter rules that the descriptor cannot express) and applies
accepted ones in a post-set callback, then publishes the node's full parameter set on
``flm/node_parameters`` (transient local) so a recorder that joins late still learns the
configuration.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterEvent,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter

from flm_core.errors import FlmParameterError
from flm_core.parameters import ParameterSpec, SpecTable
from flm_ros_common.interface import TOPICS
from flm_ros_common.qos import topic_qos

__all__ = [
    'node_options',
    'NODE_PARAMETERS_QOS',
    'descriptor_for',
    'declare_specs',
    'ParameterGuard',
]

#: Latched: a subscriber that joins later gets the newest snapshot of each node.
NODE_PARAMETERS_QOS = topic_qos('node_parameters')

_TYPES = {
    'bool': ParameterType.PARAMETER_BOOL,
    'int': ParameterType.PARAMETER_INTEGER,
    'float': ParameterType.PARAMETER_DOUBLE,
    'str': ParameterType.PARAMETER_STRING,
    'float_list': ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def descriptor_for(spec: ParameterSpec) -> ParameterDescriptor:
    """``ParameterDescriptor`` of a spec: type, description with range, bounds, read-only."""
    descriptor = ParameterDescriptor(
        name=spec.name, type=_TYPES[spec.kind], read_only=spec.read_only,
        description=f'{spec.description}; allowed {spec.range_text()}')
    if spec.choices:
        descriptor.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    if spec.kind == 'float' and (spec.low is not None or spec.high is not None):
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low if spec.low is not None else -1.0e308),
            to_value=float(spec.high if spec.high is not None else 1.0e308), step=0.0)]
    elif spec.kind == 'int' and (spec.low is not None or spec.high is not None):
        descriptor.integer_range = [IntegerRange(
            from_value=int(spec.low if spec.low is not None else -(2 ** 63)),
            to_value=int(spec.high if spec.high is not None else 2 ** 63 - 1), step=0)]
    return descriptor


def declare_specs(node: Node, specs: Iterable[ParameterSpec]) -> dict:
    """Declare every spec on ``node`` and return ``{name: value}`` (validated).

    Values given with ``--ros-args -p`` or a params file override the defaults; an invalid one
    raises at start-up, as a bad default should.

    Raises
    ------
    FlmParameterError
        If a given value is invalid (NaN, out of range, wrong list length, unknown choice).
    """
    values = {}
    overrides = node._parameter_overrides
    for spec in specs:
        given = overrides.get(spec.name)
        if (spec.kind == 'float' and given is not None
                and given.type_ == Parameter.Type.INTEGER):
            # `-p stop_time:=10` is what people type; YAML and the CLI make it an integer.
            overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE, float(given.value))
        if node.has_parameter(spec.name):
            value = node.get_parameter(spec.name).value
        else:
            try:
                value = node.declare_parameter(spec.name, spec.default, descriptor_for(spec)).value
            except InvalidParameterTypeException:
                raise FlmParameterError(
                    f'{spec.name}: expected {_KIND_NAMES.get(spec.kind, spec.kind)}, got '
                    f'{given.value!r} ({spec.description})') from None
            except InvalidParameterValueException:
                # rclpy's own check of the descriptor's bounds refused the given value: say it
                # as the spec does (the parameter, the value, its allowed range), in one line.
                raise _range_error(spec, given.value) from None
        values[spec.name] = spec.validate(_plain(value))
    return values


def _range_error(spec: ParameterSpec, value) -> FlmParameterError:
    """The spec's own refusal of ``value`` (or a generic one naming the range)."""
    try:
        spec.validate(_plain(value))
    except FlmParameterError as error:
        return error
    return FlmParameterError(f"parameter '{spec.name}' = {value!r} is outside the allowed range "
                             f'{spec.range_text()} ({spec.description})')


_KIND_NAMES = {'float': 'a number', 'int': 'an integer', 'bool': 'true or false',
               'str': 'a string', 'float_list': 'a list of numbers'}


def _plain(value):
    """Convert rclpy arrays (``array.array``) to the lists that specs validate."""
    if hasattr(value, 'tolist') and not isinstance(value, (str, bytes)):
        return value.tolist()
    return value


class ParameterGuard:
    """Validate and apply runtime parameter changes for one node.

    Parameters
    ----------
    node : Node
        The node whose parameters are guarded.
    specs : SpecTable
        Specs of the parameters the node declared.
    check : callable, optional
        ``check(values)`` with the full candidate ``{name: value}``; raises
        :class:`FlmParameterError` to reject (cross-parameter rules, e.g. building the core object).
    apply : callable, optional
        ``apply(changed, values)`` after an accepted change, with only the changed names.
    publish_snapshots : bool
        Publish the full parameter set on ``flm/node_parameters`` now and after each change.
    stamp : callable, optional
        ``stamp() -> builtin_interfaces/Time`` of a snapshot; the node clock's now by default. A
        controller gives the first sample time the parameters apply to, so a recorded run can
        be replayed with each change at its sample (:mod:`flm_core.law_replay`).

    Attributes
    ----------
    values : dict
        The parameters in force.
    requests, accepted : int
        Change requests received through the parameter services, and those applied.
    """

    def __init__(self, node: Node, specs: SpecTable, values: Mapping[str, object],
                 check: Callable | None = None, apply: Callable | None = None,
                 publish_snapshots: bool = True, stamp: Callable | None = None) -> None:
        self._node = node
        self._stamp = stamp or (lambda: node.get_clock().now().to_msg())
        self._specs = specs
        self.values = dict(values)
        self._check = check
        self._apply = apply
        self.requests = 0
        self.accepted = 0
        self._open_request = None
        self._publisher = None
        if publish_snapshots:
            self._publisher = node.create_publisher(
                ParameterEvent, TOPICS['node_parameters'], NODE_PARAMETERS_QOS)
        node.add_pre_set_parameters_callback(self._on_pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._on_post_set)
        self.publish_snapshot()

    @property
    def rejected(self) -> int:
        """Change requests refused, by rclpy (wrong type, out of range, read-only, undeclared name)
        or by the specs.
        """
        return self.requests - self.accepted

    def _on_pre_set(self, parameters: list[Parameter]) -> list[Parameter]:
        # The one hook every set request passes, also those rclpy refuses before _on_set. rclpy
        # hands the same Parameter objects on to _on_post_set if the request is applied;
        # declare_parameter() skips this hook, so its post-set call is not taken for a request.
        self.requests += 1
        self._open_request = parameters[0] if parameters else None
        unknown = [p.name for p in parameters if not self._node.has_parameter(p.name)]
        if unknown:
            # rclpy's reason for these lists no names (Jazzy: "undeclared parameter(s): []").
            self._node.get_logger().warning(
                f"rejected parameter change: no parameter {', '.join(map(repr, unknown))} on this node")
        return parameters

    def _on_set(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        try:
            for parameter in parameters:
                if parameter.name not in self._specs:
                    continue  # use_sim_time and other rclpy-owned parameters
                spec = self._specs[parameter.name]
                if spec.read_only:
                    raise FlmParameterError(
                        f"parameter '{spec.name}' is read-only while the node runs; restart the "
                        'node with --ros-args -p NAME:=VALUE to change it')
                candidate[spec.name] = spec.validate(_plain(parameter.value))
            if self._check is not None:
                self._check(candidate)
        except FlmParameterError as error:
            self._node.get_logger().warning(f'rejected parameter change: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _on_post_set(self, parameters: list[Parameter]) -> None:
        if parameters and parameters[0] is self._open_request:
            self._open_request = None
            self.accepted += 1
        changed = {}
        for parameter in parameters:
            if parameter.name in self._specs:
                value = self._specs[parameter.name].validate(_plain(parameter.value))
                changed[parameter.name] = value
        if not changed:
            return
        self.values.update(changed)
        if self._apply is not None:
            self._apply(changed, dict(self.values))
        text = ', '.join(f'{name}={value!r}' for name, value in changed.items())
        self._node.get_logger().info(f'parameters changed: {text}')
        self.publish_snapshot()

    def publish_snapshot(self) -> None:
        """Publish every parameter of the node on ``flm/node_parameters``."""
        if self._publisher is None:
            return
        event = ParameterEvent()
        event.stamp = self._stamp()
        event.node = self._node.get_fully_qualified_name()
        names = sorted(self._node.list_parameters([], 0).names)
        event.new_parameters = [self._node.get_parameter(name).to_parameter_msg() for name in names]
        self._publisher.publish(event)


def node_options(settings: Mapping[str, object], parameter_names: Iterable[str]) -> dict:
    """``Node.__init__`` keyword arguments from a constructor's ``**settings``.

    Settings named in ``parameter_names`` become ``parameter_overrides`` (after any given
    explicitly), so a test or a composition can build the node with its parameters as keywords;
    the rest (``context``, ``namespace``, ...) are passed on to ``Node`` as they are.
    """
    names = set(parameter_names)
    options = {k: v for k, v in settings.items() if k not in names}
    overrides = [Parameter(k, value=v) for k, v in settings.items() if k in names]
    if overrides:
        options['parameter_overrides'] = list(options.get('parameter_overrides', [])) + overrides
    return options
