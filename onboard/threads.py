"""Stopping the links' worker threads: one way, with a timeout and a log line when it fails."""
from __future__ import annotations

import logging
import threading

log = logging.getLogger(__name__)


def join_thread(thread: threading.Thread | None, timeout_s: float, what: str) -> bool:
    """Join ``thread`` for at most ``timeout_s`` (None: nothing to join). False, with an error
    naming ``what``, when it is still running afterwards (a daemon: it dies with the process)."""
    if thread is None:
        return True
    thread.join(timeout_s)
    if thread.is_alive():
        log.error("%s did not stop within %.1f s", what, timeout_s)
        return False
    return True
