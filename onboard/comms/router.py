"""A Zenoh router in a Python process (no zenohd on PyPI or Debian).

``python -m onboard.comms.router --listen tcp/127.0.0.1:7447`` runs one until SIGINT/SIGTERM;
:class:`RouterProcess` starts one as a subprocess for tests and deployments.
"""
from __future__ import annotations

import argparse
import logging
import signal
import socket
import subprocess
import sys
import threading
import time

from onboard.comms.config import ZenohConfig, open_session
from onboard.errors import LinkTimeout

log = logging.getLogger(__name__)


def run_router(config: ZenohConfig, stop: threading.Event) -> None:
    """Route until ``stop`` is set; the session is always closed."""
    session = open_session(config)
    try:
        log.info("zenoh router %s listening on %s", session.zid(), ", ".join(config.listen))
        while not stop.wait(0.2):
            pass
    finally:
        session.close()


class RouterProcess:
    """``with RouterProcess(port) as r:`` a router subprocess on tcp/127.0.0.1:port; with
    ``config``: ``ringrotor-gs router --config FILE`` (``scheme`` "tls" for its tls/ endpoint)."""

    def __init__(self, port: int, host: str = "127.0.0.1", start_timeout_s: float = 10.0,
                 config: str | None = None, scheme: str = "tcp"):
        self.port, self.host = port, host
        self.endpoint = f"{scheme}/{host}:{port}"
        argv = [sys.executable, "-m", "onboard.comms.router", "--listen", self.endpoint] if config is None else \
            [sys.executable, "-m", "groundstation.cli", "router", "--config", config, "--listen", self.endpoint]
        self._proc = subprocess.Popen(argv)
        try:
            self._wait_listening(start_timeout_s)
        except BaseException:
            self.close()
            raise

    def _wait_listening(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise LinkTimeout(f"router exited with code {self._proc.returncode}")
            try:
                with socket.create_connection((self.host, self.port), timeout=0.2):
                    return
            except OSError:
                time.sleep(0.05)
        raise LinkTimeout(f"router on {self.endpoint} not listening after {timeout_s:g} s")

    def close(self, timeout_s: float = 5.0) -> None:
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGTERM)
            try:
                self._proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout_s)

    def __enter__(self) -> "RouterProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m onboard.comms.router", description=__doc__)
    ap.add_argument("--listen", action="append", required=True, help="endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--lease-ms", type=int, default=2000)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    run_router(ZenohConfig(mode="router", listen=args.listen, lease_ms=args.lease_ms), stop)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
