"""Wires the onboard service together: links, controllers, executor, Zenoh, flight log, loop."""
from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

import numpy as np

from onboard.errors import ConfigError, LinkError
from onboard.model import VehicleModel
from onboard.service.config import ServiceConfig, mavlink_service

log = logging.getLogger(__name__)


def stage_param_provider(cfg: ServiceConfig, model: VehicleModel):
    """The NMPC's stage parameters with the config's horizon and servo model (the same model
    the executor plans and detects contact with: ``cfg.executor.servo``)."""
    from onboard.control.nmpc.stage_params import StageParamProvider

    servo = cfg.executor.servo
    return StageParamProvider(model, horizon_steps=cfg.nmpc.horizon_steps, dt_s=cfg.nmpc.dt_s,
                              mode=cfg.control.stage_params, servo_sigma_s=servo.sigma_s,
                              servo_max_rate_m_s=servo.max_rate_m_s if math.isfinite(servo.max_rate_m_s) else None)


class Service:
    def __init__(self, cfg: ServiceConfig, *, mavlink_url=None, servo_url=None, autostart=None, log_dir=None,
                 progress=None, mission=None):
        self.cfg = cfg
        self.mavlink_section, link_cfg = mavlink_service(cfg)
        if mavlink_url:
            import msgspec

            from onboard.mavlink.config import link_config_from_table

            raw = msgspec.to_builtins(link_cfg)
            raw["url"] = mavlink_url
            link_cfg = link_config_from_table(raw, "--mavlink-url")
        self.link_cfg = link_cfg
        from onboard.comms.exposure import assess_service, enforce

        self.exposure = assess_service(cfg, self.mavlink_section, link_cfg)
        enforce(self.exposure, "ringrotor-onboard")  # before any link opens or port binds
        for text in self.exposure.waived:
            log.warning("insecure by config (allow_insecure): %s", text)
        self.servo_url = servo_url or cfg.servo.url
        self.autostart = autostart or cfg.mission.autostart
        self.start_mission = mission
        self.log_dir = log_dir or cfg.log.dir
        self.progress = progress
        self.model = VehicleModel.from_toml(cfg.vehicle_model) if cfg.vehicle_model else VehicleModel.default()
        self.link = None
        self.autopilot_info = None
        self.autopilot = None
        self.servo = None
        self.endpoint = None
        self.flightlog = None
        self.mocap = None
        self.loop = None
        self.executor = None
        self.process = None            # onboard.service.realtime.ProcessSettings (set by the CLI)
        self._closed = False

    # ---------------------------------------------------------------- open
    def open(self) -> None:
        from onboard.control.factory import make_controller
        from onboard.mavlink.link import MavlinkLink
        from onboard.mavlink.port import AutopilotPortAdapter
        from onboard.missions.executor import MissionExecutor, builtin_sequence
        from onboard.service.flightlog import FlightLogWriter, default_log_path
        from onboard.service.loop import ControlLoop, ControlStack, LoopConfig, LoopPorts

        cfg = self.cfg
        # Controllers first: a missing solver cache compiles here (with progress), before any link.
        # One config object: the period, the horizon and the servo model come from cfg only.
        controller = make_controller(cfg.control.controller, self.model, nmpc_config=cfg.nmpc,
                                     control_period_s=cfg.control.period_s, progress=self.progress)
        fallback = make_controller(cfg.control.fallback, self.model, control_period_s=cfg.control.period_s,
                                   as_fallback=True)
        stage = stage_param_provider(cfg, self.model)
        if cfg.log.enabled:
            path = default_log_path(self.log_dir)
            self.flightlog = FlightLogWriter(path)
            log.info("flight log: %s", path)
        self.executor = MissionExecutor(self.model, cfg.limits, cfg.geofence, self._on_event, cfg.vehicle_id,
                                        horizon_n=cfg.nmpc.horizon_steps, horizon_dt_s=cfg.nmpc.dt_s,
                                        config=cfg.executor)
        self.link = MavlinkLink(self.link_cfg)
        self.link.open()
        self.link.wait_connected(self.mavlink_section.connect_timeout_s)
        from onboard.mavlink.firmware import ensure_offboard_supported

        # Refuse an offboard mode this autopilot would ignore or misread, before anything flies.
        self.autopilot_info = ensure_offboard_supported(self.link, self.mavlink_section.offboard_mode,
                                                        self.mavlink_section.px4_mixer)
        log.info("autopilot: %s", self.autopilot_info.summary())
        from onboard.mavlink.streams import request_rates

        rates = dict(self.mavlink_section.request_rates_hz)
        if cfg.mocap.enabled and cfg.mocap.state_source == "onboard" and cfg.mocap.fusion_use_accel:
            rates.setdefault("HIGHRES_IMU", cfg.mocap.fusion_imu_rate_hz)   # the onboard fusion's accelerometer
        self.stream_requests = request_rates(self.link, rates)
        self.autopilot = AutopilotPortAdapter(self.link)
        if cfg.mocap.enabled:
            from onboard.mocap.forward import vision_fusion_problems
            from onboard.mocap.runtime import open_mocap

            for problem in vision_fusion_problems(self.autopilot_info):
                log.warning("mocap: the autopilot will not fuse the forwarded ODOMETRY: %s (docs/mocap.md)", problem)

            self.mocap, self.autopilot = open_mocap(cfg.mocap, self.link, self.autopilot)
        if cfg.servo.enabled:
            from onboard.servo.port import open_servo_port

            import msgspec

            self.servo = open_servo_port(msgspec.structs.replace(cfg.servo, url=self.servo_url))
            # A Nano resets when its port opens (bootloader ~1-2 s): give it time before missions
            # arrive; without it, morphing steps are rejected ("servo link down"), never flown.
            deadline = time.monotonic() + cfg.servo.connect_timeout_s
            while not self.servo.available() and time.monotonic() < deadline:
                time.sleep(0.05)
            if not self.servo.available():
                log.warning("servo board not available after %.0f s: morphing missions will be rejected "
                            "until it is", cfg.servo.connect_timeout_s)
        self.loop = ControlLoop(
            LoopConfig.from_service(cfg, self.mavlink_section, self.link_cfg),
            LoopPorts(autopilot=self.autopilot, servo=self.servo, flightlog=self.flightlog,
                      telemetry=self._telemetry if cfg.zenoh is not None else None, events=self._on_loop_event),
            ControlStack(model=self.model, controller=controller, fallback=fallback, stage_params=stage,
                         executor=self.executor))
        if self.flightlog is not None:
            from onboard.service.scene_log import SceneLog

            self.loop.scene = SceneLog(self.flightlog, self.model, cfg.vehicle_id, catalogue=self.executor.catalogue,
                                       mission_status=self.executor.status)
        if cfg.zenoh is not None:
            self._open_zenoh()
        if self.start_mission is not None:
            self._submit_when_ready(self.start_mission)
        elif self.autostart == "builtin":
            self._submit_when_ready(builtin_sequence())

    def _open_zenoh(self) -> None:
        from onboard.comms.config import zenoh_config_from_table
        from onboard.comms.vehicle import VehicleEndpoint

        zcfg = zenoh_config_from_table(self.cfg.zenoh, "zenoh")
        self.endpoint = VehicleEndpoint(
            self.cfg.vehicle_id, zcfg, on_mission=self._on_mission, on_estop=lambda msg: self.loop.estop(msg.reason),
            validator=lambda mission: [],  # the executor validates against the live state
            on_gs_lost=lambda status: self._on_gs_lost(), on_gs_back=lambda status: self._on_gs_back(),
            gs_loss_timeout_s=self.cfg.mission.gs_loss_timeout_s, announce_replies=False)

    def describe(self) -> str:
        info = self.autopilot_info
        mocap = (f"mocap {self.cfg.mocap.system} {self.cfg.mocap.host}:{self.cfg.mocap.port} body "
                 f"{self.cfg.mocap.body!r} → ODOMETRY, state from {self.cfg.mocap.state_source}"
                 if self.mocap is not None else "mocap off")
        return (f"mavlink {self.link_cfg.url} ({info.name if info else 'autopilot not probed'}), {mocap}, "
                f"servo {self.servo_url if self.servo else 'off'}, "
                f"controller {self.cfg.control.controller} (fallback {self.cfg.control.fallback}), "
                f"offboard {self.mavlink_section.offboard_mode}, zenoh {'on' if self.endpoint else 'off'}")

    # ------------------------------------------------------------- callbacks
    def _on_event(self, event) -> None:
        """The executor's events (raised inside the loop's step): published off the loop's thread."""
        if self.loop is not None:
            self.loop.defer(self._publish_mission_event, event)
        else:
            self._publish_mission_event(event)

    def _publish_mission_event(self, event) -> None:
        if self.flightlog is not None:
            self.flightlog.log("/mission", time.monotonic(), {"kind": event.kind.value, "message": event.message,
                                                              "mission_id": event.mission_id or ""})
        if self.loop is not None and self.loop.scene is not None:
            self.loop.scene.event(event.kind.value, f"{event.mission_id or ''} {event.message}".strip())
        if self.endpoint is not None:
            try:
                self.endpoint.publish_event(event.kind, event.message, event.mission_id, data=event.data)
            except Exception as exc:  # noqa: BLE001 - telemetry must not stop the vehicle
                log.warning("event not published: %s", exc)

    def _on_loop_event(self, kind, message: str, data: dict) -> None:
        """Loop events that are faults for the operator go to the ground station (the rest stay in
        the flight log). On the loop's publishing thread."""
        from onboard.service.loop import FAULT_EVENTS

        if self.endpoint is None or kind not in FAULT_EVENTS:
            return
        from onboard.interface.schemas import EventKind

        self.endpoint.publish_event(EventKind.FAULT, f"{kind.value}: {message}", None,
                                    data={k: v for k, v in data.items() if isinstance(v, (int, float, str, bool))})

    def _snapshot(self):
        est = self.autopilot.latest_state()
        if est is None:
            raise LinkError("no state estimate from the autopilot yet")
        return self.loop.vehicle_snapshot(self.loop.clock(), est)

    def _on_mission(self, mission):
        from onboard.interface.schemas import MissionReply

        try:
            snap = self._snapshot()
        except LinkError as exc:
            return MissionReply(accepted=False, mission_id=mission.mission_id, reasons=[str(exc)],
                                vehicle_id=self.cfg.vehicle_id)
        reply = self.executor.submit(mission, snap)
        self._scene_mission(mission, reply)
        return reply

    def _scene_mission(self, mission, reply) -> None:
        from onboard.interface.schemas import Abort

        abort_only = len(mission.steps) == 1 and isinstance(mission.steps[0], Abort)
        if reply.accepted and not abort_only and self.loop is not None and self.loop.scene is not None:
            self.loop.scene.mission(mission)

    def _on_gs_lost(self) -> None:
        log.warning("ground station lost: finishing the segment, then holding")
        from onboard.service.loop import LoopEvent

        self.loop.note_event(LoopEvent.GS_LOST, "ground station lost: finishing the segment, then holding")
        self.executor.hold_here()

    def _on_gs_back(self) -> None:
        log.info("ground station back")
        from onboard.service.loop import LoopEvent

        self.loop.note_event(LoopEvent.GS_BACK, "ground station back")

    def _submit_when_ready(self, mission, timeout_s: float = 10.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.autopilot.latest_state() is None or (self.servo is not None and not self.servo.available()):
            if time.monotonic() > deadline:
                missing = "state estimate" if self.autopilot.latest_state() is None else "servo board"
                raise LinkError(f"no {missing} within {timeout_s} s: cannot start mission {mission.mission_id!r}")
            time.sleep(0.02)
        reply = self.executor.submit(mission, self._snapshot())
        self._scene_mission(mission, reply)
        if not reply.accepted:
            raise ConfigError(f"mission {mission.mission_id!r} rejected: {'; '.join(reply.reasons)}")

    @staticmethod
    def _path_ahead(ref, stride: int = 4) -> list:
        if ref is None:
            return []
        return [tuple(round(float(v), 4) for v in p) for p in ref.pos_enu_m[::stride]]

    def _payload_view(self, payload):
        from onboard.interface.scene import payload_view

        scene = self.loop.scene if self.loop is not None else None
        return scene.payload_view(payload) if scene is not None else payload_view(payload, self.executor.catalogue)

    def _mocap_status(self, link_status):
        if self.mocap is None:
            return link_status(state="off")
        m = self.mocap.monitor
        c = m.counters
        return link_status(state=m.health().value, rx=c.good_frames, tx=self.mocap.forwarded,
                           errors=c.dropouts + c.frozen_frames + c.jumps,
                           reconnects=max(0, getattr(self.mocap.source, "connects", 1) - 1))

    def _telemetry(self, sample) -> None:
        """A :class:`~onboard.service.loop.TelemetrySample` to Zenoh (on the loop's publishing thread)."""
        import msgspec

        from onboard.interface.schemas import (
            BatteryState, LinkStatus, PayloadState, Pose, SolverStats, Telemetry,
        )

        snap, out = sample.snapshot, sample.output
        payload = self.executor.payload()
        est = self.executor.estimate()
        ap = self.autopilot.stats()   # through the port (AutopilotPort), never the link behind it
        servo_stats = self.servo.stats() if self.servo is not None else {}
        servo_link = servo_stats.get("link", {})
        tel = Telemetry(
            vehicle_id=self.cfg.vehicle_id, t_s=snap.t_s,
            pose=Pose(tuple(map(float, snap.pos_enu_m)), tuple(map(float, snap.quat_wxyz))),
            vel_enu_m_s=tuple(map(float, snap.vel_enu_m_s)), size_m=float(snap.size_m),
            size_target_m=float(self.executor.size_target_m()),
            payload=PayloadState(attached=payload is not None, mass_kg=float(payload.mass_kg) if payload else 0.0,
                                 mass_estimate_kg=float(est.payload_mass_kg) if est is not None else None),
            thrusts_n=tuple(map(float, out.thrusts_n)) if out is not None else (0.0, 0.0, 0.0, 0.0),
            battery=BatteryState(voltage_v=float(ap["battery_voltage_v"]), remaining_frac=float(ap["battery_remaining"])),
            mission=self.executor.status(),
            mavlink=LinkStatus(state=ap["state"], rx=ap["rx_messages"], tx=ap["tx_messages"],
                               errors=ap["bad_crc"] + ap["signing_rejected"]),
            servo=LinkStatus(state=str(servo_stats.get("state", "off")), rx=int(servo_link.get("frames_rx", 0)),
                             tx=int(servo_link.get("frames_tx", 0)), errors=int(servo_link.get("crc_errors", 0)),
                             reconnects=int(servo_link.get("reconnects", 0))),
            solver=SolverStats(controller=sample.controller, status=out.status.value if out else "",
                               solve_ms=float(out.solve_ms) if out else 0.0),
            path_ahead_enu_m=self._path_ahead(sample.reference),
            mocap=self._mocap_status(LinkStatus),
        )
        if payload is not None:
            view = self._payload_view(payload)
            tel = msgspec.structs.replace(tel, payload=msgspec.structs.replace(
                tel.payload, shape=view.shape, dimensions_m=view.dims_m, offset_body_m=view.offset_body_m))
        try:
            self.endpoint.publish_telemetry(tel)
        except Exception as exc:  # noqa: BLE001
            log.debug("telemetry not published: %s", exc)

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float | None = None, exit_when_done: bool = False) -> None:
        if exit_when_done:
            from onboard.service.loop import FlightPhase

            def done() -> bool:
                ended = self.mission_state() in ("completed", "failed", "aborted")
                return ended and self.loop.phase in (FlightPhase.IDLE, FlightPhase.KILLED) \
                    and not self.autopilot.is_armed()
            self.loop.stop_when = done
        self.loop.run(duration_s)

    def mission_state(self) -> str | None:
        return self.executor.status().state.value if self.executor is not None else None

    def stop(self) -> None:
        if self.loop is not None:
            self.loop.stop()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for name in ("endpoint", "servo", "mocap", "link"):
            obj = getattr(self, name)
            if obj is not None:
                try:
                    obj.close()
                except Exception as exc:  # noqa: BLE001 - close the rest regardless
                    log.error("closing %s: %s", name, exc)
        if self.flightlog is not None:
            self.flightlog.close()

    def write_status(self, path: str) -> None:
        loop = self.loop
        if loop is None:
            return
        st = loop.stats

        def pct(ring, q):
            return float(np.percentile(ring.values(), q)) if len(ring) else None

        data = {
            "steps": st.steps, "deadline_misses": st.deadline_misses, "fallback_steps": st.fallback_steps,
            "state_dropouts": st.state_dropouts, "phase": loop.phase.value,
            "predicted_steps": st.predicted_steps, "late_commands": st.late_commands,
            "command_gaps": st.command_gaps, "dropped": loop.dropped,
            "unprepared_steps": st.unprepared_steps, "replanned_steps": st.replanned_steps,
            "step_ms": {"median": pct(st.step_ms, 50), "p99": pct(st.step_ms, 99), "max": pct(st.step_ms, 100)},
            "after_command_ms": {"median": pct(st.prepare_ms, 50), "p99": pct(st.prepare_ms, 99)},
            "period_ms": {"median": pct(st.period_ms, 50), "p99": pct(st.period_ms, 99),
                          "std": float(np.std(st.period_ms.values())) if len(st.period_ms) else None},
            "latency_ms": {"median": pct(st.latency_ms, 50), "p99": pct(st.latency_ms, 99)},
            "events": [{"t_s": t, "kind": k, "message": m} for t, k, m in loop.events],
            "process": self.process.to_dict() if self.process is not None else None,
            "gc_collections": st.gc_collections,
            "mission": self.executor.status().state.value if self.executor else None,
            "mocap": self.mocap.stats() if self.mocap is not None else None,
            "flightlog": str(self.flightlog.path) if self.flightlog is not None and hasattr(self.flightlog, "path") else None,
        }
        Path(path).write_text(json.dumps(data, indent=1, default=lambda o: None if isinstance(o, float) and not math.isfinite(o) else str(o)))
