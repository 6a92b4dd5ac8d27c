"""Tests of the run-time rule for safety limits: tighten, never loosen."""

import math

import pytest
from subdive_ros.control.limits import HIGHER, loosening, LOWER


@pytest.mark.parametrize('safer, current, proposed', [
    (LOWER, 2.5e-5, 1e-5), (LOWER, 1500.0, 900.0), (LOWER, 1.0, 1.0),
    (HIGHER, 0.0, 0.3), (HIGHER, 0.2, 0.2), (LOWER, 5, 3)])
def test_a_tightening_or_no_change_is_accepted(safer, current, proposed):
    assert loosening('limit', current, proposed, safer) is None


@pytest.mark.parametrize('safer, current, proposed', [
    (LOWER, 2.5e-5, 5e-5), (LOWER, 1500.0, 11000.0), (HIGHER, 0.3, 0.0),
    (LOWER, 1.0, 1.0 + 1e-12)])
def test_a_loosening_is_refused_with_the_direction_and_the_values(safer, current, proposed):
    reason = loosening('limit', current, proposed, safer)
    verb = 'lowered' if safer == LOWER else 'raised'
    assert reason is not None and f'may only be {verb}' in reason
    assert repr(proposed) in reason and repr(current) in reason


@pytest.mark.parametrize('proposed', [math.nan, math.inf, -math.inf, 'low', None, True])
def test_a_value_that_is_not_a_finite_number_is_refused(proposed):
    assert 'not a finite number' in loosening('limit', 1.0, proposed, LOWER)


def test_an_unknown_direction_is_a_programming_error():
    with pytest.raises(ValueError, match='safer'):
        loosening('limit', 1.0, 0.5, 'smaller')
