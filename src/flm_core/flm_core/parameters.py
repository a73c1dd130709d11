"""Parameter specifications shared by the core, the command line and the ROS nodes.

A :class:`ParameterSpec` names one setting, its type, default, inclusive range and meaning. The same
specs are used three ways, so a name means the same thing everywhere:

* the ROS nodes declare each spec as a parameter with a ``ParameterDescriptor`` (see
  :mod:`flm_ros_common.ros_parameters`);
* ``flm sim --set NAME=VALUE`` parses and validates values against them;
* the core builds its typed objects from a plain ``{name: value}`` mapping.

This module has no rclpy import.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from flm_core.errors import FlmParameterError

__all__ = [
    'FlmParameterError',
    'ParameterSpec',
    'SpecTable',
    'parse_value',
]


@dataclass(frozen=True)
class ParameterSpec:
    """One named setting with its type, default, inclusive range and meaning.

    Parameters
    ----------
    name : str
        Parameter name, e.g. ``'switching_gain'`` or ``'uncertainty.k_stiff'``.
    default : bool, int, float, str or list of float
        Default value; its Python type fixes the parameter type.
    description : str
        What the setting means, with units.
    low, high : float, optional
        Inclusive bounds for numbers (each element of a float list).
    choices : sequence of str, optional
        Allowed values of a string parameter.
    length : int, optional
        Required length of a float-list parameter.
    read_only : bool
        True if the setting cannot change while a node runs.
    open_low, open_high : bool
        True if the bound itself is excluded (e.g. the SMC exponent in (0, 1)).
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None
    read_only: bool = False
    open_low: bool = False
    open_high: bool = False

    @property
    def kind(self) -> str:
        """The parameter type: ``'bool'``, ``'int'``, ``'float'``, ``'str'`` or ``'float_list'``."""
        value = self.default
        if isinstance(value, bool):
            return 'bool'
        if isinstance(value, int):
            return 'int'
        if isinstance(value, float):
            return 'float'
        if isinstance(value, str):
            return 'str'
        return 'float_list'

    def range_text(self) -> str:
        """Human-readable allowed values, as used in error messages and the README."""
        if self.choices:
            return 'one of ' + ', '.join(self.choices)
        if self.kind == 'bool':
            return 'true or false'
        if self.low is None and self.high is None:
            return 'any finite value' if self.kind in ('float', 'float_list') else 'any'
        lo = '(' if self.open_low else '['
        hi = ')' if self.open_high else ']'
        text = f'{lo}{_fmt(self.low)}, {_fmt(self.high, "inf")}{hi}'
        if self.kind == 'float_list':
            count = f'{self.length} ' if self.length else ''
            return f'{count}finite values, each in {text}'
        return text

    def validate(self, value: Any) -> Any:
        """Return ``value`` converted to this spec's type, or raise.

        Raises
        ------
        FlmParameterError
            If the type is wrong, a number is NaN or infinite, outside the range, or a string
            is not one of the choices. The message names the parameter and its allowed values.
        """
        kind = self.kind
        if kind == 'bool':
            if not isinstance(value, bool):
                raise self._error(value, 'must be a bool')
            return value
        if kind == 'str':
            if not isinstance(value, str):
                raise self._error(value, 'must be a string')
            if self.choices and value not in self.choices:
                raise self._error(value, f'must be {self.range_text()}')
            return value
        if kind == 'int':
            if isinstance(value, bool) or not isinstance(value, int):
                raise self._error(value, 'must be an integer')
            self._check_number(value, value)
            return int(value)
        if kind == 'float':
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self._error(value, 'must be a number')
            self._check_number(float(value), value)
            return float(value)
        if isinstance(value, (str, bytes)) or not isinstance(value, Iterable):
            raise self._error(value, 'must be a list of numbers')
        items = list(value)
        if self.length is not None and len(items) != self.length:
            raise self._error(value, f'must have exactly {self.length} elements')
        out = []
        for item in items:
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise self._error(value, 'must be a list of numbers')
            self._check_number(float(item), value)
            out.append(float(item))
        return out

    def _check_number(self, number: float, shown: Any) -> None:
        if isinstance(number, float) and not math.isfinite(number):
            raise self._error(shown, f'must be finite, allowed {self.range_text()}')
        too_low = self.low is not None and (
            number <= self.low if self.open_low else number < self.low)
        too_high = self.high is not None and (
            number >= self.high if self.open_high else number > self.high)
        if too_low or too_high:
            raise self._error(shown, f'is outside the allowed range {self.range_text()}')

    def _error(self, value: Any, why: str) -> FlmParameterError:
        return FlmParameterError(f"parameter '{self.name}' = {value!r} {why}")


@dataclass(frozen=True)
class SpecTable:
    """An ordered collection of :class:`ParameterSpec` with lookup and validation.

    Parameters
    ----------
    specs : sequence of ParameterSpec
        The specs, names unique.
    """

    specs: Sequence[ParameterSpec]
    _by_name: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        by_name = {}
        for spec in self.specs:
            if spec.name in by_name:
                raise ValueError(f'duplicate parameter spec {spec.name!r}')
            by_name[spec.name] = spec
        object.__setattr__(self, '_by_name', by_name)

    def __iter__(self):
        return iter(self.specs)

    def __contains__(self, name: str) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> ParameterSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise FlmParameterError(
                f"unknown parameter '{name}'; known: {', '.join(sorted(self._by_name))}"
            ) from None

    def __add__(self, other: SpecTable) -> SpecTable:
        return SpecTable(list(self.specs) + list(other.specs))

    def defaults(self) -> dict[str, Any]:
        """Return ``{name: default}`` for every spec (lists copied)."""
        return {s.name: (list(s.default) if s.kind == 'float_list' else s.default)
                for s in self.specs}

    def resolve(self, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Return the defaults updated with validated ``overrides``.

        Raises
        ------
        FlmParameterError
            For an unknown name or an invalid value.
        """
        values = self.defaults()
        for name, value in (overrides or {}).items():
            values[name] = self[name].validate(value)
        return values


def parse_value(spec: ParameterSpec, text: str) -> Any:
    """Parse command-line text for ``spec`` with ``ros2 param set`` rules, then validate it.

    ``5`` is an integer and ``5.0`` a float, as in ``ros2 param set``; an integer is accepted for
    a float parameter on the command line only, where there is no ambiguity. Lists are written
    ``[0.1, 0, 0, 0]``; booleans ``true``/``false``.

    Raises
    ------
    FlmParameterError
        If the text does not parse or the value is invalid.
    """
    kind = spec.kind
    raw = text.strip()
    try:
        if kind == 'bool':
            lowered = raw.lower()
            if lowered not in ('true', 'false'):
                raise ValueError
            value: Any = lowered == 'true'
        elif kind == 'int':
            value = int(raw)
        elif kind == 'float':
            value = float(raw)
        elif kind == 'str':
            value = raw
        else:
            inner = raw[1:-1] if raw.startswith('[') and raw.endswith(']') else raw
            value = [float(part) for part in inner.split(',') if part.strip()]
    except ValueError:
        raise FlmParameterError(
            f"parameter '{spec.name}' = {text!r} does not parse; allowed {spec.range_text()}"
        ) from None
    return spec.validate(value)


def _fmt(number: float | None, missing: str = '-inf') -> str:
    if number is None:
        return missing
    if isinstance(number, int) or float(number).is_integer() and abs(number) >= 1e6:
        return f'{int(number)}'
    return f'{number:g}'
