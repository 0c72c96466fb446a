"""Bounded hand-off from the control loop's thread to a worker thread.

The loop must never wait on a disk, a socket or a lock held by slow code: it posts a job
(a function and its arguments) and goes on. A full box drops the job and counts it; the worker
runs the jobs in order and counts the ones that raise. :meth:`Outbox.close` runs what is queued
(up to a timeout) and joins the thread.

Posting is a ``deque.append`` (atomic under the GIL) and wakes nobody. The loop calls
:meth:`Outbox.kick` once its step is done, and the worker drains then, for at most
``drain_budget_s``, in the loop's idle time before the next state; without kicks it drains every
``drain_period_s``. A ``queue.Queue`` would notify a condition on every post, and on a busy core
that hand-off made the control thread give up the GIL to the worker at each of its several
posts per period (measured: 16 % of the service's GIL time in ``Condition.notify``); a worker on
its own 20 ms clock drained in the middle of a step about every other period.
"""
from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

DRAIN_PERIOD_S = 0.02
DRAIN_BUDGET_S = 0.005     # half a control period: a drain started after a step ends before the next state


class Outbox:
    def __init__(self, name: str, maxsize: int = 1024, drain_period_s: float = DRAIN_PERIOD_S,
                 drain_budget_s: float = DRAIN_BUDGET_S):
        if maxsize < 1 or not drain_period_s > 0:
            raise ValueError(f"outbox {name}: maxsize must be ≥ 1 and drain_period_s > 0")
        self.name = name
        self.maxsize = int(maxsize)
        self.drain_period_s = float(drain_period_s)
        self.drain_budget_s = float(drain_budget_s)   # one drain stops after this long (the rest waits)
        self.dropped = 0
        self.done = 0
        self.failed = 0
        self._jobs: collections.deque = collections.deque()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._kick = threading.Event()

    def start(self) -> "Outbox":
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=f"outbox-{self.name}", daemon=True)
            self._thread.start()
        return self

    @property
    def running(self) -> bool:
        return self._thread is not None

    def post(self, fn: Callable, *args) -> bool:
        """Queue ``fn(*args)`` without waiting; False (and counted) when the box is full.
        Before :meth:`start` (or after :meth:`close`) the job runs here, at once."""
        if self._thread is None:
            self._call(fn, args)
            return True
        if len(self._jobs) >= self.maxsize:
            self.dropped += 1
            return False
        self._jobs.append((fn, args))
        return True

    def pending(self) -> int:
        return len(self._jobs)

    def _call(self, fn: Callable, args: tuple) -> None:
        try:
            fn(*args)
            self.done += 1
        except Exception:  # noqa: BLE001 - a failing job must not stop the others
            self.failed += 1
            if self.failed <= 10 or self.failed % 1000 == 0:
                log.exception("outbox %s: job %s failed (%d so far)", self.name, getattr(fn, "__name__", fn),
                              self.failed)

    def _drain(self, deadline_s: float = float("inf")) -> None:
        jobs = self._jobs
        while jobs and time.monotonic() < deadline_s:
            self._call(*jobs.popleft())

    def kick(self) -> None:
        """Drain now (the control loop, when its step is done: the jobs then run in the loop's
        idle time before the next state, not in the middle of a step). One wake-up per step,
        not one per post."""
        self._kick.set()

    def _run(self) -> None:
        while not self._stop.is_set():
            self._kick.wait(self.drain_period_s)
            self._kick.clear()
            if self._stop.is_set():
                break
            self._drain(time.monotonic() + self.drain_budget_s)

    def close(self, timeout_s: float = 5.0) -> None:
        """Run what is queued (within ``timeout_s``), then stop the thread."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._stop.set()
        self._kick.set()
        thread.join(timeout_s)
        if thread.is_alive():
            log.error("outbox %s did not finish within %.1f s", self.name, timeout_s)
            return
        self._drain(time.monotonic() + timeout_s)
        if self._jobs:
            log.error("outbox %s: %d jobs not run within %.1f s at close", self.name, len(self._jobs), timeout_s)
            self._jobs.clear()
