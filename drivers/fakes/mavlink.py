"""A fake MAVLink vehicle on loopback that speaks the real protocol (pymavlink) and behaves
like the firmware it imitates, for tests and demos.

Two profiles (``profile="arducopter"`` or ``"px4"``), the wire rules of
:mod:`drivers.vehicles.mavlink` and the firmware behaviours the gateway must cope with:

* **Readiness.** For ``ready_after_s`` after start the vehicle has no position estimate:
  SYS_STATUS lacks ``MAV_SYS_STATUS_PREARM_CHECK`` in its health bits, EKF_STATUS_REPORT
  (ArduCopter) / ESTIMATOR_STATUS (PX4) lack the absolute horizontal position flag,
  GPS_RAW_INT has no 3D fix, and a prearm STATUSTEXT is sent every few seconds.
* **Arming** is refused until ready: ArduCopter answers ``MAV_RESULT_FAILED`` with
  ``PreArm: Need Position Estimate``, PX4 ``MAV_RESULT_TEMPORARILY_REJECTED`` with a
  ``Preflight Fail`` text. Armed and on the ground for ``disarm_delay_s`` (10 s, both
  firmwares' default) -> it disarms itself.
* **ArduCopter GUIDED.** MAV_CMD_NAV_TAKEOFF (armed, landed, GUIDED) climbs at
  ``takeoff_speed`` to the altitude; a velocity setpoint during the takeoff replaces it,
  and velocity setpoints do not lift a landed vehicle. Velocity setpoints older than 3 s
  -> it stops (the guided-mode timeout).
* **PX4 OFFBOARD.** The switch is refused unless setpoints are streaming; an upward
  velocity setpoint takes off. Setpoints stopping for ``offboard_loss_s`` -> failsafe to
  Hold (``LOITER``). (COM_OF_LOSS_T is 1.0 s in current firmware; 0.5 s here, stricter.)
* **Land** (MAV_CMD_NAV_LAND, or mode LAND): descends at 1 m/s, disarms on the ground.
* **The pilot**: :meth:`pilot_mode` switches the mode as an RC switch would.
* **GPS accuracy**: :meth:`degrade_gps` changes GPS_RAW_INT ``h_acc``/``v_acc``/``eph``
  and (PX4) ESTIMATOR_STATUS ``pos_horiz_accuracy``.

HEARTBEAT carries the profile's autopilot and custom mode (ArduCopter mode numbers, PX4
``main << 16 | sub << 24``); EXTENDED_SYS_STATE the landed state; LOCAL_POSITION_NED and
GLOBAL_POSITION_INT the state. A fake started with ``armed=True, mode="OFFBOARD"`` in the
air is a vehicle already handed to the gateway; its offboard-loss timer starts with the
first setpoint.

Run one as a process: ``python -m drivers.fakes.mavlink --port 14560 --profile arducopter``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from drivers.fakes._threads import start_threads, stop_threads
from drivers.link.frames import GeoOrigin

log = logging.getLogger(__name__)

# The wire constants (pymavlink with v2 framing, the velocity-only type mask) are the
# driver's: one definition of the protocol on both ends of the loopback.
from drivers.vehicles.mavlink import VELOCITY_ONLY_MASK, mav, mavutil  # noqa: E402

GROUND_M = 0.05  # below this height above the start the vehicle is on the ground
GUIDED_TIMEOUT_S = 3.0  # ArduCopter: velocity commands expire after 3 s
LAND_SPEED_M_S = 1.0
PREARM_TEXT_PERIOD_S = 3.0
EKF_READY_FLAGS = (
    mav.EKF_ATTITUDE | mav.EKF_VELOCITY_HORIZ | mav.EKF_VELOCITY_VERT | mav.EKF_POS_HORIZ_REL
    | mav.EKF_POS_HORIZ_ABS | mav.EKF_POS_VERT_ABS | mav.EKF_PRED_POS_HORIZ_REL
    | mav.EKF_PRED_POS_HORIZ_ABS
)  # fmt: skip
PX4_ESTIMATOR_READY = (
    mav.ESTIMATOR_ATTITUDE | mav.ESTIMATOR_VELOCITY_HORIZ | mav.ESTIMATOR_VELOCITY_VERT
    | mav.ESTIMATOR_POS_HORIZ_REL | mav.ESTIMATOR_POS_HORIZ_ABS | mav.ESTIMATOR_POS_VERT_ABS
)  # fmt: skip
SENSORS = mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_GPS


@dataclass(frozen=True)
class Profile:
    name: str
    autopilot: int
    idle_mode: str  # the mode the vehicle boots in
    guided_mode: str  # the mode that takes velocity setpoints
    failsafe_mode: str  # where PX4 goes when the offboard stream stops
    land_mode: str
    arm_refused: int  # MAV_RESULT of an arm refused for lack of readiness
    prearm_text: str


PROFILES = {
    "arducopter": Profile("arducopter", mav.MAV_AUTOPILOT_ARDUPILOTMEGA, "STABILIZE", "GUIDED",
                          "LOITER", "LAND", mav.MAV_RESULT_FAILED, "PreArm: Need Position Estimate"),
    "px4": Profile("px4", mav.MAV_AUTOPILOT_PX4, "POSCTL", "OFFBOARD", "LOITER", "LAND",
                   mav.MAV_RESULT_TEMPORARILY_REJECTED,
                   "Preflight Fail: horizontal position estimate error"),
}  # fmt: skip


def custom_mode(profile: Profile, mode: str) -> int:
    """HEARTBEAT custom_mode of a mode name (pymavlink's own mode tables)."""
    if profile.autopilot == mav.MAV_AUTOPILOT_PX4:
        _, main, sub = mavutil.px4_map[mode]
        return int(main) << 16 | int(sub) << 24
    by_name = {v: k for k, v in mavutil.mode_mapping_acm.items()}
    return int(by_name[mode])


def mode_name(profile: Profile, main: float, sub: float) -> str | None:
    """The mode a DO_SET_MODE (param2, param3) selects, or None if unknown."""
    if profile.autopilot == mav.MAV_AUTOPILOT_PX4:
        for name, (_, m, s) in mavutil.px4_map.items():
            if m == int(main) and (s == int(sub) or m != mavutil.PX4_CUSTOM_MAIN_MODE_AUTO):
                return str(name)
        return None
    name = mavutil.mode_mapping_acm.get(int(main))
    return None if name is None else str(name)


@dataclass
class Setpoint:
    time_s: float
    frame: int
    type_mask: int
    velocity_ned: tuple[float, float, float]
    source: tuple[int, int]


@dataclass
class FakeVehicle:
    """Starts with :meth:`start`, stops with :meth:`stop`; NED internally, like an autopilot."""

    port: int
    north: float = 0.0
    east: float = 0.0
    down: float = 0.0
    host: str = "127.0.0.1"
    profile: str = "px4"
    ready_after_s: float = 0.0
    armed: bool = False
    mode: str | None = None  # default: the profile's idle mode
    max_accel: float = 5.0
    takeoff_speed: float = 1.0  # [m/s]
    disarm_delay_s: float = 10.0
    offboard_loss_s: float = 0.5
    gps_h_acc_m: float = 0.3
    gps_v_acc_m: float = 0.5
    report_readiness: bool = True  # False: no prearm bit, no EKF/estimator report (older firmware)
    origin: GeoOrigin = field(default_factory=lambda: GeoOrigin(47.397742, 8.545594, 488.0))
    system: int = 1
    setpoints: list[Setpoint] = field(default_factory=list)
    commands: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    texts: list[str] = field(default_factory=list)
    events: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.profile not in PROFILES:
            raise ValueError(f"profile: {self.profile!r} is not one of {sorted(PROFILES)}")
        self.p = PROFILES[self.profile]
        self.mode = self.mode or self.p.idle_mode
        self.ground_d = max(self.down, 0.0)  # NED down of the ground (the start, if landed)
        self.pos = [self.north, self.east, self.down]
        self.vel = [0.0, 0.0, 0.0]
        self.cmd = [0.0, 0.0, 0.0]
        self.last_setpoint = -math.inf
        self.takeoff_alt: float | None = None  # [m above ground] while a takeoff runs
        self.landing = False
        self.on_ground_since: float | None = None
        self.intervals: dict[int, float] = {}  # message id -> seconds (SET_MESSAGE_INTERVAL)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.m: Any = None
        self.t0 = time.monotonic()

    # -- the pilot and the environment -------------------------------------------------

    def ready(self) -> bool:
        return time.monotonic() - self.t0 >= self.ready_after_s

    def height_m(self) -> float:
        return self.ground_d - self.pos[2]

    def landed(self) -> bool:
        return self.height_m() <= GROUND_M and self.takeoff_alt is None

    def pilot_mode(self, mode: str) -> None:
        """The pilot flips the mode switch (e.g. LOITER, POSCTL, LAND)."""
        with self._lock:
            self._set_mode(mode, "pilot")

    def degrade_gps(self, h_acc_m: float, v_acc_m: float) -> None:
        self.gps_h_acc_m, self.gps_v_acc_m = h_acc_m, v_acc_m

    # -- lifecycle -------------------------------------------------------------------------

    def start(self) -> FakeVehicle:
        self.m = mavutil.mavlink_connection(f"udpin:{self.host}:{self.port}", source_system=self.system,
                                            source_component=1)  # fmt: skip
        self.t0 = time.monotonic()
        start_threads((self._rx, self._physics, self._tx), self._threads)
        return self

    def stop(self) -> None:
        stop_threads(self._stop, self._threads)
        if self.m is not None:
            self.m.close()

    # -- firmware rules --------------------------------------------------------------------

    def _text(self, severity: int, text: str) -> None:
        self.texts.append(text)
        with contextlib.suppress(OSError):
            self.m.mav.statustext_send(severity, text.encode()[:50])

    def _set_mode(self, mode: str, who: str) -> None:
        if mode != self.mode:
            self.events.append(f"mode {self.mode} -> {mode} ({who})")
            self.mode = mode
        if mode == self.p.land_mode:
            self.landing = True
            self.takeoff_alt = None
        else:
            self.landing = False

    def _disarm(self, why: str) -> None:
        if self.armed:
            self.armed = False
            self.takeoff_alt = None
            self.events.append(f"disarmed ({why})")
            self._text(mav.MAV_SEVERITY_INFO, f"Disarming motors: {why}")

    def _command(self, cmd: int, p: tuple[float, ...]) -> int:
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            if p[1] > 0:
                self.intervals[int(p[0])] = p[1] / 1e6
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] != 1:
                self._disarm("commanded")
                return mav.MAV_RESULT_ACCEPTED
            if not self.ready():
                self._text(mav.MAV_SEVERITY_CRITICAL, self.p.prearm_text)
                return self.p.arm_refused
            if not self.armed:
                self.armed = True
                self.on_ground_since = time.monotonic()
                self.events.append("armed")
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            name = mode_name(self.p, p[1], p[2])
            if name is None:
                return mav.MAV_RESULT_DENIED
            if name == "OFFBOARD" and time.monotonic() - self.last_setpoint > self.offboard_loss_s:
                self._text(mav.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")  # fmt: skip
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
            if name == "GUIDED" and not self.ready():
                self._text(
                    mav.MAV_SEVERITY_CRITICAL, "Mode change failed: GUIDED requires position"
                )
                return mav.MAV_RESULT_FAILED
            self._set_mode(name, "commanded")
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            if self.p.name != "arducopter":
                return mav.MAV_RESULT_UNSUPPORTED  # this fake's PX4 takes off in OFFBOARD
            if not (self.armed and self.mode == "GUIDED" and self.landed()):
                return mav.MAV_RESULT_FAILED
            self.takeoff_alt = float(p[6])
            self.events.append(f"takeoff to {p[6]:.1f} m")
            return mav.MAV_RESULT_ACCEPTED
        if cmd == mav.MAV_CMD_NAV_LAND:
            self._set_mode(self.p.land_mode, "commanded")
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_UNSUPPORTED

    def _setpoint(self, sp: Setpoint) -> None:
        self.setpoints.append(sp)
        if sp.type_mask != VELOCITY_ONLY_MASK or sp.frame != mav.MAV_FRAME_LOCAL_NED:
            return
        self.last_setpoint = sp.time_s
        if self.mode != self.p.guided_mode:
            return  # ignored outside GUIDED / OFFBOARD
        if self.takeoff_alt is not None:
            # ArduCopter: a velocity target replaces the takeoff in progress.
            self.events.append(
                f"takeoff cancelled by a velocity setpoint at {self.height_m():.2f} m"
            )
            self.takeoff_alt = None
        self.cmd = list(sp.velocity_ned)

    def _target_velocity(self, now: float) -> list[float]:
        if not self.armed:
            return [0.0, 0.0, 0.0]
        if self.landing:
            return [0.0, 0.0, LAND_SPEED_M_S]
        if self.takeoff_alt is not None:
            return [0.0, 0.0, -self.takeoff_speed]
        if self.mode != self.p.guided_mode:
            return [0.0, 0.0, 0.0]  # LOITER / POSCTL with centred sticks: hold
        age = now - self.last_setpoint
        if self.p.name == "arducopter":
            if self.landed():
                return [0.0, 0.0, 0.0]  # velocity setpoints do not take off
            return self.cmd if age <= GUIDED_TIMEOUT_S else [0.0, 0.0, 0.0]
        return self.cmd if age <= self.offboard_loss_s else [0.0, 0.0, 0.0]

    def _rules(self, now: float) -> None:
        p = self.p
        if (p.name == "px4" and self.mode == "OFFBOARD" and self.last_setpoint > -math.inf
                and now - self.last_setpoint > self.offboard_loss_s):  # fmt: skip
            self._set_mode(p.failsafe_mode, "failsafe: offboard lost")
            self._text(mav.MAV_SEVERITY_CRITICAL, "Failsafe: offboard signal lost, holding")
        if self.takeoff_alt is not None and self.height_m() >= self.takeoff_alt - 0.05:
            self.events.append("takeoff complete")
            self.takeoff_alt = None
        on_ground = self.landed()
        if on_ground and self.landing and self.armed:
            self._disarm("landed")
            self.landing = False
        if on_ground and self.armed:
            if self.on_ground_since is None:
                self.on_ground_since = now
            elif now - self.on_ground_since >= self.disarm_delay_s:
                self._disarm("auto-disarm on the ground")
        else:
            self.on_ground_since = None

    # -- threads ---------------------------------------------------------------------------

    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.m.recv_match(blocking=True, timeout=0.05)
            except OSError:
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "SET_POSITION_TARGET_LOCAL_NED":
                if msg.target_system not in (0, self.system):
                    continue
                sp = Setpoint(time.monotonic(), msg.coordinate_frame, msg.type_mask,
                              (msg.vx, msg.vy, msg.vz), (msg.get_srcSystem(), msg.get_srcComponent()))  # fmt: skip
                with self._lock:
                    self._setpoint(sp)
            elif kind == "COMMAND_LONG":
                if msg.target_system not in (0, self.system):
                    continue
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                          msg.param7)  # fmt: skip
                self.commands.append((msg.command, params))
                with self._lock:
                    result = self._command(msg.command, params)
                self.m.mav.command_ack_send(msg.command, result)

    def _physics(self) -> None:
        # Integrates the time that really passed (capped), so a loaded machine slows the
        # tick rate, not the vehicle's clock.
        last = time.monotonic()
        while not self._stop.wait(0.02):
            now = time.monotonic()
            dt, last = min(now - last, 0.1), now
            with self._lock:
                self._rules(now)
                target = self._target_velocity(now)
            dv = [t - v for t, v in zip(target, self.vel, strict=True)]
            norm = math.sqrt(sum(x * x for x in dv))
            lim = self.max_accel * dt
            if norm > lim:
                dv = [x * lim / norm for x in dv]
            self.vel = [v + x for v, x in zip(self.vel, dv, strict=True)]
            self.pos = [p + v * dt for p, v in zip(self.pos, self.vel, strict=True)]
            if self.pos[2] > self.ground_d:  # the ground
                self.pos[2] = self.ground_d
                self.vel[2] = min(self.vel[2], 0.0)

    def _landed_state(self) -> int:
        if self.takeoff_alt is not None:
            return int(mav.MAV_LANDED_STATE_TAKEOFF)
        if self.landed():
            return int(mav.MAV_LANDED_STATE_ON_GROUND)
        return int(mav.MAV_LANDED_STATE_LANDING if self.landing else mav.MAV_LANDED_STATE_IN_AIR)

    def _send(self, msg_id: int, now: float, ms: int) -> None:
        n, e, d = self.pos
        vn, ve, vd = self.vel
        ready = self.ready()
        m = self.m.mav
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
            )
            m.heartbeat_send(mav.MAV_TYPE_QUADROTOR, self.p.autopilot, base, custom_mode(self.p, str(self.mode)),
                             mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY)  # fmt: skip
        elif msg_id == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            m.local_position_ned_send(ms, n, e, d, vn, ve, vd)
        elif msg_id == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon, alt = self.origin.to_geodetic(e, n, -d)
            m.global_position_int_send(ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                       int(self.height_m() * 1000), int(vn * 100), int(ve * 100),
                                       int(vd * 100), 65535)  # fmt: skip
        elif msg_id == mav.MAVLINK_MSG_ID_SYS_STATUS:
            prearm = mav.MAV_SYS_STATUS_PREARM_CHECK if self.report_readiness else 0
            health = SENSORS | (prearm if ready else 0)
            m.sys_status_send(
                SENSORS | prearm, SENSORS | prearm, health, 200, 12000, -1, -1, 0, 0, 0, 0, 0, 0
            )
        elif msg_id == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            m.extended_sys_state_send(mav.MAV_VTOL_STATE_UNDEFINED, self._landed_state())
        elif msg_id == mav.MAVLINK_MSG_ID_GPS_RAW_INT:
            lat, lon, alt = self.origin.to_geodetic(e, n, -d)
            fix = (
                mav.GPS_FIX_TYPE_3D_FIX
                if ready or not self.report_readiness
                else mav.GPS_FIX_TYPE_NO_FIX
            )
            h_mm, v_mm = int(self.gps_h_acc_m * 1000), int(self.gps_v_acc_m * 1000)
            m.gps_raw_int_send(int((now - self.t0) * 1e6), fix, int(lat * 1e7), int(lon * 1e7),
                               int(alt * 1000), min(int(self.gps_h_acc_m * 100), 65534),
                               min(int(self.gps_v_acc_m * 100), 65534), 0, 65535, 12 if ready else 0,
                               int(alt * 1000), h_mm, v_mm, 0, 0)  # fmt: skip
        elif not self.report_readiness:
            return
        elif msg_id == mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT and self.p.name == "arducopter":
            flags = EKF_READY_FLAGS if ready else mav.EKF_ATTITUDE
            m.ekf_status_report_send(flags, 0.1, 0.1 if ready else 1.2, 0.1, 0.1, 0.0)
        elif msg_id == mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS and self.p.name == "px4":
            flags = PX4_ESTIMATOR_READY if ready else mav.ESTIMATOR_ATTITUDE
            m.estimator_status_send(int((now - self.t0) * 1e6), flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0,
                                    self.gps_h_acc_m, self.gps_v_acc_m)  # fmt: skip

    def _tx(self) -> None:
        default = {
            mav.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.05,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.2, mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
            mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2, mav.MAVLINK_MSG_ID_GPS_RAW_INT: 0.5,
            mav.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 0.5, mav.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 0.5,
        }  # fmt: skip
        nxt = dict.fromkeys(default, 0.0)
        next_text = 0.0
        while not self._stop.wait(0.005):
            now = time.monotonic()
            ms = int((now - self.t0) * 1000) & 0xFFFFFFFF
            try:
                with self._lock:
                    for msg_id in default:
                        if now >= nxt[msg_id]:
                            self._send(msg_id, now, ms)
                            nxt[msg_id] = now + self.intervals.get(msg_id, default[msg_id])
                    if not self.ready() and now >= next_text:
                        self._text(mav.MAV_SEVERITY_CRITICAL, self.p.prearm_text)
                        next_text = now + PREARM_TEXT_PERIOD_S
            except OSError:
                # udpin has no peer until the gateway's first datagram: nothing to send to.
                continue


