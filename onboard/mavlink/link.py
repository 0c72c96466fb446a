"""Typed MAVLink link from the onboard computer to the autopilot.

- One reader thread decodes incoming bytes into the NEWEST typed state (ENU/FLU through
  :mod:`onboard.frames`, stamped with the monotonic receive time) and sends the 1 Hz heartbeat
  (MAV_TYPE_ONBOARD_CONTROLLER). It never sends setpoints.
- Setpoints (:meth:`MavlinkLink.send_motor_commands`, :meth:`MavlinkLink.send_rate_setpoint`) go
  out only when the control loop calls them: if the loop dies, the stream stops and the
  autopilot's offboard failsafe fires.
- Commands (arm, modes, land, kill) use COMMAND_LONG with ACK matching, retries and timeouts.
- Every blocking call takes ``timeout_s``; :meth:`MavlinkLink.close` joins the thread.
- Bad input: UDP datagrams are parsed one by one (:mod:`onboard.mavlink.wire`); bad CRCs,
  unknown message ids, oversized datagrams and undecodable bytes are dropped and counted; state
  messages with NaN/inf fields or an invalid quaternion are refused (``rejected_values``) and
  never become the estimate. On ``udpin:`` only the address the autopilot's HEARTBEAT came from
  gets our traffic (not every sender pymavlink heard from).
"""
from __future__ import annotations

import enum
import logging
import math
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from onboard.errors import LinkError, LinkTimeout, ProtocolError
from onboard.frames import (
    body_to_world_vec, flu_to_frd_vec, frd_to_flu_vec, ned_to_enu_vec, quat_ned_frd_to_enu_flu,
)
from onboard.mavlink import ardupilot
from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.signing import SigningMAVLink
from onboard.mavlink.timesync import Timesync
from onboard.mavlink.wire import DatagramTooLarge, bad_kind, finite, parse_datagram
from onboard.service.ports import StateEstimate  # the one state type (a leaf module: types and protocols)
from onboard.threads import join_thread
from onboard.mavlink.px4 import (
    KILL_MAGIC, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_MODE_FLAG_SAFETY_ARMED, FlightMode, LandedState,
)

log = logging.getLogger(__name__)

MAV_RESULT_IN_PROGRESS = 5
_RESTART_JUMP_S = 1.0        # the autopilot's clock going back more than this: it restarted
_ODOMETRY_PREFERRED_S = 0.2   # LOCAL_POSITION_NED+ATTITUDE_QUATERNION are used only without ODOMETRY


class MavlinkLinkState(enum.Enum):
    CLOSED = "closed"
    WAITING = "waiting"        # open, no autopilot heartbeat yet
    CONNECTED = "connected"
    LOST = "lost"              # heartbeats stopped for link_timeout_s


class CommandRejected(ProtocolError):
    """The autopilot answered a command with something other than ACCEPTED."""

    def __init__(self, command: int, result: int):
        self.command, self.result = command, result
        name = mavlink2.enums["MAV_RESULT"][result].name if result in mavlink2.enums["MAV_RESULT"] else result
        super().__init__(f"command {command} rejected by the autopilot: {name}")


@dataclass(frozen=True)
class AutopilotStatus:
    t_rx_s: float = 0.0
    armed: bool = False
    mode: FlightMode = FlightMode.UNKNOWN
    system_status: int = 0
    landed_state: LandedState = LandedState.UNDEFINED
    battery_voltage_v: float = math.nan
    battery_remaining: float = math.nan      # fraction of the usable capacity
    status_texts: tuple[str, ...] = ()       # the newest few STATUSTEXTs
    autopilot_type: int = 0                  # HEARTBEAT.autopilot (MAV_AUTOPILOT: 12 PX4, 3 ArduPilot)
    critical_texts: tuple[str, ...] = ()     # the newest few of severity CRITICAL or worse (a crash's reason)


@dataclass
class LinkStats:
    rx_messages: int = 0
    tx_messages: int = 0
    bad_crc: int = 0
    bad_data: int = 0
    unknown_msgid: int = 0
    oversized: int = 0                       # datagrams over wire.MAX_DATAGRAM_BYTES
    rejected_values: int = 0                 # state messages with NaN/inf/invalid fields
    handler_errors: int = 0
    lost_messages: int = 0                   # from gaps in the sender's sequence numbers
    reordered_messages: int = 0              # arrived after a newer one
    stale_states: int = 0                    # state messages older than the current estimate (dropped)
    signing_bad_signature: int = 0
    signing_rejected: int = 0                # unsigned (or bad-signature) messages dropped
    last_heard_age_s: float = math.inf       # since the last autopilot message
    state_age_s: float = math.inf            # since the newest state estimate was received
    state_delay_s: float = math.nan          # its transport delay above the smallest seen (clock offset unknown)
    named_values: dict[str, int] = field(default_factory=dict)   # NAMED_VALUE_INT from the autopilot


