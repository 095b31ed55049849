"""Slamtec RPLIDAR A1/A2 over pyserial; the protocol rules it follows:

* Requests ``A5 cmd [size payload checksum]`` (checksum: XOR of every byte before it).
* Every request with an answer gets a 7-byte descriptor ``A5 5A`` + u32 (length in bits
  0-29, send mode in bits 30-31) + data type.
* Standard scan samples are 5 bytes: S / !S / quality, C-bit + angle_q6 (low 7 bits),
  angle_q6 (high 8), distance_q2 (u16). Resynchronise by dropping bytes until
  ``(b0 ^ (b0 >> 1)) & 1`` and ``b1 & 1`` both hold, as the SDK does.
* GET_HEALTH's error code is little-endian (several libraries read it byte-swapped).
* A1 motor: the adapter's DTR, inverted (DTR low = motor on); A2 with an accessory
  board: SET_MOTOR_PWM (660 default). Both are done; a pty has no DTR (ENOTTY), which is
  tolerated.

:class:`LidarReader` keeps reading in a thread, assembles revolutions, and survives the
device being unplugged: it reports it, and reconnects with a back-off.
"""

from __future__ import annotations

import contextlib
import logging
import math
import struct
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

SYNC = 0xA5
SYNC2 = 0x5A
CMD_STOP = 0x25
CMD_RESET = 0x40
CMD_SCAN = 0x20
CMD_GET_INFO = 0x50
CMD_GET_HEALTH = 0x52
CMD_SET_MOTOR_PWM = 0xF0
TYPE_SCAN = 0x81
TYPE_INFO = 0x04
TYPE_HEALTH = 0x06
MODE_SINGLE = 0
MODE_MULTIPLE = 1  # the SDK's LOOP flag: bit 0 of the send mode (so mode 3 repeats too)
DEFAULT_PWM = 660
HEALTH = {0: "good", 1: "warning", 2: "error"}
BAUD = 115200


class LidarError(RuntimeError):
    """The device answered something that is not the protocol (or nothing)."""


def request(cmd: int, payload: bytes = b"") -> bytes:
    """A request frame; commands with a payload carry size and XOR checksum."""
    frame = bytes([SYNC, cmd])
    if payload:
        frame += bytes([len(payload)]) + payload
        cks = 0
        for b in frame:
            cks ^= b
        frame += bytes([cks])
    return frame


def parse_descriptor(data: bytes) -> tuple[int, int, int]:
    """(length, send mode, data type) of a 7-byte response descriptor."""
    if len(data) != 7 or data[0] != SYNC or data[1] != SYNC2:
        raise LidarError(f"bad response descriptor {data.hex()}")
    (word,) = struct.unpack("<I", data[2:6])
    return word & 0x3FFFFFFF, word >> 30, data[6]


def descriptor(length: int, mode: int, kind: int) -> bytes:
    return (
        bytes([SYNC, SYNC2])
        + struct.pack("<I", (length & 0x3FFFFFFF) | (mode << 30))
        + bytes([kind])
    )


def sample_valid(b0: int, b1: int) -> bool:
    return ((b0 ^ (b0 >> 1)) & 1) == 1 and (b1 & 1) == 1


def parse_sample(s: bytes) -> tuple[bool, int, float, float]:
    """(start of a revolution, quality 0-63, angle [deg, clockwise], distance [mm])."""
    start = bool(s[0] & 1)
    quality = s[0] >> 2
    angle_q6 = (s[1] >> 1) | (s[2] << 7)
    dist_q2 = s[3] | (s[4] << 8)
    return start, quality, angle_q6 / 64.0, dist_q2 / 4.0


def encode_sample(start: bool, quality: int, angle_deg: float, distance_mm: float) -> bytes:
    angle_q6 = int(round(angle_deg * 64.0)) % (360 * 64)
    dist_q2 = max(0, min(0xFFFF, int(round(distance_mm * 4.0))))
    b0 = (quality & 0x3F) << 2 | (1 if start else 2)
    return bytes([b0, ((angle_q6 & 0x7F) << 1) | 1, angle_q6 >> 7, dist_q2 & 0xFF, dist_q2 >> 8])


@dataclass(frozen=True)
class Scan:
    """One revolution: angles [deg, clockwise from forward] and distances [m] of valid
    samples (distance 0 means no return and is dropped)."""

    time_s: float
    angles_deg: tuple[float, ...]
    distances_m: tuple[float, ...]


