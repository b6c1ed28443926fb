"""perception.train.prefetch: items in their order, producer errors where they happened, a clean stop."""

from __future__ import annotations

import threading
import time

import pytest

from perception.train.prefetch import Prefetcher, prefetched


def test_items_arrive_in_order_and_the_producer_runs_ahead() -> None:
    made: list[int] = []

    def source():
        for k in range(20):
            made.append(k)
            yield k

    p = Prefetcher(source(), depth=3)
    assert next(p) == 0
    deadline = time.monotonic() + 5.0
    while len(made) < 5 and time.monotonic() < deadline:  # 1 taken + 3 queued + 1 being put
        time.sleep(0.01)
    assert len(made) == 5  # ahead of the consumer by the queue's depth, and no further
    assert [0, *p] == list(range(20))
    assert list(prefetched(range(5), 0)) == list(range(5))


def test_an_error_in_the_producer_is_raised_after_the_items_before_it() -> None:
    def source():
        yield 1
        yield 2
        raise KeyError("bad sample 3")

    p = Prefetcher(source(), depth=2)
    assert next(p) == 1 and next(p) == 2
    with pytest.raises(KeyError, match="bad sample 3"):
        next(p)
    with pytest.raises(StopIteration):
        next(p)


def test_close_stops_a_producer_that_would_run_forever() -> None:
    def endless():
        k = 0
        while True:
            yield k
            k += 1

    before = threading.active_count()
    with Prefetcher(endless(), depth=2) as p:
        assert next(p) == 0 and next(p) == 1
    assert threading.active_count() == before
    with pytest.raises(ValueError, match="depth must be >= 1, got 0"):
        Prefetcher(range(3), depth=0)
