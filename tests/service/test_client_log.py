"""The client's rolling stream record: indexed as if it kept every sample (bookmarks stay
valid), holding only the newest. Truth: a plain list that keeps everything."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from service.daemon.client import RollingLog


@given(
    keep=st.integers(1, 20),
    n=st.integers(0, 120),
    start=st.integers(-130, 130),
    stop=st.one_of(st.none(), st.integers(-130, 130)),
)
def test_it_slices_like_the_whole_record_over_what_it_keeps(keep, n, start, stop) -> None:
    log, full = RollingLog(keep), []
    for k in range(n):
        log.append(k)
        full.append(k)
    assert len(log) == len(full)
    got, want = log[start:stop], full[start:stop]
    # The kept items are the newest `keep` at least; what is returned is the tail of the
    # reference slice over them.
    assert got == want[len(want) - len(got) :]
    kept_from = n - keep  # it trims in chunks, never below the newest `keep`
    assert len(got) >= len([v for v in want if v >= kept_from])
    if n:
        assert log[-1] == full[-1]


def test_a_bookmark_marks_the_same_sample_after_the_front_is_dropped() -> None:
    log = RollingLog(keep=10)
    for k in range(25):  # past 2 x keep: the front is dropped
        log.append(k)
    mark = len(log)
    for k in range(25, 30):
        log.append(k)
    assert len(log) == 30
    assert log[mark:] == list(range(25, 30))
    assert log[mark] == 25 and log[-1] == 29
    with pytest.raises(IndexError):
        log[0]  # long gone
    with pytest.raises(IndexError):
        log[30]
