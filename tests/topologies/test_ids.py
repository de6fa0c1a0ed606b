"""Robot id lists: the one parser `--external`, fault targets and partitions share; bounds before expansion."""

from __future__ import annotations

import time

import pytest

from zenfleet.topologies.ids import RobotIdError, parse_id, parse_ids


def test_ids_ranges_and_lists():
    assert parse_ids("5-9", 10) == [5, 6, 7, 8, 9]
    assert parse_ids(" 3, 7 ,0-1,7", 10) == [0, 1, 3, 7]
    assert parse_ids("", 10) == [] and parse_ids("0009", 10) == [9]
    assert parse_id(" 4 ", 10) == 4


@pytest.mark.parametrize("text,fragment", [
    ("10", "not in this fleet of 10"),
    ("0-10", "robot 10 is not"),
    ("5-3", "runs backwards"),
    ("x", "not a robot id or range"),
    ("-1", "not a robot id or range"),
    ("1-2-3", "not a robot id or range"),
    ("²", "not a robot id or range"),  # str.isdigit() says yes; int() would fail
    ("3;4", "not a robot id or range"),
])
def test_bad_id_lists(text, fragment):
    with pytest.raises(RobotIdError, match=fragment):
        parse_ids(text, 10)


def test_a_huge_range_is_refused_before_it_is_expanded():
    start = time.perf_counter()
    for text in ("0-99999999999", "0-" + "9" * 5000, "9" * 5000):
        with pytest.raises(RobotIdError, match="is not in this fleet"):
            parse_ids(text, 10)
    assert time.perf_counter() - start < 0.5


def test_empty_lists_and_single_ids():
    with pytest.raises(RobotIdError, match="no robot ids"):
        parse_ids(" , ", 10, allow_empty=False)
    for text in ("", "3-4", "3,4", "12"):
        with pytest.raises(RobotIdError):
            parse_id(text, 10)
