"""A MAVLink vehicle (PX4 OFFBOARD or ArduCopter GUIDED) through pymavlink.

Protocol rules kept here, next to the code they govern:

* Heartbeats both ways at 1 Hz; the link counts as lost after ``link_timeout_s`` without
  a vehicle heartbeat (4-5 missed beats).
* Velocity-only SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED, accepted by both
  PX4 and ArduPilot, with the type mask below (bits set = fields ignored).
* The setpoint stream runs on its own at ``stream_hz`` (default 20 Hz), re-sending the
  latest command, so it stays above PX4's 2 Hz OFFBOARD minimum and inside ArduPilot's
  3 s velocity timeout even when an answer is late. It runs only while enabled: during
  an ArduCopter takeoff nothing is streamed (a velocity target would cancel it).
* The vehicle's own view is read every cycle: HEARTBEAT (armed flag, custom mode, decoded
  by pymavlink into ``flightmode``), EXTENDED_SYS_STATE (landed state), SYS_STATUS
  (``MAV_SYS_STATUS_PREARM_CHECK`` health), EKF_STATUS_REPORT (ArduPilot) and
  ESTIMATOR_STATUS (PX4) position-estimate flags, GPS_RAW_INT (fix, accuracy), STATUSTEXT
  (prearm and failsafe texts, logged). Each is requested with SET_MESSAGE_INTERVAL.
* pymavlink blocks: one reader thread receives every message (``recv_match`` discards
  the types it is not asked for) and keeps the latest of each.
* Mode, arm, takeoff and land are explicit calls (``drivers/gateway/flight.py`` sequences
  them), never implicit.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
import os
import threading
import time
from typing import Any

from drivers.link.frames import GeoOrigin, enu_to_ned, ned_to_enu
from drivers.vehicles.base import Vehicle, VehicleState

log = logging.getLogger(__name__)

os.environ.setdefault("MAVLINK20", "1")  # before the first pymavlink import: v2 framing
from pymavlink import mavutil  # noqa: E402

mav = mavutil.mavlink

VELOCITY_ONLY_MASK = (
    mav.POSITION_TARGET_TYPEMASK_X_IGNORE | mav.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_Z_IGNORE | mav.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_AY_IGNORE | mav.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | mav.POSITION_TARGET_TYPEMASK_YAW_IGNORE | mav.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # fmt: skip  # = 3527
# Messages requested at the state rate, and at a slower one.
FAST_MESSAGES = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                 mav.MAVLINK_MSG_ID_ATTITUDE)  # fmt: skip
SLOW_MESSAGES = (mav.MAVLINK_MSG_ID_SYS_STATUS, mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
                 mav.MAVLINK_MSG_ID_GPS_RAW_INT, mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
                 mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS)  # fmt: skip
SLOW_INTERVAL_US = 200_000
EKF_POSITION_OK = mav.EKF_POS_HORIZ_ABS
PX4_POSITION_OK = mav.ESTIMATOR_POS_HORIZ_ABS
# GPS_RAW_INT eph is HDOP x 100; without h_acc, accuracy ~ HDOP x UERE. 4 m is a
# typical 1-sigma user range error of single-frequency GPS.
GPS_UERE_M = 4.0
ESTIMATE_MAX_AGE_S = 3.0  # accuracy / readiness reports older than this are unknown
TEXT_KEEP = 50


def result_name(result: int) -> str:
    """``MAV_RESULT_FAILED`` etc. for a COMMAND_ACK result."""
    entry = mav.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def _mode_args(autopilot: int, mode: str) -> tuple[float, float, float]:
    """DO_SET_MODE (base mode, custom mode, sub-mode) of a mode name, from pymavlink's tables."""
    name = mode.upper()
    if autopilot == mav.MAV_AUTOPILOT_PX4:
        if name not in mavutil.px4_map:
            raise ValueError(f"--mode: {mode!r} is not a PX4 mode")
        _, main, sub = mavutil.px4_map[name]
        return (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(main), float(sub))
    by_name = {v: k for k, v in mavutil.mode_mapping_acm.items()}
    if name not in by_name:
        raise ValueError(f"--mode: {mode!r} is not an ArduCopter mode")
    return (mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(by_name[name]), 0.0)


