"""The progress line's fitting to a terminal (`depthkit.progress`); tests/reliability/test_hostile_leftovers2.py
draws it on real pseudo-terminals."""
from __future__ import annotations

import pytest

from depthkit.progress import MIN_COLUMNS, fit, head, terminal_columns


def test_fit_leaves_the_last_column_free_and_counts_wide_characters_twice():
    assert fit("abcdef", 5) == "abcd" and fit("abc", 5) == "abc"
    assert fit("厨房厨房", 6) == "厨房" and fit("e\u0301" * 5, 4) == "e\u0301" * 3  # combining marks take no cell


def test_the_bar_narrows_to_half_the_room_and_goes_on_a_narrow_terminal():
    assert head("batch", 1, 4, None) == "batch: [#####---------------] 1/4"  # a log file: the full bar
    assert head("batch", 1, 4, 200) == "batch: [#####---------------] 1/4"
    assert head("batch", 2, 4, 30) == "batch: [####----] 2/4"
    assert head("batch", 2, 4, 20) == "batch: 2/4"


@pytest.mark.parametrize("value, want", [("50", 50), ("5", MIN_COLUMNS), ("abc", 80), ("0", 80), ("-3", 80), ("", 80)])
def test_columns_come_from_columns_else_stderr_else_80(monkeypatch, value, want):
    monkeypatch.setenv("COLUMNS", value)  # stderr is no terminal under pytest: the fallback is 80
    assert terminal_columns() == want
