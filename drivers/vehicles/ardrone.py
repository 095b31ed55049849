"""Parrot AR.Drone 2.0: AT commands, navdata, and a velocity controller.

Wire rules kept next to the code:

* AT commands over UDP 5556: ``AT*NAME=<seq>[,args]\\r``; floats are sent as the int32
  with the same bits; several commands may share a datagram of at most 1024 characters,
  never split. Sequence numbers count commands from 1 (1 also resets the drone's count).
* REF carries the base bits 18, 20, 22, 24, 28 always; bit 9 = fly, bit 8 = emergency.
  It is re-sent every cycle with PCMD, every 30 ms; two commands must never be more than
  2 s apart (the drone's communication watchdog).
* PCMD flag bit 0 = use the values; flag 0 is the drone's own hover (position hold).
  Roll/pitch are tilt fractions (negative pitch = nose down = forward), gaz a vertical
  speed fraction, yaw a rate fraction.
* Navdata on UDP 5554: ask with ``01 00 00 00``; a packet is a 16-byte header (magic
  0x55667788, state bits, sequence, vision flag) and options (u16 tag, u16 size incl. the
  4 header bytes); the last option (tag 0xFFFF) holds the unsigned 32-bit sum of all
  bytes before it. Packets not newer than the last are dropped. A freshly booted drone
  is in bootstrap; ``general:navdata_demo`` = TRUE (with the config ACK handshake) gets
  the demo option (tag 0): flight state, battery %, angles [mdeg], altitude [mm],
  velocity [mm/s, body frame: x forward, y right].
* The drone takes tilts, not velocities: a PI loop on the velocity error in the body
  frame turns the commanded velocity into roll/pitch; vertical speed maps to gaz.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from drivers.vehicles.base import Vehicle, VehicleState

log = logging.getLogger(__name__)

AT_PORT = 5556
NAVDATA_PORT = 5554
MAX_DATAGRAM = 1024
CYCLE_S = 0.030
REF_BASE = (1 << 18) | (1 << 20) | (1 << 22) | (1 << 24) | (1 << 28)  # 290717696
REF_FLY = 1 << 9
REF_EMERGENCY = 1 << 8
NAV_MAGIC = 0x55667788
NAV_MAGIC_DIFF = 0x55667789
TAG_DEMO = 0
TAG_CHECKSUM = 0xFFFF
# Drone state bits (navdata header).
STATE_FLYING = 1 << 0
STATE_COMMAND_ACK = 1 << 6
STATE_NAVDATA_DEMO = 1 << 10
STATE_BOOTSTRAP = 1 << 11
STATE_LOW_BATTERY = 1 << 15
STATE_COM_WATCHDOG = 1 << 30
STATE_EMERGENCY = 1 << 31
EULER_ANGLE_MAX_RAD = 0.2094  # control:euler_angle_max default (12 deg): full-scale tilt
VZ_MAX_M_S = 0.7  # control:control_vz_max default (700 mm/s): full-scale gaz


def f2i(x: float) -> int:
    """The int32 with the same bits as the float32 x (how AT commands carry floats).

    Beyond the float32 range the value is ±inf, as a C cast to float gives (python-ardrone
    and node-ar-drone do the same); ``struct`` alone would raise OverflowError."""
    try:
        packed = struct.pack("<f", x)
    except OverflowError:
        packed = struct.pack("<f", math.copysign(math.inf, x))
    return int(struct.unpack("<i", packed)[0])


def i2f(i: int) -> float:
    return float(struct.unpack("<f", struct.pack("<i", i))[0])


class AtEncoder:
    """Numbered AT commands, packed into datagrams within the size limit."""

    def __init__(self) -> None:
        self.seq = 0

    def _cmd(self, name: str, *args: Any) -> str:
        self.seq += 1
        tail = "".join(f",{a}" for a in args)
        return f"AT*{name}={self.seq}{tail}\r"

    def ref(self, fly: bool, emergency: bool = False) -> str:
        return self._cmd(
            "REF", REF_BASE | (REF_FLY if fly else 0) | (REF_EMERGENCY if emergency else 0)
        )

    def pcmd(self, roll: float, pitch: float, gaz: float, yaw: float) -> str:
        return self._cmd("PCMD", 1, f2i(roll), f2i(pitch), f2i(gaz), f2i(yaw))

    def hover(self) -> str:
        return self._cmd("PCMD", 0, 0, 0, 0, 0)

    def ftrim(self) -> str:
        return self._cmd("FTRIM")

    def config(self, key: str, value: str) -> str:
        return self._cmd("CONFIG", f'"{key}"', f'"{value}"')

    def ctrl(self, mode: int) -> str:
        return self._cmd("CTRL", mode, 0)

    def comwdg(self) -> str:
        return self._cmd("COMWDG")


def pack_datagrams(commands: list[str]) -> list[bytes]:
    """Commands in as few datagrams as fit in MAX_DATAGRAM characters, none split."""
    out: list[bytes] = []
    cur = ""
    for c in commands:
        if len(c) > MAX_DATAGRAM:
            raise ValueError(f"AT command longer than {MAX_DATAGRAM} characters")
        if len(cur) + len(c) > MAX_DATAGRAM:
            out.append(cur.encode())
            cur = ""
        cur += c
    if cur:
        out.append(cur.encode())
    return out


@dataclass(frozen=True)
class Navdata:
    state: int
    seq: int
    vision: int
    demo: dict[str, float] | None = None
    options: tuple[int, ...] = ()

    @property
    def flying(self) -> bool:
        return bool(self.state & STATE_FLYING)

    @property
    def emergency(self) -> bool:
        return bool(self.state & STATE_EMERGENCY)

    @property
    def low_battery(self) -> bool:
        return bool(self.state & STATE_LOW_BATTERY)

    @property
    def watchdog(self) -> bool:
        return bool(self.state & STATE_COM_WATCHDOG)

    @property
    def bootstrap(self) -> bool:
        return bool(self.state & STATE_BOOTSTRAP)

    @property
    def ack(self) -> bool:
        return bool(self.state & STATE_COMMAND_ACK)


_DEMO = struct.Struct("<IIfffiffff")


def parse_navdata(data: bytes) -> Navdata | None:
    """A navdata packet, or None if malformed (size, magic, option walk, checksum)."""
    if len(data) < 24 or len(data) > 4096:
        return None
    magic, state, seq, vision = struct.unpack_from("<IIII", data, 0)
    if magic not in (NAV_MAGIC, NAV_MAGIC_DIFF):
        return None
    off = 16
    demo = None
    tags = []
    while off + 4 <= len(data):
        tag, size = struct.unpack_from("<HH", data, off)
        if size < 4 or off + size > len(data):
            return None
        tags.append(tag)
        if tag == TAG_CHECKSUM:
            if size != 8:
                return None
            (cks,) = struct.unpack_from("<I", data, off + 4)
            if cks != (sum(data[:off]) & 0xFFFFFFFF):
                return None
            return Navdata(state, seq, vision, demo, tuple(tags))
        if tag == TAG_DEMO and size >= 4 + _DEMO.size:
            ctrl, bat, theta, phi, psi, alt, vx, vy, vz, _frames = _DEMO.unpack_from(data, off + 4)
            demo = {"ctrl_state": ctrl >> 16, "battery_pct": bat, "theta_mdeg": theta, "phi_mdeg": phi,
                    "psi_mdeg": psi, "altitude_mm": alt, "vx_mm_s": vx, "vy_mm_s": vy, "vz_mm_s": vz}  # fmt: skip
        off += size
    return None  # no checksum option


def build_navdata(state: int, seq: int, demo: dict[str, float] | None, vision: int = 0) -> bytes:
    """A navdata packet (for the fake drone): header, optional demo option, checksum."""
    out = struct.pack("<IIII", NAV_MAGIC, state & 0xFFFFFFFF, seq & 0xFFFFFFFF, vision)
    if demo is not None:
        body = _DEMO.pack(int(demo.get("ctrl_state", 0)) << 16, int(demo.get("battery_pct", 100)),
                          demo.get("theta_mdeg", 0.0), demo.get("phi_mdeg", 0.0), demo.get("psi_mdeg", 0.0),
                          int(demo.get("altitude_mm", 0)), demo.get("vx_mm_s", 0.0), demo.get("vy_mm_s", 0.0),
                          demo.get("vz_mm_s", 0.0), 0)  # fmt: skip
        body += bytes(148 - 4 - len(body))  # the deprecated camera/detection fields, zeroed
        out += struct.pack("<HH", TAG_DEMO, 148) + body
    cks = sum(out) & 0xFFFFFFFF
    return out + struct.pack("<HHI", TAG_CHECKSUM, 8, cks)


@dataclass
class VelocityController:
    """PI on the body-frame velocity error -> (roll, pitch) tilt fractions; gaz from vz.

    Gains tuned on the fake drone's flight model (tilt -> acceleration g tan(tilt), drag)."""

    kp: float = 0.6
    ki: float = 0.4
    limit: float = 0.6  # largest tilt fraction used (of euler_angle_max)
    integral: list[float] = field(default_factory=lambda: [0.0, 0.0])

    def reset(self) -> None:
        self.integral = [0.0, 0.0]

    def step(
        self, cmd_fwd: float, cmd_right: float, meas_fwd: float, meas_right: float, dt: float
    ) -> tuple[float, float]:
        out = []
        for k, (c, m) in enumerate(((cmd_fwd, meas_fwd), (cmd_right, meas_right))):
            e = c - m
            u = self.kp * e + self.ki * self.integral[k]
            if abs(u) < self.limit:  # no wind-up while saturated
                self.integral[k] += e * dt
            out.append(max(-self.limit, min(self.limit, u)))
        # Forward needs nose down (negative pitch); right needs positive roll.
        return out[1], -out[0]


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_packet: Any = None) -> None:
        self.on_packet = on_packet
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.on_packet is not None:
            self.on_packet(data)