class RPLidar:
    """Blocking protocol client on a pyserial port (a device path or a URL such as
    ``socket://127.0.0.1:5000``)."""

    def __init__(self, port: str, baudrate: int = BAUD, timeout_s: float = 1.0) -> None:
        import serial

        self.ser = serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s)
        self.resyncs = 0

    def close(self) -> None:
        self.ser.close()

    def _read(self, n: int) -> bytes:
        data = self.ser.read(n)
        if len(data) != n:
            raise LidarError(f"timeout: {len(data)} of {n} bytes")
        return bytes(data)

    def _ask(self, cmd: int, payload: bytes = b"") -> None:
        self.ser.write(request(cmd, payload))

    def _answer(self, kind: int) -> bytes:
        length, mode, got = parse_descriptor(self._read(7))
        if got != kind or mode != MODE_SINGLE:
            raise LidarError(f"expected type {kind:#x}, got {got:#x} (mode {mode})")
        return self._read(length)

    def info(self) -> dict[str, Any]:
        self._ask(CMD_GET_INFO)
        d = self._answer(TYPE_INFO)
        return {
            "model": d[0],
            # major.minor with the minor as two digits, as the SDK prints it (1.05).
            "firmware": f"{d[2]}.{d[1]:02d}",
            "hardware": d[3],
            "serial": d[4:20].hex(),
        }

    def health(self) -> tuple[str, int]:
        self._ask(CMD_GET_HEALTH)
        d = self._answer(TYPE_HEALTH)
        return HEALTH.get(d[0], f"unknown {d[0]}"), d[1] | (d[2] << 8)

    def motor(self, on: bool) -> None:
        with contextlib.suppress(OSError):  # a pty has no modem lines
            self.ser.dtr = not on  # A1: inverted DTR
        self._ask(CMD_SET_MOTOR_PWM, struct.pack("<H", DEFAULT_PWM if on else 0))

    def start_scan(self) -> None:
        self.motor(True)
        self._ask(CMD_SCAN)
        length, mode, kind = parse_descriptor(self._read(7))
        if kind != TYPE_SCAN or not mode & MODE_MULTIPLE or length != 5:
            raise LidarError(
                f"unexpected scan descriptor: type {kind:#x}, mode {mode}, length {length}"
            )

    def stop(self) -> None:
        self._ask(CMD_STOP)
        time.sleep(0.002)
        self.ser.reset_input_buffer()
        self.motor(False)

    def samples(self) -> Iterator[tuple[bool, int, float, float]]:
        buf = bytearray(self._read(5))
        while True:
            if sample_valid(buf[0], buf[1]):
                yield parse_sample(bytes(buf))
                buf = bytearray(self._read(5))
            else:
                # Lost sync (a corrupt byte): drop one byte and look again.
                self.resyncs += 1
                del buf[0]
                buf += self._read(1)

    def scans(self, min_points: int = 20) -> Iterator[Scan]:
        angles: list[float] = []
        dists: list[float] = []
        for start, _q, angle, dist in self.samples():
            if start and angles:
                if len(angles) >= min_points:
                    yield Scan(time.monotonic(), tuple(angles), tuple(dists))
                angles, dists = [], []
            if dist > 0.0:
                angles.append(angle)
                dists.append(dist / 1000.0)


class LidarReader:
    """Reads scans in a thread; ``latest()`` is the newest scan or None when there is no
    fresh one (unplugged, or not started). Reconnects after failures."""

    def __init__(self, port: str, max_age_s: float = 0.5, retry_s: float = 0.5) -> None:
        self.port = port
        self.max_age = max_age_s
        self.retry = retry_s
        self._scan: Scan | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.connected = False
        self.scans = 0
        self.errors = 0
        self.reconnects = 0
        self.resyncs = 0
        self.info: dict[str, Any] | None = None
        self.health: tuple[str, int] | None = None

    def start(self) -> LidarReader:
        self._thread = threading.Thread(target=self._run, name="rplidar", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(3.0)

    def latest(self, now: float | None = None) -> Scan | None:
        s = self._scan
        now = time.monotonic() if now is None else now
        return s if s is not None and now - s.time_s <= self.max_age else None

    def counters(self) -> dict[str, Any]:
        return {"connected": self.connected, "scans": self.scans, "errors": self.errors,
                "reconnects": self.reconnects, "resyncs": self.resyncs}  # fmt: skip

    def _run(self) -> None:
        first = True
        while not self._stop.is_set():
            dev: RPLidar | None = None
            try:
                dev = RPLidar(self.port)
                self.info = dev.info()
                self.health = dev.health()
                if self.health[0] == "error":
                    dev._ask(CMD_RESET)  # protection stop: the protocol's remedy
                    raise LidarError(f"health error code {self.health[1]}")
                dev.start_scan()
                self.connected = True
                if not first:
                    self.reconnects += 1
                    log.warning("lidar %s: reconnected", self.port)
                first = False
                for scan in dev.scans():
                    self._scan = scan
                    self.scans += 1
                    self.resyncs = dev.resyncs
                    if self._stop.is_set():
                        dev.stop()
                        break
            except Exception as exc:  # unplugged, timed out, garbage: report and retry
                self.errors += 1
                if self.connected:
                    log.error(
                        "lidar %s: lost (%s); sector unknown until it is back", self.port, exc
                    )
                self.connected = False
            finally:
                if dev is not None:
                    with contextlib.suppress(Exception):  # closing a dead port may fail too
                        dev.close()
            self._stop.wait(self.retry)


def angle_to_body(angle_deg: float) -> float:
    """RPLIDAR angles grow clockwise from forward; body angles counter-clockwise [rad]."""
    return -math.radians(angle_deg)
