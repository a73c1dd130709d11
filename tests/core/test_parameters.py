"""Parameter specs: every finite in-range value accepted, anything else refused naming the parameter."""
from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flm_core.errors import FlmParameterError
from flm_core.parameters import ParameterSpec, SpecTable, parse_value
from flm_core.simulation import all_specs

SETTINGS = settings(deadline=None, database=None, max_examples=100)
SPECS = list(all_specs('paper'))
NUMERIC = [s for s in SPECS if s.kind in ('float', 'int', 'float_list')]


def in_range(spec: ParameterSpec):
    """Strategy for one valid element of a numeric spec (open bounds excluded)."""
    if spec.kind == 'int':
        return st.integers(int(spec.low), int(spec.high))
    return st.floats(spec.low, spec.high, allow_nan=False, allow_infinity=False,
                     exclude_min=spec.open_low, exclude_max=spec.open_high)


def value_for(spec: ParameterSpec, element):
    return [element] * spec.length if spec.kind == 'float_list' else element


@SETTINGS
@given(data=st.data())
def test_any_finite_in_range_value_is_accepted(data):
    spec = data.draw(st.sampled_from(NUMERIC), label='spec')
    element = data.draw(in_range(spec), label='value')
    got = spec.validate(value_for(spec, element))
    expected = value_for(spec, float(element) if spec.kind != 'int' else element)
    assert got == expected


@SETTINGS
@given(data=st.data())
def test_out_of_range_values_are_refused_naming_the_parameter(data):
    spec = data.draw(st.sampled_from(NUMERIC), label='spec')
    below = st.floats(max_value=spec.low, exclude_max=not spec.open_low, allow_nan=False,
                      allow_infinity=False, min_value=spec.low - 1e6)
    above = st.floats(min_value=spec.high, exclude_min=not spec.open_high, allow_nan=False,
                      allow_infinity=False, max_value=spec.high + 1e6)
    element = data.draw(st.one_of(below, above), label='value')
    if spec.kind == 'int':
        element = math.floor(element) if element < spec.low else math.ceil(element)
    with pytest.raises(FlmParameterError, match=rf"^parameter '{spec.name}' = .* outside the allowed range"):
        spec.validate(value_for(spec, element))


@pytest.mark.parametrize('spec', [s for s in NUMERIC if s.kind != 'int'], ids=lambda s: s.name)
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf], ids=['nan', 'inf', '-inf'])
def test_non_finite_values_are_refused_naming_the_parameter(spec, bad):
    with pytest.raises(FlmParameterError, match=rf"^parameter '{spec.name}' = .* must be finite"):
        spec.validate(value_for(spec, bad))


@pytest.mark.parametrize('spec', [s for s in SPECS if s.kind == 'float_list'], ids=lambda s: s.name)
def test_wrong_list_length_is_refused(spec):
    with pytest.raises(FlmParameterError, match=rf"'{spec.name}' .* exactly {spec.length} elements"):
        spec.validate([0.0] * (spec.length + 1))


@pytest.mark.parametrize('spec', [s for s in SPECS if s.kind == 'str'], ids=lambda s: s.name)
def test_unknown_choice_is_refused_listing_the_choices(spec):
    with pytest.raises(FlmParameterError, match=rf"'{spec.name}' = 'bogus' must be one of "
                                                rf"{', '.join(spec.choices)}$"):
        spec.validate('bogus')


@pytest.mark.parametrize('spec,value', [
    (ParameterSpec('n', 3, 'an int', 0, 10), 3.0),
    (ParameterSpec('n', 3, 'an int', 0, 10), True),
    (ParameterSpec('x', 1.0, 'a float', 0.0, 2.0), '1.0'),
    (ParameterSpec('x', 1.0, 'a float', 0.0, 2.0), False),
    (ParameterSpec('b', True, 'a bool'), 1),
    (ParameterSpec('v', [0.0, 0.0], 'a list', -1.0, 1.0, length=2), [0.0, 'a']),
], ids=['int-float', 'int-bool', 'float-str', 'float-bool', 'bool-int', 'list-str'])
def test_wrong_types_are_refused(spec, value):
    with pytest.raises(FlmParameterError, match=rf"^parameter '{spec.name}'"):
        spec.validate(value)


def test_unknown_name_is_refused_by_name():
    with pytest.raises(FlmParameterError, match="unknown parameter 'bogus'; known: "):
        all_specs()['bogus']
    with pytest.raises(FlmParameterError, match="unknown parameter 'bogus'"):
        all_specs().resolve({'bogus': 1.0})


def test_duplicate_names_are_refused():
    with pytest.raises(ValueError, match="duplicate parameter spec 'a'"):
        SpecTable([ParameterSpec('a', 1.0, ''), ParameterSpec('a', 2.0, '')])


@pytest.mark.parametrize('name,text,expected', [
    ('switching_gain', '5', 5.0),
    ('switching_gain', '5.5', 5.5),
    ('initial_state', '[0.1, 0, 0, 0]', [0.1, 0.0, 0.0, 0.0]),
    ('anti_windup', 'False', False),
    ('law', 'paper', 'paper'),
    ('encoder.counts_per_rev', '4096', 4096),
])
def test_parse_value_follows_ros2_param_set(name, text, expected):
    assert parse_value(all_specs()[name], text) == expected


@pytest.mark.parametrize('name,text,why', [
    ('switching_gain', 'five', 'does not parse'),
    ('encoder.counts_per_rev', '4096.0', 'does not parse'),
    ('anti_windup', 'yes', 'does not parse'),
    ('exponent', '1.0', 'outside the allowed range \\(0, 1\\)'),
    ('switching_gain', '-1', 'outside the allowed range \\[0, 10000\\]'),
    ('lambda', 'nan', 'must be finite'),
    ('initial_state', '[0.1, 0]', 'exactly 4 elements'),
])
def test_parse_value_refuses_bad_text_naming_the_parameter(name, text, why):
    with pytest.raises(FlmParameterError, match=rf"^parameter '{name}' = .*{why}"):
        parse_value(all_specs()[name], text)
