"""Bounded hand-off from the control loop's thread to a worker thread.

The loop must never wait on a disk, a socket or a lock held by slow code: it posts a job
(a function and its arguments) and goes on. A full queue drops the job and counts it; the worker
runs the jobs in order and counts the ones that raise. :meth:`Outbox.close` runs what is queued
(up to a timeout) and joins the thread.
"""
from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable

log = logging.getLogger(__name__)


class Outbox:
    def __init__(self, name: str, maxsize: int = 1024):
        self.name = name
        self.dropped = 0
        self.done = 0
        self.failed = 0
        self._queue: queue.Queue = queue.Queue(maxsize=maxsize)
        self._thread: threading.Thread | None = None
        self._closed = False

    def start(self) -> "Outbox":
        if self._thread is None:
            self._closed = False
            self._thread = threading.Thread(target=self._run, name=f"outbox-{self.name}", daemon=True)
            self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None

    def post(self, fn: Callable, *args) -> bool:
        """Queue ``fn(*args)`` without waiting; False (and counted) when the queue is full.
        Before :meth:`start` (or after :meth:`close`) the job runs here, at once."""
        if self._thread is None:
            self._call(fn, args)
            return True
        try:
            self._queue.put_nowait((fn, args))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def pending(self) -> int:
        return self._queue.qsize()

    def _call(self, fn: Callable, args: tuple) -> None:
        try:
            fn(*args)
            self.done += 1
        except Exception:  # noqa: BLE001 - a failing job must not stop the others
            self.failed += 1
            if self.failed <= 10 or self.failed % 1000 == 0:
                log.exception("outbox %s: job %s failed (%d so far)", self.name, getattr(fn, "__name__", fn),
                              self.failed)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            self._call(*item)

    def close(self, timeout_s: float = 5.0) -> None:
        """Run what is queued (within ``timeout_s``), then stop the thread."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            log.error("outbox %s still full at close: %d jobs lost", self.name, self._queue.qsize())
        thread.join(timeout_s)
        if thread.is_alive():
            log.error("outbox %s did not finish within %.1f s", self.name, timeout_s)
