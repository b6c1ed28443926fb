"""Training batches prepared ahead in a background thread while the model steps on the current one.

The batch generator runs in one thread only, so it draws from its random generator in the same order as in line:
the batches, and therefore training, are the same with and without prefetching. Augmentation (NumPy, OpenCV) and
the model's step (torch) both release the GIL for their array work, so on a CPU with a spare core the two overlap.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_DONE = object()


class Prefetcher(Iterator[T]):
    """Iterate `items` with up to `depth` of them prepared ahead in a daemon thread; an error in the producer is
    raised in the consumer at the item where it happened; `close` (or leaving a `with` block) stops the producer."""

    def __init__(self, items: Iterable[T], depth: int = 2) -> None:
        if depth < 1:
            raise ValueError(f"prefetch depth must be >= 1, got {depth}")
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._finished = False
        self._thread = threading.Thread(target=self._produce, args=(iter(items),), name="batch-prefetch", daemon=True)
        self._thread.start()

    def _put(self, item: object) -> bool:
        """Queue `item` unless stopped; False once the consumer has closed."""
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self, it: Iterator[T]) -> None:
        try:
            for item in it:
                if not self._put((item, None)):
                    return
        except BaseException as exc:  # handed to the consumer, raised there
            self._put((None, exc))
            return
        self._put((_DONE, None))

    def __next__(self) -> T:
        if self._finished:
            raise StopIteration
        item, exc = self._queue.get()
        if exc is not None:
            self._finished = True
            self.close()
            raise exc
        if item is _DONE:
            self._finished = True
            self._thread.join()
            raise StopIteration
        return item

    def close(self) -> None:
        """Stop the producer (it finishes the item it is preparing) and wait for it."""
        self._stop.set()
        self._thread.join()

    def __enter__(self) -> Prefetcher[T]:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def prefetched(items: Iterable[T], depth: int) -> Iterator[T]:
    """`items` through a Prefetcher of `depth`, or as they are for depth 0."""
    return iter(items) if depth == 0 else Prefetcher(items, depth)