@dataclass
class _Pending:
    event: threading.Event = field(default_factory=threading.Event)
    result: int | None = None


def _open_connection(cfg: MavlinkLinkConfig):
    url, baud = cfg.url, cfg.baud
    if url.startswith("serial:"):
        dev, _, rate = url[len("serial:"):].partition(":")
        url, baud = dev, int(rate) if rate else baud
    try:
        conn = mavutil.mavlink_connection(url, baud=baud, source_system=cfg.source_system,
                                          source_component=cfg.source_component, dialect="common",
                                          autoreconnect=False)
    except (OSError, ValueError) as exc:
        raise LinkError(f"cannot open MAVLink link {cfg.url}: {exc}") from None
    # mavutil picks MAVLink 1 unless $MAVLINK20 is set; never depend on the environment.
    conn.mav = SigningMAVLink(conn, srcSystem=cfg.source_system, srcComponent=cfg.source_component)
    conn.mav.robust_parsing = True
    return conn


class MavlinkLink:
    """Use as a context manager, or call :meth:`open` and :meth:`close`."""

    def __init__(self, config: MavlinkLinkConfig, on_state: Callable[[StateEstimate], None] | None = None):
        self.config = config
        self._state_listeners: list[Callable[[StateEstimate], None]] = [on_state] if on_state else []
        self._state = MavlinkLinkState.CLOSED
        self._conn = None
        self._lock = threading.Lock()       # guards the pymavlink object (seq, signing) and sends
        self._stop = threading.Event()
        self._connected = threading.Event()
        self._thread: threading.Thread | None = None
        self._pending: dict[int, _Pending] = {}
        self._pending_lock = threading.Lock()
        self._estimate: StateEstimate | None = None
        self._status = AutopilotStatus()
        self._lpn = None
        self._att = None
        self._last_odometry_rx_s = -math.inf
        self._last_heard_s = -math.inf
        self._last_heartbeat_rx_s = -math.inf
        self._last_seq: dict[tuple[int, int], int] = {}
        self._stats = LinkStats()
        self._min_offset_s = math.inf       # min over estimates of t_rx_s - t_autopilot_s
        self._t0 = time.monotonic()
        self._rejected = 0
        self._listeners: dict[str, list[Callable]] = {}
        self.timesync = Timesync()

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> "MavlinkLink":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        if self._thread is not None:
            return
        self._conn = _open_connection(self.config)
        key = self.config.signing_key()
        if key is not None:
            self._conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=self._allow_unsigned)
        self._stop.clear()
        self._state = MavlinkLinkState.WAITING
        self._thread = threading.Thread(target=self._run, name="mavlink-link", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        join_thread(self._thread, timeout_s, "MAVLink reader thread")
        self._thread = None
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._state = MavlinkLinkState.CLOSED
        with self._pending_lock:
            for p in self._pending.values():
                p.event.set()

    def _allow_unsigned(self, _mav, _msg_id) -> bool:
        if not self.config.accept_unsigned:
            self._rejected += 1
        return self.config.accept_unsigned

    def add_listener(self, mtype: str, callback: Callable) -> None:
        """Call ``callback(msg, t_rx_s)`` from the reader thread for every ``mtype`` message from
        the autopilot's system (e.g. PARAM_VALUE for :mod:`onboard.mavlink.firmware`). Must not block."""
        self._listeners.setdefault(mtype, []).append(callback)

    def encoder(self):
        """The pymavlink encoder (``*_encode`` methods) for :meth:`send`."""
        if self._conn is None:
            raise LinkError("link is closed")
        return self._conn.mav

    def send(self, msg) -> None:
        """Send one encoded message (thread-safe)."""
        self._send(msg)

    # --------------------------------------------------------------- queries
    @property
    def state(self) -> MavlinkLinkState:
        return self._state

    def wait_connected(self, timeout_s: float) -> None:
        """Block until the autopilot's heartbeat is heard; :class:`LinkTimeout` otherwise."""
        if not self._connected.wait(timeout_s):
            raise LinkTimeout(f"no autopilot heartbeat on {self.config.url} within {timeout_s:.1f} s")

    def add_state_listener(self, callback: Callable[[StateEstimate], None]) -> None:
        """``callback(estimate)`` on every new state estimate, from the reader thread: it must
        not block (the control loop uses it to step as soon as a state arrives)."""
        self._state_listeners.append(callback)

    def state_estimate(self) -> StateEstimate | None:
        """The newest state estimate (None before the first)."""
        return self._estimate

    def autopilot_status(self) -> AutopilotStatus:
        return self._status

    def stats(self) -> LinkStats:
        s = replace(self._stats, named_values=dict(self._stats.named_values))
        now = time.monotonic()
        s.last_heard_age_s = now - self._last_heard_s
        est = self._estimate
        if est is not None:
            s.state_age_s = now - est.t_rx_s
            s.state_delay_s = est.t_rx_s - est.t_autopilot_s - self._min_offset_s
        if self._conn is not None:
            s.signing_bad_signature = self._conn.mav.signing.badsig_count
            s.signing_rejected = self._rejected
        return s

    def wait_for(self, predicate: Callable[[AutopilotStatus], bool], timeout_s: float, what: str = "condition") -> AutopilotStatus:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            status = self._status
            if predicate(status):
                return status
            time.sleep(0.01)
        raise LinkTimeout(f"{what} not reached within {timeout_s:.1f} s")

    def wait_mode(self, mode: FlightMode, timeout_s: float) -> AutopilotStatus:
        return self.wait_for(lambda s: s.mode == mode, timeout_s, f"mode {mode.name}")

    # -------------------------------------------------------------- commands
    def command_long(self, command: int, params=(), timeout_s: float | None = None) -> int:
        """Send COMMAND_LONG, retrying until its ACK; return MAV_RESULT. Unused params are NaN."""
        cfg = self.config
        attempts = cfg.command_retries + 1
        total_s = cfg.command_timeout_s * attempts if timeout_s is None else timeout_s
        p = [float(x) for x in params] + [math.nan] * (7 - len(params))
        pending = _Pending()
        with self._pending_lock:
            if command in self._pending:
                raise LinkError(f"command {command} is already in flight")
            self._pending[command] = pending
        try:
            deadline = time.monotonic() + total_s
            for confirmation in range(attempts):
                if self._state == MavlinkLinkState.CLOSED:
                    raise LinkError("link is closed")
                self._send(self._conn.mav.command_long_encode(cfg.target_system, cfg.target_component, command,
                                                              min(confirmation, 255), *p))
                while True:
                    remaining = deadline - time.monotonic()
                    wait_s = min(cfg.command_timeout_s, remaining)
                    if wait_s <= 0 or not pending.event.wait(wait_s):
                        break
                    if pending.result == MAV_RESULT_IN_PROGRESS:
                        pending.event.clear()
                        continue
                    if pending.result is not None:
                        return pending.result
                    raise LinkError("link closed while waiting for an ACK")
                if time.monotonic() >= deadline:
                    break
            raise LinkTimeout(f"no COMMAND_ACK for command {command} within {total_s:.2f} s")
        finally:
            with self._pending_lock:
                self._pending.pop(command, None)

    def _command_ok(self, command: int, params=(), timeout_s: float | None = None) -> None:
        result = self.command_long(command, params, timeout_s)
        if result != mavlink2.MAV_RESULT_ACCEPTED:
            raise CommandRejected(command, result)

    def arm(self, timeout_s: float | None = None) -> None:
        self._command_ok(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1,), timeout_s)

    def disarm(self, timeout_s: float | None = None) -> None:
        self._command_ok(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0,), timeout_s)

    def kill(self, timeout_s: float | None = None) -> None:
        """Stop the motors at once, even in flight."""
        self._command_ok(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (0, KILL_MAGIC), timeout_s)

    def set_mode(self, mode: FlightMode, timeout_s: float | None = None) -> None:
        main, sub = mode.value
        if self._status.autopilot_type == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            copter = ardupilot.copter_mode_for(mode)
            if copter is None:
                raise LinkError(f"ArduCopter has no mode for {mode.name}")
            main, sub = int(copter), 0
        base = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV_MODE_FLAG_SAFETY_ARMED if self._status.armed else 0)
        self._command_ok(mavlink2.MAV_CMD_DO_SET_MODE, (base, main, sub), timeout_s)

    def land(self, timeout_s: float | None = None) -> None:
        self._command_ok(mavlink2.MAV_CMD_NAV_LAND, (), timeout_s)

    def takeoff(self, timeout_s: float | None = None) -> None:
        """NAV_TAKEOFF to the autopilot's default altitude."""
        self._command_ok(mavlink2.MAV_CMD_NAV_TAKEOFF, (), timeout_s)

    # ------------------------------------------------------------- setpoints
    def send_motor_commands(self, motor_cmd) -> None:
        """Four normalised motor commands in [0, 1] (SET_ACTUATOR_CONTROL_TARGET, group 0).

        Honoured by the sim autopilot; stock PX4 ≥ 1.14 ignores this message."""
        cmd = np.asarray(motor_cmd, dtype=float)
        if cmd.shape != (4,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"motor commands must be 4 finite values, got {motor_cmd!r}")
        controls = [*np.clip(cmd, 0.0, 1.0).tolist(), 0.0, 0.0, 0.0, 0.0]
        cfg = self.config
        self._send(self._conn.mav.set_actuator_control_target_encode(
            self._time_us(), 0, cfg.target_system, cfg.target_component, controls))

    def send_rate_setpoint(self, rate_flu_rad_s, thrust_norm: float) -> None:
        """Body rates (FLU) and normalised thrust T / (4 thrust_max_n) via SET_ATTITUDE_TARGET (mask 128)."""
        rate = np.asarray(rate_flu_rad_s, dtype=float)
        if rate.shape != (3,) or not np.all(np.isfinite(rate)) or not math.isfinite(thrust_norm):
            raise ValueError("rate setpoint must be 3 finite rates and a finite thrust")
        frd = flu_to_frd_vec(rate)
        cfg = self.config
        self._send(self._conn.mav.set_attitude_target_encode(
            self._time_us() // 1000 & 0xFFFFFFFF, cfg.target_system, cfg.target_component, 128, [1.0, 0.0, 0.0, 0.0],
            *frd, min(max(float(thrust_norm), 0.0), 1.0)))

    def send_odometry(self, t_autopilot_s: float, pos_ned_m, q_ned_frd, vel_frd_m_s, rate_frd_rad_s,
                      pose_covariance, reset_counter: int, quality: int) -> None:
        """External vision as PX4 EKF2 / ArduPilot EKF3 take it: ODOMETRY, frame_id
        MAV_FRAME_LOCAL_FRD, child_frame_id MAV_FRAME_BODY_FRD, ``time_usec`` in the autopilot's
        clock, ``pose_covariance`` the 21-entry upper triangle (NaN first entry: unknown)."""
        self._send(self._conn.mav.odometry_encode(
            max(0, int(t_autopilot_s * 1e6)), mavlink2.MAV_FRAME_LOCAL_FRD, mavlink2.MAV_FRAME_BODY_FRD,
            *[float(v) for v in pos_ned_m], [float(v) for v in q_ned_frd], *[float(v) for v in vel_frd_m_s],
            *[float(v) for v in rate_frd_rad_s], [float(v) for v in pose_covariance], [math.nan] * 21,
            int(reset_counter) % 256, mavlink2.MAV_ESTIMATOR_TYPE_MOCAP, int(quality)))

    def _time_us(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6)

    def _send(self, msg) -> None:
        conn = self._conn
        if conn is None:
            raise LinkError("link is closed")
        with self._lock:
            try:
                conn.mav.send(msg)
            except OSError as exc:
                raise LinkError(f"MAVLink send failed: {exc}") from None
        self._stats.tx_messages += 1

    # ---------------------------------------------------------- reader thread
    def _run(self) -> None:
        cfg = self.config
        next_hb = 0.0
        next_sync = 0.0
        conn = self._conn
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_sync and self._state == MavlinkLinkState.CONNECTED:
                next_sync = now + cfg.timesync_period_s
                try:
                    self._send(conn.mav.timesync_encode(0, Timesync.request_ts1_ns(now)))
                except LinkError as exc:
                    log.debug("timesync not sent: %s", exc)
            if now >= next_hb:
                next_hb = now + cfg.heartbeat_period_s
                try:
                    self._send(conn.mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                                                         mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE))
                except LinkError as exc:
                    log.debug("heartbeat not sent: %s", exc)
            if now - self._last_heartbeat_rx_s > cfg.link_timeout_s and self._state == MavlinkLinkState.CONNECTED:
                log.warning("autopilot heartbeat lost for %.1f s", now - self._last_heartbeat_rx_s)
                self._state = MavlinkLinkState.LOST
            try:
                ready, _, _ = select.select([conn.fd], [], [], min(0.05, max(0.0, next_hb - now)))
            except (OSError, ValueError):
                break
            if not ready:
                continue
            for msg in self._read(conn):
                try:
                    self._handle(msg)
                except Exception:
                    self._stats.handler_errors += 1
                    log.exception("error decoding %s", msg.get_type())

    def _read(self, conn) -> list:
        """Messages from one read: a whole datagram on UDP (parsed on its own), bytes on serial."""
        udp = isinstance(conn, mavutil.mavudp)
        try:
            if udp:
                data, addr = conn.port.recvfrom(65535)
            else:
                data, addr = conn.recv(4096), None
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:
            log.debug("recv failed: %s", exc)
            return []
        if not data:
            return []
        with self._lock:
            try:
                msgs = parse_datagram(conn.mav, data) if udp else conn.mav.parse_buffer(data) or []
            except DatagramTooLarge:
                self._stats.oversized += 1
                return []
            except mavlink2.MAVError:
                self._stats.bad_data += 1
                return []
        if udp and getattr(conn, "udp_server", False) and any(self._from_autopilot(m) for m in msgs):
            conn.clients = {addr}                    # our traffic goes to the autopilot only
            conn.clients_last_alive = {addr: time.time()}
        return msgs

    def _from_autopilot(self, msg) -> bool:
        """The autopilot's HEARTBEAT (state messages with refused values do not count)."""
        return (msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.config.target_system
                and msg.get_srcComponent() == self.config.target_component)

    def _handle(self, msg) -> None:
        mtype = msg.get_type()
        kind = bad_kind(msg)
        if kind is not None:
            if kind == "crc":
                self._stats.bad_crc += 1
            elif kind == "unknown":
                self._stats.unknown_msgid += 1
            else:
                self._stats.bad_data += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] != self.config.target_system:
            return
        now = time.monotonic()
        self._stats.rx_messages += 1
        self._count_seq(src, msg.get_seq())
        self._last_heard_s = now
        handler = getattr(self, "_on_" + mtype.lower(), None)
        if handler is not None:
            handler(msg, now)
        for callback in self._listeners.get(mtype, ()):
            callback(msg, now)

    def _count_seq(self, src: tuple[int, int], seq: int) -> None:
        last = self._last_seq.get(src)
        if last is None:
            self._last_seq[src] = seq
            return
        step = (seq - last) % 256
        if 0 < step < 128:
            self._stats.lost_messages += step - 1
            self._last_seq[src] = seq
        elif step:          # behind the newest: a late (reordered) one, counted as lost before
            self._stats.reordered_messages += 1
            self._stats.lost_messages = max(0, self._stats.lost_messages - 1)

    # message handlers: _on_<type>(msg, t_rx_s)
    def _on_heartbeat(self, msg, now: float) -> None:
        if msg.get_srcComponent() != self.config.target_component:
            return
        self._last_heartbeat_rx_s = now
        if msg.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            mode = ardupilot.flight_mode_of(msg.custom_mode)
        else:
            mode = FlightMode.from_custom_mode(msg.custom_mode)
        self._status = replace(self._status, t_rx_s=now, armed=bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED),
                               mode=mode, system_status=msg.system_status, autopilot_type=msg.autopilot)
        if self._state != MavlinkLinkState.CONNECTED:
            log.info("autopilot connected on %s", self.config.url)
            self._state = MavlinkLinkState.CONNECTED
        self._connected.set()

    def _on_command_ack(self, msg, now: float) -> None:
        if msg.target_system not in (0, self.config.source_system):
            return
        with self._pending_lock:
            pending = self._pending.get(msg.command)
        if pending is not None:
            pending.result = msg.result
            pending.event.set()

    def _on_odometry(self, msg, now: float) -> None:
        if msg.frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
            return
        if not finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed,
                      list(msg.q), msg.time_usec):
            self._stats.rejected_values += 1
            return
        q_ned_frd = np.array(msg.q, dtype=float)
        vel = np.array([msg.vx, msg.vy, msg.vz])
        try:
            quat = quat_ned_frd_to_enu_flu(q_ned_frd)
            if msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
                vel = body_to_world_vec(q_ned_frd / np.linalg.norm(q_ned_frd), vel)
        except ValueError:
            self._stats.rejected_values += 1
            return
        self._last_odometry_rx_s = now
        self._publish(StateEstimate(
            now, ned_to_enu_vec([msg.x, msg.y, msg.z]), ned_to_enu_vec(vel), quat,
            frd_to_flu_vec([msg.rollspeed, msg.pitchspeed, msg.yawspeed]),
            t_autopilot_s=msg.time_usec * 1e-6, source="odometry"))

    def _on_local_position_ned(self, msg, now: float) -> None:
        if not finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            self._stats.rejected_values += 1
            return
        self._lpn = msg
        self._compose(now)

    def _on_attitude_quaternion(self, msg, now: float) -> None:
        if not finite(msg.q1, msg.q2, msg.q3, msg.q4, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
            self._stats.rejected_values += 1
            return
        self._att = msg
        self._compose(now)

    def _compose(self, now: float) -> None:
        lpn, att = self._lpn, self._att
        if lpn is None or att is None or now - self._last_odometry_rx_s < _ODOMETRY_PREFERRED_S:
            return
        try:
            quat = quat_ned_frd_to_enu_flu([att.q1, att.q2, att.q3, att.q4])
        except ValueError:
            self._stats.rejected_values += 1
            self._att = None
            return
        self._publish(StateEstimate(
            now, ned_to_enu_vec([lpn.x, lpn.y, lpn.z]), ned_to_enu_vec([lpn.vx, lpn.vy, lpn.vz]), quat,
            frd_to_flu_vec([att.rollspeed, att.pitchspeed, att.yawspeed]),
            t_autopilot_s=max(lpn.time_boot_ms, att.time_boot_ms) * 1e-3, source="local_position"))

    def _publish(self, est: StateEstimate) -> None:
        cur = self._estimate
        if cur is not None and cur.t_autopilot_s - _RESTART_JUMP_S < est.t_autopilot_s <= cur.t_autopilot_s:
            self._stats.stale_states += 1   # reordered on the way: never go back in time
            return
        if cur is not None and est.t_autopilot_s <= cur.t_autopilot_s - _RESTART_JUMP_S:
            self._min_offset_s = math.inf
        self._min_offset_s = min(self._min_offset_s, est.t_rx_s - est.t_autopilot_s)
        self._estimate = est
        for callback in self._state_listeners:
            callback(est)

    def _on_extended_sys_state(self, msg, now: float) -> None:
        try:
            landed = LandedState(msg.landed_state)
        except ValueError:
            landed = LandedState.UNDEFINED
        self._status = replace(self._status, landed_state=landed)

    def _on_sys_status(self, msg, now: float) -> None:
        self._status = replace(self._status, battery_voltage_v=msg.voltage_battery / 1000.0,
                               battery_remaining=msg.battery_remaining / 100.0 if msg.battery_remaining >= 0 else math.nan)

    def _on_statustext(self, msg, now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
        text = text.rstrip("\0")
        if getattr(msg, "id", 0):        # MAVLink 2 chunks of a text over 50 characters
            chunks = self.__dict__.setdefault("_text_chunks", {})
            parts = chunks.setdefault(msg.id, {})
            parts[msg.chunk_seq] = text
            if len(text) == 50 and len(parts) < 4:
                return
            text = "".join(parts[k] for k in sorted(parts))
            chunks.pop(msg.id, None)
        log.info("autopilot: %s", text)
        critical = self._status.critical_texts
        if msg.severity <= mavlink2.MAV_SEVERITY_CRITICAL:
            critical = (*critical[-4:], text)
        self._status = replace(self._status, status_texts=(*self._status.status_texts[-9:], text),
                               critical_texts=critical)

    def _on_timesync(self, msg, now: float) -> None:
        if msg.tc1 != 0:
            self.timesync.on_reply(msg.tc1, msg.ts1, now)
            return
        # the autopilot's own request: answer in the clock our stamps use (see timesync.py)
        t = self.timesync.autopilot_time_s(now)
        try:
            self._send(self._conn.mav.timesync_encode(int((now if t is None else t) * 1e9), msg.ts1))
        except LinkError as exc:
            log.debug("timesync answer not sent: %s", exc)

    def _on_named_value_int(self, msg, now: float) -> None:
        name = msg.name if isinstance(msg.name, str) else msg.name.decode(errors="replace")
        self._stats.named_values[name] = msg.value
