"""OptiTrack Motive through NatNet, read with ``natnet`` (a maintained pure-Python NatNet client).

One thread runs a session at a time: the client's ``connect`` (NAT_CONNECT on the command port,
answered by the server info) is retried every 0.5 s until ``connect_timeout_s``; then the client's
own reader threads run (``run_async``: in unicast the frames arrive on the command socket, which
also sends the keep-alives Motive needs to keep streaming to a unicast client), the model
definitions are requested until the rigid body's id is known by its name, and frames of data
become :class:`~onboard.mocap.source.MocapSample`. No frame for ``connect_timeout_s`` (Motive
restarted or gone): the session ends and a new one connects, every ``reconnect_period_s``.

Motive streams metres, and the quaternion as x, y, z, w, in its lab frame: Y up by default
(Motive's streaming setting "Up Axis"); ``lab_to_enu_wxyz`` / ``flu_to_body_wxyz`` of ``[mocap]``
place that frame and the rigid body's own in ENU/FLU through
:class:`onboard.frames.MocapAlignment` (docs/mocap.md has the values for a Y-up Motive). A body
Motive does not track has its tracking-valid flag cleared: the sample is untracked. The quality
checks (dropouts, frozen frames, jumps) are the shared :mod:`onboard.mocap.monitor`'s.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

import numpy as np

from onboard.frames import MocapAlignment
from onboard.mocap.config import MocapSection
from onboard.mocap.source import MocapSample, MocapState, SourceBase
from onboard.threads import join_thread

log = logging.getLogger(__name__)

CONNECT_RETRY_S = 0.5       # NAT_CONNECT is one UDP datagram: re-sent this often until connect_timeout_s
MODELDEF_RETRY_S = 0.5
POLL_S = 0.05               # how often the session looks at the stop flag and the frame age


def pose_from_natnet(pos_m, rot_xyzw, alignment: MocapAlignment):
    """Motive's lab-frame position (m) and quaternion (x, y, z, w) → ENU position and attitude
    (body FLU → ENU), or None when it is not a pose (non-finite, or a zero quaternion)."""
    values = [*pos_m, *rot_xyzw]
    if not all(math.isfinite(v) for v in values):
        return None
    x, y, z, w = rot_xyzw
    q = np.array([w, x, y, z], dtype=float)
    norm = float(np.linalg.norm(q))
    if norm < 0.5:
        return None
    return alignment.lab_to_enu(np.asarray(pos_m, dtype=float), q / norm)


class NatNetSource(SourceBase):
    """:class:`onboard.mocap.source.MocapSource` for OptiTrack Motive (NatNet)."""

    system, package, module = "natnet", "natnet", "natnet"

    def __init__(self, cfg: MocapSection):
        super().__init__(cfg)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._body_id: int | None = None
        self._body_names: list[str] | None = None
        self._last_frame_rx = -math.inf

    def start(self, on_sample: Callable[[MocapSample], None]) -> None:
        if self._thread is not None:
            return
        self._on_sample = on_sample
        self.state = MocapState.CONNECTING
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="mocap-natnet", daemon=True)
        self._thread.start()

    def stats(self) -> dict:
        return self._stats(transport="multicast" if self.cfg.natnet_multicast else "unicast", body_id=self._body_id)

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        join_thread(self._thread, timeout_s, "mocap reader thread")
        self._thread = None
        self.state = MocapState.CLOSED

    # ------------------------------------------------------------------ loop
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self._session()
            except Exception as exc:  # noqa: BLE001 - a broken session reconnects
                self.error = f"{type(exc).__name__}: {exc}"
                log.warning("mocap: NatNet session failed: %s", self.error)
            if self.state is not MocapState.ERROR:
                self.state = MocapState.CONNECTING
            self._stop.wait(self.cfg.reconnect_period_s)

    def _client(self):
        from natnet import NatNetClient

        cfg = self.cfg
        client = NatNetClient(server_ip_address=cfg.host, local_ip_address=cfg.local_host,
                              multicast_address=cfg.natnet_multicast_group, command_port=cfg.server_port,
                              data_port=cfg.natnet_data_port, use_multicast=cfg.natnet_multicast)
        client.on_data_frame_received_event.handlers.append(self._on_frame)
        client.on_data_description_received_event.handlers.append(self._on_descriptions)
        return client

    def _connect(self, client) -> bool:
        """NAT_CONNECT until the server info answers, at most ``connect_timeout_s``."""
        cfg = self.cfg
        deadline = time.monotonic() + cfg.connect_timeout_s
        while not self._stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.error = (f"no NatNet server answered at {cfg.host}:{cfg.server_port} within "
                              f"{cfg.connect_timeout_s:g} s (Motive streaming on, "
                              f"{'multicast' if cfg.natnet_multicast else 'unicast'}, command port?)")
                log.warning("mocap: %s", self.error)
                return False
            try:
                client.connect(timeout=min(CONNECT_RETRY_S, remaining))
                return True
            except TimeoutError:
                continue
        return False

    def _session(self) -> None:
        cfg = self.cfg
        client = self._client()
        self._body_id, self._body_names = None, None
        if not self._connect(client):
            client.shutdown()
            return
        try:
            self.connects += 1
            info = client.server_info
            self.server = f"{info.application_name} {info.server_version} NatNet {info.nat_net_protocol_version}"
            self._last_frame_rx = time.monotonic()
            client.run_async()
            if not self._find_body(client):
                return
            self.state, self.error = MocapState.STREAMING, None
            log.info("mocap: streaming %r (id %d) from %s at %s:%d", cfg.body, self._body_id, self.server,
                     cfg.host, cfg.server_port)
            while not self._stop.wait(POLL_S):
                silent = time.monotonic() - self._last_frame_rx
                if silent > cfg.connect_timeout_s:
                    self.disconnects += 1
                    self.error = f"no NatNet frames for {silent:.1f} s: reconnecting"
                    log.warning("mocap: %s", self.error)
                    return
        finally:
            try:
                client.send_request(client.NAT_DISCONNECT)   # a unicast server stops sending at once
            except (OSError, AttributeError):
                pass
            client.shutdown()

    def _find_body(self, client) -> bool:
        """Request the model definitions until the body's id is known; False (state ERROR when the
        server has other bodies) after ``connect_timeout_s``."""
        cfg = self.cfg
        deadline = time.monotonic() + cfg.connect_timeout_s
        while not self._stop.is_set() and time.monotonic() < deadline:
            client.request_modeldef()
            if self._stop.wait(MODELDEF_RETRY_S):
                return False
            if self._body_id is not None:
                return True
            if self._body_names is not None:
                self.state = MocapState.ERROR
                self.error = f"rigid body {cfg.body!r} is not defined in Motive (bodies: {self._body_names})"
                log.error("mocap: %s", self.error)
                return False
        if not self._stop.is_set():
            self.error = f"no model definitions from the NatNet server within {cfg.connect_timeout_s:g} s"
        return False

    # ------------------------------------------------- the client's threads
    def _on_descriptions(self, descs) -> None:
        names = [rb.name for rb in descs.rigid_bodies]
        self._body_names = names
        for rb in descs.rigid_bodies:
            if rb.name == self.cfg.body:
                self._body_id = rb.id_num

    def _on_frame(self, frame) -> None:
        t_rx = time.monotonic()
        self._last_frame_rx = t_rx
        body_id = self._body_id
        if body_id is None:
            return
        rb = next((b for b in frame.rigid_bodies or () if b.id_num == body_id), None)
        pose = None
        if rb is not None and rb.tracking_valid is not False:
            pose = pose_from_natnet(rb.pos, rb.rot, self.alignment)
        residual = rb.marker_error if rb is not None and rb.marker_error is not None else math.nan
        self._emit(MocapSample(t_rx, float(frame.suffix.timestamp), int(frame.prefix.frame_number), pose is not None,
                               None if pose is None else pose[0], None if pose is None else pose[1], residual))
