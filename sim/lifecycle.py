"""``with X(...) as x``: for the sim's long-lived objects that open several resources in start()."""
from __future__ import annotations


class StartedInContext:
    """``__enter__`` runs ``start()`` and, if it fails half-way, ``close()`` before re-raising
    (nothing stays open); ``__exit__`` runs ``close()``, which must tolerate a partial start."""

    def start(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()
