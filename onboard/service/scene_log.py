"""The flight's 3D scene in the flight log (Foxglove well-known schemas, docs/flightlog.md).

The control loop calls :meth:`SceneLog.step` every period; it costs the loop a rate check and a
few array copies: every message is built and encoded later, on the flight log's writer thread
(:meth:`FlightLogWriter.log_lazy`), which also owns the path-flown trail. Rates: ``/tf`` at
``tf_rate_hz`` (50), ``/scene`` (vehicle, path ahead), ``/tracking`` and ``/limits`` at
``scene_rate_hz`` (10), ``/mission_status`` too, ``/path`` (the path flown) at ``path_rate_hz`` (2)
while it grows; ``/world`` (the
mission's geometry) once per accepted mission, ``/log`` once per event.
"""
from __future__ import annotations

import math
import time

import msgspec
import numpy as np

from onboard.interface import foxglove as fx
from onboard.interface import scene as sc

#: Reference horizon points drawn as the path ahead (every k-th of the window's rows).
PATH_AHEAD_STRIDE = 2


class SceneLog:
    def __init__(self, flightlog, model, vehicle_id: str, *, catalogue=None, mission_status=None,
                 scene_rate_hz: float = 10.0,
                 tf_rate_hz: float = 50.0, path_rate_hz: float = 2.0):
        from onboard.interface.catalogue import default_catalogue

        self.flightlog = flightlog
        self.scene = sc.VehicleScene(model, vehicle_id)
        self.vehicle_id = vehicle_id
        self.mission_status = mission_status   # () -> MissionStatus (the executor's), logged at the scene rate
        self.catalogue = catalogue if catalogue is not None else default_catalogue()
        self._limits = {"thrust_max_n": model.config.rotor.thrust_max_n, "size_min_m": model.size_min_m,
                        "size_max_m": model.size_max_m}
        self._periods = {"tf": 1.0 / tf_rate_hz, "scene": 1.0 / scene_rate_hz, "path": 1.0 / path_rate_hz}
        self._last = {k: -math.inf for k in self._periods}
        self._trail = sc.PathTrail()          # touched only on the writer thread
        self._path_sent = -1                  # the trail version last written
        self._grasp: list = []                # objects the current mission grasps (for the payload's shape)
        self._payload_key = None
        self._payload_view: sc.PayloadView | None = None

    # ------------------------------------------------------------ loop thread
    def _due(self, what: str, now: float) -> bool:
        if now - self._last[what] >= self._periods[what] - 1e-6:
            self._last[what] = now
            return True
        return False

    def step(self, now: float, est, ref, thrusts_n, size_m: float, payload) -> None:
        """One control period (cheap: see the module docstring)."""
        tf, scene, path = self._due("tf", now), self._due("scene", now), self._due("path", now)
        if not (tf or scene or path):
            return
        t_ns = self.flightlog.wall_ns(now)     # the step's instant (this runs later, on the log thread)
        pos = np.array(est.pos_enu_m, dtype=float)
        fl, vs = self.flightlog, self.scene
        if tf:
            quat = np.array(est.quat_wxyz, dtype=float)
            trail = self._trail

            def build_tf():
                trail.add(pos)
                return vs.transforms(t_ns, pos, quat)
            fl.log_lazy("/tf", build_tf, log_time_ns=t_ns)
        if scene:
            ahead = np.array(ref.pos_enu_m[::PATH_AHEAD_STRIDE], dtype=float)
            ref_now = np.array(ref.pos_enu_m[0], dtype=float)
            thrusts = [float(x) for x in thrusts_n]
            view = self._payload(payload)
            fl.log_lazy("/scene", lambda: fx.scene_update([
                vs.vehicle_entity(t_ns, size_m, thrusts, view),
                vs.path_entity(t_ns, "path_ahead", ahead, sc.PATH_AHEAD_RGBA)]), log_time_ns=t_ns)
            fl.log_lazy("/tracking", lambda: {"t_s": now, "error_m": float(np.linalg.norm(pos - ref_now)),
                                              "error_enu_m": (pos - ref_now).tolist()}, log_time_ns=t_ns)
            fl.log_lazy("/limits", lambda: {"t_s": now, **self._limits}, log_time_ns=t_ns)
            if self.mission_status is not None:
                status = self.mission_status()
                fl.log_lazy("/mission_status", lambda: {"t_s": now, **msgspec.to_builtins(status)}, log_time_ns=t_ns)
        if path:
            fl.log_lazy("/path", lambda: self._path_message(t_ns, pos), log_time_ns=t_ns)

    def _path_message(self, t_ns: int, pos):
        """(writer thread) The path flown, or None while it has not grown (hovering)."""
        if self._trail.version == self._path_sent:
            return None
        self._path_sent = self._trail.version
        return fx.scene_update([self.scene.path_entity(t_ns, "path_flown", self._trail.with_current(pos),
                                                       sc.PATH_FLOWN_RGBA)])

    def _payload(self, payload) -> sc.PayloadView | None:
        if payload is not self._payload_key:
            self._payload_key = payload
            self._payload_view = None if payload is None else self.payload_view(payload)
        return self._payload_view

    def payload_view(self, payload) -> sc.PayloadView:
        return sc.payload_view(payload, self.catalogue, self._grasp)

    # ------------------------------------------------------------ any thread
    def mission(self, mission) -> None:
        """An accepted mission: its geometry on ``/world`` (replacing the previous mission's)."""
        self._grasp = sc.grasp_objects(mission, self.catalogue)
        t_ns = time.time_ns()
        self.flightlog.log_lazy("/world", lambda: fx.scene_update(
            sc.mission_entities(t_ns, mission, self.catalogue, f"{self.vehicle_id}/mission"),
            deletions=[{"timestamp": fx.stamp(t_ns), "type": 1, "id": ""}]), log_time_ns=t_ns)

    def event(self, kind: str, message: str) -> None:
        t_ns = time.time_ns()
        self.flightlog.log_lazy("/log", lambda: fx.log_message(t_ns, fx.log_level(kind), f"{kind}: {message}",
                                                               self.vehicle_id), log_time_ns=t_ns)