def main() -> None:
    ap = argparse.ArgumentParser(
        description="A fake MAVLink vehicle (ArduCopter or PX4) on loopback"
    )
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--profile", choices=sorted(PROFILES), default="px4")
    ap.add_argument("--east", type=float, default=0.0)
    ap.add_argument("--north", type=float, default=0.0)
    ap.add_argument("--up", type=float, default=0.0, help="start height [m]; 0: on the ground")
    ap.add_argument("--ready-after", type=float, default=0.0, help="no position estimate for S s")
    ap.add_argument("--gps-accuracy", default="0.3,0.5", help="H,V GPS accuracy [m]")
    ap.add_argument("--pilot-mode-after", default=None, help="S:MODE, e.g. 20:LOITER")
    ap.add_argument("--system", type=int, default=1, help="MAVLink system id")
    a = ap.parse_args()
    h, v = (float(x) for x in a.gps_accuracy.split(","))
    fake = FakeVehicle(a.port, north=a.north, east=a.east, down=-a.up, host=a.host, profile=a.profile,
                       ready_after_s=a.ready_after, gps_h_acc_m=h, gps_v_acc_m=v, system=a.system)  # fmt: skip
    fake.start()
    pilot = None
    if a.pilot_mode_after:
        s, _, mode = a.pilot_mode_after.partition(":")
        pilot = (time.monotonic() + float(s), mode)
    try:
        while True:
            time.sleep(0.1)
            if pilot is not None and time.monotonic() >= pilot[0]:
                fake.pilot_mode(pilot[1])
                pilot = None
    except KeyboardInterrupt:
        fake.stop()


if __name__ == "__main__":
    main()
