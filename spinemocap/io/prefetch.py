"""Read ahead in a thread: decoding the next frame-set overlaps tracking this one (docs/tracking.md#speed).

OpenCV's decoders release the GIL, so a reader thread decodes while the main thread detects and
fits. The order of the items and any exception are those of the wrapped iterator.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Generator, Iterable
from typing import TypeVar

T = TypeVar("T")

_DONE = object()


class _Failed:
    __slots__ = ("error",)

    def __init__(self, error: BaseException) -> None:
        self.error = error


def prefetch(items: Iterable[T], depth: int = 2) -> Generator[T, None, None]:
    """Yield the items of ``items``, produced by a daemon thread up to ``depth`` items ahead.

    An exception raised by ``items`` is raised here when its turn comes. Closing the generator
    early (``break``, an exception in the consumer) stops the thread before it returns: the
    wrapped iterator is never used by two threads at once.
    """
    if depth < 1:
        raise ValueError(f"depth must be ≥ 1, got {depth}")
    buffer: queue.Queue[object] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item: object) -> bool:
        while not stop.is_set():
            try:
                buffer.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as exc:  # handed to the consumer, raised there
            put(_Failed(exc))
            return
        put(_DONE)

    thread = threading.Thread(target=produce, name="spinemocap-reader", daemon=True)
    thread.start()
    try:
        while True:
            item = buffer.get()
            if item is _DONE:
                return
            if isinstance(item, _Failed):
                raise item.error
            yield item  # type: ignore[misc]
    finally:
        stop.set()
        thread.join()
