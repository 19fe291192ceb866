"""Run a pull-style chunked analysis (``f(iterable_of_chunks) -> result``, such as
rig.analysis.sine_fit_chunks) on blocks that arrive by push, one worker thread per analysis.

A report reads each log once and hands every block to many analyses at the same time; the
chunked functions of rig.analysis instead pull their chunks from an iterator. A bounded queue
between the two keeps memory to a few blocks per analysis. The result is the function's own:
threads change when it computes, not what.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import Any

_END = object()
QUEUE_BLOCKS = 4


class PullFeed:
    """``PullFeed(fn)``; ``push(item)`` for each chunk; ``result()`` returns fn's value or raises its error."""

    def __init__(self, fn: Callable[[Iterable[Any]], Any], name: str = "report-analysis") -> None:
        self._fn = fn
        self._q: queue.Queue[Any] = queue.Queue(maxsize=QUEUE_BLOCKS)
        self._result: Any = None
        self._error: BaseException | None = None
        self._failed = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _items(self) -> Iterator[Any]:
        while True:
            item = self._q.get()
            if item is _END:
                return
            yield item

    def _run(self) -> None:
        items = self._items()
        try:
            self._result = self._fn(items)
        except BaseException as exc:  # noqa: BLE001 - handed to the caller by result()
            self._error = exc
            self._failed.set()
        for _ in items:  # drain what the function left unread, so push() never blocks on a dead reader
            pass

    def push(self, item: Any) -> None:
        if self._closed:
            raise RuntimeError("push after result()")
        if not self._failed.is_set():
            self._q.put(item)

    def result(self) -> Any:
        if not self._closed:
            self._closed = True
            self._q.put(_END)
            self._thread.join()
        if self._error is not None:
            raise self._error
        return self._result
