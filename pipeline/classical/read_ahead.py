"""An iterator consumed in a thread of its own, a bounded number of items ahead of its caller: `read_ahead`."""
from __future__ import annotations

import queue
import threading
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")
_ITEM, _END, _ERROR = range(3)


def read_ahead(items: Iterable[T], ahead: int, name: str = "read-ahead") -> Iterator[T]:
    """Yield what ``items`` yields, in order, while a thread (named ``name``) makes the next ones, at most ``ahead``
    of them waiting. An exception of ``items`` is raised here at its place in the order. Closing this generator (or
    an exception of the caller's) stops the thread at its next item and waits for it."""
    waiting: queue.Queue = queue.Queue(max(1, int(ahead)))
    stop = threading.Event()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                waiting.put(entry, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put((_ITEM, item)):
                    return
            put((_END, None))
        except BaseException as exc:  # handed to the consumer, raised there
            put((_ERROR, exc))

    thread = threading.Thread(target=produce, name=name, daemon=True)
    thread.start()
    try:
        while True:
            kind, value = waiting.get()
            if kind == _END:
                return
            if kind == _ERROR:
                raise value
            yield value
    finally:
        stop.set()
        thread.join()