class MavlinkVehicle(Vehicle):
    name = "mavlink"

    def __init__(self, connection: str, *, origin: GeoOrigin | None = None, stream_hz: float = 20.0,
                 link_timeout_s: float = 3.0, source_system: int = 255,
                 source_component: int = 191, state_hz: float = 20.0) -> None:  # fmt: skip
        self.connection = connection
        self.origin = origin
        self.stream_hz = stream_hz
        self.link_timeout = link_timeout_s
        self.state_interval_us = int(1e6 / state_hz)
        self.source = (source_system, source_component)
        self.m: Any = None
        self._state: VehicleState | None = None
        self._geodetic: tuple[float, float, float] | None = None
        self._yaw_enu = 0.0
        self._last_hb = -1e9
        self._cmd: tuple[float, float, float] | None = None
        self._streaming = False
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._acks: dict[int, int] = {}
        self._ack_event = threading.Condition()
        self.sent_setpoints = 0
        self.autopilot = mav.MAV_AUTOPILOT_GENERIC
        self.flightmode = ""
        self.armed = False
        self.landed_state: int | None = None  # MAV_LANDED_STATE, None before the first report
        self.height_m: float | None = None  # above home (GLOBAL_POSITION_INT relative_alt)
        self.prearm_ok: bool | None = None  # SYS_STATUS health bit, None when not reported
        self.position_ok: bool | None = None  # EKF / estimator absolute horizontal position
        self.gps_fix = 0
        self._accuracy: tuple[float | None, float | None] = (None, None)
        self._estimate_t = -math.inf
        self._gps_t = -math.inf
        self.texts: collections.deque[tuple[float, int, str]] = collections.deque(maxlen=TEXT_KEEP)
        # The mode the gateway flies in (set by the flight sequence, or taken from the
        # vehicle on the first cycle): leaving it is a handover.
        self.control_mode: str | None = None
        self._was_airborne = False

    # -- lifecycle ---------------------------------------------------------------------

    async def start(self, heartbeat_timeout_s: float = 10.0) -> None:
        self.m = mavutil.mavlink_connection(self.connection, source_system=self.source[0],
                                            source_component=self.source[1])  # fmt: skip
        # A udpin vehicle cannot answer before it has heard from us: heartbeat first.
        self._heartbeat()
        loop = asyncio.get_running_loop()
        hb = await loop.run_in_executor(
            None, lambda: self.m.wait_heartbeat(timeout=heartbeat_timeout_s)
        )
        if hb is None:
            raise ConnectionError(
                f"{self.connection}: no vehicle heartbeat within {heartbeat_timeout_s} s"
            )
        self._on_heartbeat(hb, time.monotonic())
        for target, name in ((self._reader, "mav-reader"), (self._heartbeats, "mav-heartbeat"),
                             (self._streamer, "mav-stream")):  # fmt: skip
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        for msg in FAST_MESSAGES:
            await self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg, self.state_interval_us)
        for msg in SLOW_MESSAGES:
            # Not every firmware has every message (EKF_STATUS_REPORT is ArduPilot's).
            try:
                await self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg, SLOW_INTERVAL_US,
                                   timeout_s=1.0)  # fmt: skip
            except TimeoutError:
                log.info("%s: no answer to SET_MESSAGE_INTERVAL(%d)", self.connection, msg)

    async def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        if self.m is not None:
            self.m.close()

    @property
    def firmware(self) -> str:
        return "px4" if self.autopilot == mav.MAV_AUTOPILOT_PX4 else "arducopter"

    @property
    def guided_mode(self) -> str:
        """The mode that takes velocity setpoints on this autopilot."""
        return "OFFBOARD" if self.autopilot == mav.MAV_AUTOPILOT_PX4 else "GUIDED"

    # -- threads -----------------------------------------------------------------------

    def _heartbeat(self) -> None:
        self.m.mav.heartbeat_send(
            mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def _heartbeats(self) -> None:
        while not self._stop.wait(1.0):
            try:
                self._heartbeat()
            except OSError as exc:
                log.warning("heartbeat send failed: %s", exc)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        if msg.get_srcSystem() != self.m.target_system or msg.type == mav.MAV_TYPE_GCS:
            return
        self._last_hb = now
        self.autopilot = msg.autopilot
        self.flightmode = str(self.m.flightmode)
        self.armed = bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    def _reader(self) -> None:
        types = ["HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "COMMAND_ACK",
                 "ATTITUDE", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT",
                 "EKF_STATUS_REPORT", "ESTIMATOR_STATUS", "STATUSTEXT"]  # fmt: skip
        while not self._stop.is_set():
            try:
                msg = self.m.recv_match(type=types, blocking=True, timeout=0.2)
            except (OSError, ValueError) as exc:
                log.warning("mavlink receive failed: %s", exc)
                time.sleep(0.2)
                continue
            if msg is not None:
                self._dispatch(msg, time.monotonic())

    def _dispatch(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, now)
        elif kind == "LOCAL_POSITION_NED":
            pos = ned_to_enu((msg.x, msg.y, msg.z))
            vel = ned_to_enu((msg.vx, msg.vy, msg.vz))
            if self.origin is not None and self._geodetic is not None:
                # Shared swarm frame from the geodetic fix; velocity stays local ENU.
                pos = self.origin.to_enu(*self._geodetic)
            self._state = VehicleState(now, pos, vel, self._yaw_enu)
        elif kind == "ATTITUDE":
            # NED yaw: clockwise from north; ENU: counter-clockwise from east.
            self._yaw_enu = math.pi / 2.0 - msg.yaw
        elif kind == "GLOBAL_POSITION_INT":
            self._geodetic = (msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1e3)
            self.height_m = msg.relative_alt / 1e3
        elif kind == "COMMAND_ACK":
            with self._ack_event:
                self._acks[msg.command] = msg.result
                self._ack_event.notify_all()
        elif kind == "SYS_STATUS":
            bit = mav.MAV_SYS_STATUS_PREARM_CHECK
            if msg.onboard_control_sensors_present & bit:
                self.prearm_ok = bool(msg.onboard_control_sensors_health & bit)
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
            if self.landed_state == mav.MAV_LANDED_STATE_IN_AIR:
                self._was_airborne = True
        elif kind == "GPS_RAW_INT":
            self.gps_fix = int(msg.fix_type)
            h = msg.h_acc / 1e3 if getattr(msg, "h_acc", 0) else None
            v = msg.v_acc / 1e3 if getattr(msg, "v_acc", 0) else None
            if h is None and msg.eph not in (0, 65535):
                h = msg.eph / 100.0 * GPS_UERE_M
            if v is None and msg.epv not in (0, 65535):
                v = msg.epv / 100.0 * GPS_UERE_M
            if now - self._estimate_t > ESTIMATE_MAX_AGE_S:  # the estimator's own figure wins
                self._accuracy = (h, v)
            self._gps_t = now
        elif kind == "EKF_STATUS_REPORT":
            self.position_ok = bool(msg.flags & EKF_POSITION_OK) and msg.pos_horiz_variance < 1.0
        elif kind == "ESTIMATOR_STATUS":
            self.position_ok = bool(msg.flags & PX4_POSITION_OK)
            if msg.pos_horiz_accuracy > 0:
                self._accuracy = (
                    float(msg.pos_horiz_accuracy),
                    float(msg.pos_vert_accuracy) or None,
                )
                self._estimate_t = now
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode(errors="replace")
            text = text.rstrip("\0")
            self.texts.append((now, int(msg.severity), text))
            level = logging.WARNING if msg.severity <= mav.MAV_SEVERITY_WARNING else logging.INFO
            log.log(level, "%s: vehicle says: %s", self.connection, text)

    def _streamer(self) -> None:
        period = 1.0 / self.stream_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            cmd = self._cmd
            if self._streaming and cmd is not None and self.link_alive():
                vn, ve, vd = enu_to_ned(cmd)
                try:
                    self.m.mav.set_position_target_local_ned_send(
                        int(time.monotonic() * 1000) & 0xFFFFFFFF, self.m.target_system,
                        self.m.target_component, mav.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY_MASK,
                        0.0, 0.0, 0.0, vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0,
                    )  # fmt: skip
                    self.sent_setpoints += 1
                except OSError as exc:
                    log.warning("setpoint send failed: %s", exc)
            self._stop.wait(max(0.0, next_t - time.monotonic()))

    # -- commands ----------------------------------------------------------------------

    async def command(self, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG and wait for its COMMAND_ACK; the MAV_RESULT (0 = accepted)."""
        p = list(params) + [0.0] * (7 - len(params))
        with self._ack_event:
            self._acks.pop(command, None)
        self.m.mav.command_long_send(self.m.target_system, self.m.target_component, command, 0, *p)
        loop = asyncio.get_running_loop()

        def wait() -> int:
            deadline = time.monotonic() + timeout_s
            with self._ack_event:
                while command not in self._acks:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise TimeoutError(
                            f"no COMMAND_ACK for command {command} within {timeout_s} s"
                        )
                    self._ack_event.wait(left)
                return self._acks.pop(command)

        return await loop.run_in_executor(None, wait)

    async def set_mode(self, mode: str) -> int:
        """DO_SET_MODE by name (``GUIDED``, ``OFFBOARD``, ``LAND``, ``LOITER``...); the
        MAV_RESULT. Whether it took shows in the next HEARTBEAT (:attr:`flightmode`)."""
        return await self.command(mav.MAV_CMD_DO_SET_MODE, *_mode_args(self.autopilot, mode))

    async def arm(self) -> int:
        return await self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    async def takeoff(self, altitude_m: float) -> int:
        return await self.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, altitude_m)

    async def land(self) -> int:
        self._streaming = False  # a velocity target would replace the landing
        return await self.command(mav.MAV_CMD_NAV_LAND)

    def texts_since(self, t: float) -> list[str]:
        """STATUSTEXTs received after monotonic time ``t``."""
        return [text for when, _, text in list(self.texts) if when > t]

    def readiness(self) -> str | None:
        """None when the vehicle reports it can arm and fly by position; else why not."""
        why = []
        if self.prearm_ok is False:
            why.append("prearm checks failing")
        if self.position_ok is False:
            why.append("no position estimate")
        if self.gps_fix and self.gps_fix < mav.GPS_FIX_TYPE_3D_FIX:
            why.append(f"GPS fix type {self.gps_fix}")
        if not why:
            return None
        prearm = [
            t for _, _, t in list(self.texts) if t.lower().startswith(("prearm", "preflight"))
        ]
        return ", ".join(why) + (f" ({prearm[-1]})" if prearm else "")

    # -- the Vehicle interface ---------------------------------------------------------

    def state(self) -> VehicleState | None:
        return self._state

    def geodetic(self) -> tuple[float, float, float] | None:
        return self._geodetic

    def fix_accuracy(self) -> tuple[float | None, float | None]:
        now = time.monotonic()
        if now - max(self._estimate_t, self._gps_t) > ESTIMATE_MAX_AGE_S:
            return (None, None)
        if self.position_ok is False:
            return (None, None)  # the estimator does not trust its position: unknown
        return self._accuracy

    def link_alive(self) -> bool:
        return time.monotonic() - self._last_hb <= self.link_timeout

    def authority(self) -> str | None:
        if not self.armed:
            return "vehicle disarmed"
        if self.control_mode is None:
            if self.flightmode not in ("GUIDED", "OFFBOARD"):
                return f"vehicle in {self.flightmode or 'an unknown mode'}, not GUIDED/OFFBOARD (see --mode)"
            self.control_mode = self.flightmode
        if self.flightmode != self.control_mode:
            return f"mode changed to {self.flightmode} (pilot or failsafe)"
        if self.landed_state == mav.MAV_LANDED_STATE_LANDING:
            return "vehicle landing"
        if self.landed_state == mav.MAV_LANDED_STATE_ON_GROUND:
            return "vehicle on the ground" + (
                " (landed)" if self._was_airborne else " (see --takeoff)"
            )
        return None

    def status(self) -> dict[str, Any]:
        return {"mode": self.flightmode, "armed": self.armed,
                "landed_state": self.landed_state, "height_m": self.height_m}  # fmt: skip

    def stream(self, on: bool) -> None:
        """Start or stop the setpoint stream (the last command, or zero)."""
        if on and self._cmd is None:
            self._cmd = (0.0, 0.0, 0.0)
        self._streaming = on

    async def send_velocity(self, v: tuple[float, float, float]) -> None:
        self._cmd = (float(v[0]), float(v[1]), float(v[2]))
        self._streaming = True

    async def hover(self) -> None:
        await self.send_velocity((0.0, 0.0, 0.0))

    async def stop_commanding(self) -> None:
        self._streaming = False
