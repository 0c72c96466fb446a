"""Qualisys Track Manager (QTM) through ``qtm-rt``, the official pure-Python RT client.

One thread runs an asyncio loop: connect (protocol version from the config), read the 6D
settings to find the rigid body's index by name, stream ``frequency:<rate_hz>`` frames of the
``6d`` (rotation matrix) or ``6deuler`` component over TCP, and reconnect every
``reconnect_period_s`` when the link drops. Positions arrive in millimetres in the lab frame;
:class:`onboard.frames.MocapAlignment` turns them into ENU/FLU.
"""
from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
import xml.etree.ElementTree as ElementTree
from collections.abc import Callable

import numpy as np

from onboard.frames import MocapAlignment, qtm_rotmat_from_floats, quat_from_qtm_euler_deg, quat_from_rotmat
from onboard.mocap.config import MocapSection
from onboard.mocap.source import MocapSample, MocapState, SourceBase
from onboard.threads import join_thread

log = logging.getLogger(__name__)


def body_names(xml_text: str) -> list[str]:
    """Rigid-body names, in index order, from a ``GetParameters 6D`` answer."""
    root = ElementTree.fromstring(xml_text)
    return [(n.text or "").strip() for n in root.findall("./The_6D/Body/Name")]


def pose_from_qtm(position_mm, rotation, component: str, alignment: MocapAlignment):
    """QTM's lab-frame position (mm) and rotation (9 matrix floats or 3 Euler degrees) → ENU/FLU,
    or None when the body is not tracked (NaN)."""
    values = [*position_mm, *rotation]
    if not all(math.isfinite(v) for v in values):
        return None
    pos_lab_m = np.asarray(position_mm, dtype=float) / 1000.0
    if component == "6d":
        q_lab = quat_from_rotmat(qtm_rotmat_from_floats(rotation))
    else:
        q_lab = quat_from_qtm_euler_deg(*rotation)
    return alignment.lab_to_enu(pos_lab_m, q_lab)


class QualisysSource(SourceBase):
    """:class:`onboard.mocap.source.MocapSource` for QTM."""

    system, package, module = "qualisys", "qtm-rt", "qtm_rt"

    def __init__(self, cfg: MocapSection):
        super().__init__(cfg)
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._body_index: int | None = None

    def start(self, on_sample: Callable[[MocapSample], None]) -> None:
        if self._thread is not None:
            return
        self._on_sample = on_sample
        self.state = MocapState.CONNECTING
        ready = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(ready,), name="mocap-qualisys", daemon=True)
        self._thread.start()
        ready.wait(2.0)

    def stats(self) -> dict:
        return self._stats(body_index=self._body_index)

    def close(self, timeout_s: float = 2.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and loop.is_running():
            loop.call_soon_threadsafe(stop.set)
        join_thread(self._thread, timeout_s, "mocap reader thread")
        self._thread = None
        self.state = MocapState.CLOSED

    # ------------------------------------------------------------------ loop
    def _run(self, ready: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main(ready))
        finally:
            loop.close()

    async def _main(self, ready: threading.Event) -> None:
        self._stop = asyncio.Event()
        ready.set()
        while not self._stop.is_set():
            try:
                await self._session()
            except Exception as exc:  # noqa: BLE001 - a broken session reconnects
                self.error = f"{type(exc).__name__}: {exc}"
                log.warning("mocap: QTM session failed: %s", self.error)
            if self.state is not MocapState.ERROR:
                self.state = MocapState.CONNECTING
            try:
                await asyncio.wait_for(self._stop.wait(), self.cfg.reconnect_period_s)
            except asyncio.TimeoutError:
                pass

    async def _session(self) -> None:
        import qtm_rt

        cfg = self.cfg
        lost = asyncio.Event()
        conn = await asyncio.wait_for(
            qtm_rt.connect(cfg.host, port=cfg.server_port, version=cfg.protocol_version, timeout=cfg.connect_timeout_s,
                           on_disconnect=lambda _exc: lost.set()),
            cfg.connect_timeout_s + 1.0)
        if conn is None:
            self.error = f"cannot connect to QTM at {cfg.host}:{cfg.server_port}"
            return
        self.connects += 1
        try:
            self.server = (await conn.qtm_version()).decode(errors="replace")
            names = body_names((await conn.get_parameters(parameters=["6d"])).decode(errors="replace"))
            if cfg.body not in names:
                self.state = MocapState.ERROR
                self.error = f"rigid body {cfg.body!r} is not defined in QTM (bodies: {names})"
                log.error("mocap: %s", self.error)
                return
            self._body_index = names.index(cfg.body)
            await conn.stream_frames(frames=f"frequency:{cfg.rate_hz:g}", components=[cfg.component],
                                     on_packet=self._on_packet)
            self.state, self.error = MocapState.STREAMING, None
            log.info("mocap: streaming %r (body %d) from %s at %g Hz", cfg.body, self._body_index,
                     self.server, cfg.rate_hz)
            stop_wait = asyncio.ensure_future(self._stop.wait())
            lost_wait = asyncio.ensure_future(lost.wait())
            await asyncio.wait({stop_wait, lost_wait}, return_when=asyncio.FIRST_COMPLETED)
            for fut in (stop_wait, lost_wait):
                fut.cancel()
            if lost.is_set():
                self.disconnects += 1
                log.warning("mocap: QTM connection lost")
            else:
                await conn.stream_frames_stop()
        finally:
            if conn.has_transport():
                conn.disconnect()

    def _on_packet(self, packet) -> None:
        t_rx = time.monotonic()
        got = packet.get_6d() if self.cfg.component == "6d" else packet.get_6d_euler()
        if got is None:
            return
        _, bodies = got
        idx = self._body_index
        if idx is None or idx >= len(bodies):
            return
        position, rotation = bodies[idx]
        rot = rotation.matrix if self.cfg.component == "6d" else (rotation.a1, rotation.a2, rotation.a3)
        pose = pose_from_qtm((position.x, position.y, position.z), rot, self.cfg.component, self.alignment)
        self._emit(MocapSample(t_rx, packet.timestamp * 1e-6, packet.framenumber, pose is not None,
                               None if pose is None else pose[0], None if pose is None else pose[1]))