class ArDroneVehicle(Vehicle):
    """The gateway's AR.Drone 2.0 adapter (``--vehicle ardrone:IP``).

    Position is dead-reckoned from the navdata velocities (the drone has no GPS), starting
    at ``start`` in the swarm frame; ``yaw0`` is the ENU heading of the drone's zero psi.
    """

    name = "ardrone"

    def __init__(self, ip: str = "192.168.1.1", *, at_port: int = AT_PORT, nav_port: int = NAVDATA_PORT,
                 start: tuple[float, float, float] = (0.0, 0.0, 0.0), yaw0: float = 0.0,
                 link_timeout_s: float = 1.0, takeoff: bool = False) -> None:  # fmt: skip
        self.ip = ip
        self.at_addr = (ip, at_port)
        self.nav_addr = (ip, nav_port)
        self.pos = list(start)
        self.yaw0 = yaw0
        self.link_timeout = link_timeout_s
        self.want_takeoff = takeoff
        self.enc = AtEncoder()
        self.ctl = VelocityController()
        self.nav: Navdata | None = None
        self._was_flying = False
        self._last_nav = -1e9
        self._last_t: float | None = None
        self._vel = [0.0, 0.0, 0.0]
        self._yaw = yaw0
        self._cmd: tuple[float, float, float] | None = None
        self._hover = True
        self._commanding = True
        self.fly = False
        self.emergency_request = False
        self._at: _Udp | None = None
        self._navp: _Udp | None = None
        self._task: asyncio.Task[None] | None = None
        self.sent = 0
        self.dropped_navdata = 0

    def _on_nav(self, data: bytes) -> None:
        nd = parse_navdata(data)
        if nd is None:
            self.dropped_navdata += 1
            return
        if self.nav is not None and nd.seq <= self.nav.seq and nd.seq != 1:
            self.dropped_navdata += 1  # old or repeated packet
            return
        now = time.monotonic()
        if nd.demo is not None:
            d = nd.demo
            self._yaw = self.yaw0 - math.radians(d["psi_mdeg"] / 1000.0)
            fwd, right = d["vx_mm_s"] / 1000.0, d["vy_mm_s"] / 1000.0
            c, s = math.cos(self._yaw), math.sin(self._yaw)
            # Body (forward, right) to ENU: forward along the heading, right at -90 deg.
            self._vel = [c * fwd + s * right, s * fwd - c * right, d["vz_mm_s"] / 1000.0]
            if self._last_t is not None:
                dt = min(now - self._last_t, 0.5)
                self.pos[0] += self._vel[0] * dt
                self.pos[1] += self._vel[1] * dt
            self.pos[2] = d["altitude_mm"] / 1000.0
            self._last_t = now
        self.nav = nd
        self._last_nav = now

    async def start(self, timeout_s: float = 5.0) -> None:
        loop = asyncio.get_running_loop()
        _, self._at = await loop.create_datagram_endpoint(_Udp, remote_addr=self.at_addr)
        _, self._navp = await loop.create_datagram_endpoint(
            lambda: _Udp(self._on_nav), local_addr=("0.0.0.0", 0)
        )
        t0 = time.monotonic()
        while self.nav is None:
            self._navp.transport.sendto(b"\x01\x00\x00\x00", self.nav_addr)  # start the stream
            await asyncio.sleep(0.1)
            if time.monotonic() - t0 > timeout_s:
                raise ConnectionError(f"ardrone:{self.ip}: no navdata within {timeout_s} s")
        if self.nav.bootstrap or self.nav.demo is None:
            await self.configure("general:navdata_demo", "TRUE")
        self._send([self.enc.ref(False), self.enc.ftrim()])
        self._task = asyncio.create_task(self._stream())
        if self.want_takeoff:
            await self.takeoff()

    async def configure(self, key: str, value: str, timeout_s: float = 0.5) -> bool:
        """CONFIG with the ACK handshake: wait for the ACK bit, CTRL 5, wait for it to clear."""
        self._send([self.enc.config(key, value)])
        ok = await self._wait(lambda n: n.ack, timeout_s)
        t0 = time.monotonic()
        while self.nav is not None and self.nav.ack and time.monotonic() - t0 < timeout_s:
            self._send([self.enc.ctrl(5)])
            await asyncio.sleep(0.05)
        return ok

    async def _wait(self, pred: Any, timeout_s: float) -> bool:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            if self.nav is not None and pred(self.nav):
                return True
            await asyncio.sleep(0.01)
        return False

    def _send(self, cmds: list[str]) -> None:
        if self._at is None or self._at.transport is None:
            return
        for dg in pack_datagrams(cmds):
            self._at.transport.sendto(dg)
        self.sent += len(cmds)

    async def _stream(self) -> None:
        last = time.monotonic()
        while True:
            await asyncio.sleep(CYCLE_S)
            now = time.monotonic()
            dt, last = now - last, now
            if not self._commanding:
                continue  # the drone's watchdog takes over (it hovers, then lands)
            cmds = [self.enc.ref(self.fly, self.emergency_request)]
            self.emergency_request = False
            if self.nav is not None and self.nav.watchdog:
                cmds.append(self.enc.comwdg())
            if self._hover or self._cmd is None:
                self.ctl.reset()
                cmds.append(self.enc.hover())
            else:
                vx, vy, vz = self._cmd
                c, s = math.cos(self._yaw), math.sin(self._yaw)
                fwd, right = c * vx + s * vy, s * vx - c * vy
                mv = self._vel
                mfwd, mright = c * mv[0] + s * mv[1], s * mv[0] - c * mv[1]
                roll, pitch = self.ctl.step(fwd, right, mfwd, mright, dt)
                gaz = max(-1.0, min(1.0, vz / VZ_MAX_M_S))
                cmds.append(self.enc.pcmd(roll, pitch, gaz, 0.0))
            self._send(cmds)

    async def takeoff(self, timeout_s: float = 8.0) -> bool:
        self.fly = True
        return await self._wait(lambda n: n.flying, timeout_s)

    async def land(self, timeout_s: float = 8.0) -> bool:
        self.fly = False
        self._hover = True
        return await self._wait(lambda n: not n.flying, timeout_s)

    async def emergency(self) -> None:
        self.emergency_request = True

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for p in (self._at, self._navp):
            if p is not None and p.transport is not None:
                p.transport.close()

    def state(self) -> VehicleState | None:
        if self.nav is None or self._last_t is None:
            return None
        return VehicleState(self._last_t, (self.pos[0], self.pos[1], self.pos[2]),
                            (self._vel[0], self._vel[1], self._vel[2]), self._yaw)  # fmt: skip

    def status(self) -> dict[str, Any]:
        n = self.nav
        if n is None:
            return {}
        return {"flying": n.flying, "emergency": n.emergency, "low_battery": n.low_battery,
                "watchdog": n.watchdog, "battery_pct": n.demo["battery_pct"] if n.demo else None}  # fmt: skip

    def link_alive(self) -> bool:
        return time.monotonic() - self._last_nav <= self.link_timeout

    def authority(self) -> str | None:
        """The navdata's emergency flag, or the drone down again after flying."""
        n = self.nav
        if n is None:
            return None
        if n.emergency:
            return "vehicle in emergency (motors cut)"
        if n.flying:
            self._was_flying = True
        elif self._was_flying:
            return "vehicle landed (not flying)"
        return None

    async def send_velocity(self, v: tuple[float, float, float]) -> None:
        self._cmd = (float(v[0]), float(v[1]), float(v[2]))
        self._hover = False
        self._commanding = True

    async def hover(self) -> None:
        self._hover = True
        self._commanding = True

    async def stop_commanding(self) -> None:
        self._commanding = False
