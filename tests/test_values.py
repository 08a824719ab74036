"""testbed.optimal.values: the one parser of values and ranges (CLI flags and study YAML)."""

import math

import pytest

from testbed.errors import RequestError
from testbed.optimal.values import inclusive_range, parse_value, parse_values
from testbed.studies.explore import _grid


@pytest.mark.parametrize(
    "text, kind, expected",
    [("30deg", "angle", math.radians(30)), ("0.5 rad", "angle", 0.5), ("-0.25", "angle", -0.25),
     ("200ms", "time", 0.2), ("1.5s", "time", 1.5), ("1e-3", "number", 1e-3)],
)
def test_one_value_in_si(text, kind, expected):
    assert parse_value(text, "x", kind) == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize(
    "text, kind, fragment",
    [("30deg", "time", "wrong unit for a time"), ("1s", "angle", "wrong unit for an angle"),
     ("5deg", "number", "wrong unit for a plain number"), ("30", "angle", "read as radians"),
     ("fast", "time", "cannot read 'fast'"), ("1:2", "number", "START:STOP:STEP"),
     ("1:0.1:0.1", "time", "START <= STOP"), ("0:1:0", "number", "STEP > 0"), (",", "number", "no values")],
)
def test_bad_values_are_request_errors(text, kind, fragment):
    parse = parse_values if ":" in text or "," in text else parse_value
    with pytest.raises(RequestError, match=fragment):
        parse(text, "--x", kind)


def test_ranges_include_stop_and_count_by_hand():
    # 0.1, 0.2, ..., 1.0: ten values, stop included despite floating-point steps
    assert parse_values("0.1:1.0:0.1", "--tf", "time") == pytest.approx([0.1 * i for i in range(1, 11)], abs=1e-12)
    assert parse_values("10:50:10deg", "--q0", "angle") == pytest.approx([math.radians(v) for v in (10, 20, 30, 40, 50)])
    assert parse_values("100:300:100ms", "--tf", "time") == pytest.approx([0.1, 0.2, 0.3])
    assert parse_values("0.1, 0.25,0.5", "--tf", "time") == [0.1, 0.25, 0.5]
    assert inclusive_range(5, 30, 5) == [5.0, 10.0, 15.0, 20.0, 25.0, 30.0]
    assert inclusive_range(1, 1, 0.5) == [1.0]


def test_study_grids_read_ranges_through_the_same_parser():
    assert _grid("5:30:5", "parameters.S.K") == inclusive_range(5, 30, 5)
    assert _grid("5 : 30 : 5", "parameters.S.K") == inclusive_range(5, 30, 5)
    assert _grid(2, "x") == [2.0] and _grid([1, 2.5], "x") == [1.0, 2.5]
    with pytest.raises(RequestError, match="study: parameters.S.K"):
        _grid("30:5:5", "parameters.S.K")  # a reversed range was silently empty before
    with pytest.raises(RequestError, match="list of numbers"):
        _grid([True], "x")


def test_a_range_may_carry_its_unit_on_each_part():
    """`--q0 10deg:30deg:10deg` was refused (only `10:30:10deg` was read)."""
    import math

    assert [round(math.degrees(v), 9) for v in parse_values("10deg:30deg:10deg", "--q0", "angle")] == [10.0, 20.0, 30.0]
    assert parse_values("0.5s:1s:100ms", "--tf", "time") == pytest.approx([0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    assert parse_values("10:30:10deg", "--q0", "angle") == parse_values("10deg:30deg:10deg", "--q0", "angle")
    with pytest.raises(RequestError, match="give it on each"):
        parse_values("10deg:30:10deg", "--q0", "angle")  # on some but not all: ambiguous


def test_a_list_that_gives_a_point_twice_is_refused():
    """`sweep --tf 0.3,0.3` solved (and tabulated) the same point twice; `500ms, 0.5s` too."""
    with pytest.raises(RequestError, match=r"--tf: '0.3' is given twice \(values 1 and 2 of '0.3,0.3'\)"):
        parse_values("0.3,0.3", "--tf", "time")
    with pytest.raises(RequestError, match="'0.5s' is the same value as '500ms'"):
        parse_values("500ms, 0.2s, 0.5s", "--tf", "time")
    with pytest.raises(RequestError, match=r"'30deg' is the same value as '30'"):
        parse_values("30, 30deg", "--q0", "angle")  # a unit at the end applies to the items without one
    with pytest.raises(RequestError, match=r"study: parameters.S.K: '5.0' is the same value as '5'"):
        _grid([5, 10, 5.0], "parameters.S.K")
    assert parse_values("0.3, 0.30001", "--tf", "time") == [0.3, 0.30001]  # near is not the same
