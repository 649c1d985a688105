"""An RPLIDAR on a pseudo-terminal, speaking the published protocol, for the tests.

It answers GET_INFO, GET_HEALTH, RESET, STOP and SCAN as the protocol description
says, streams turns of a room (a wall ``wall_m`` away all round, an obstacle at
``obstacle_deg`` clockwise at ``obstacle_m``), and can corrupt, truncate or vanish
on request. Like a real UART it hears nothing when the port is opened at another speed
than ``baud`` (read from the pty's termios2, where pyserial sets it); ``mirrored`` plays
a device mounted upside down (its angles run the other way seen from above) and
``no_return`` one whose every sample is 0 (a covered window). The path handed to the
driver is a symlink (as udev makes ``/dev/rplidar``), so "the device comes back" is a new
pty behind the same path.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import struct
import threading
import time
import tty
from pathlib import Path

from services.lidar import rplidar as rp

S1_MODEL = 0x61
TCGETS2 = 0x802C542A  # struct termios2 (44 bytes): c_ospeed at offset 40 (x86_64, aarch64)


class FakeRplidar:
    def __init__(self, link: Path, *, samples_per_turn: int = 360, turn_hz: float = 10.0,
                 wall_m: float = 5.0, obstacle_deg: float = 0.0, obstacle_m: float = 1.5,
                 health: int = 0, model: int = S1_MODEL, baud: int | None = None,
                 mirrored: bool = False, no_return: bool = False) -> None:
        self.link = link
        self.samples_per_turn = samples_per_turn
        self.turn_hz = turn_hz
        self.wall_m, self.obstacle_deg, self.obstacle_m = wall_m, obstacle_deg, obstacle_m
        self.health = health
        self.model = model
        self.baud, self.mirrored, self.no_return = baud, mirrored, no_return
        self.requests: list[int] = []
        self.garbage_every_turn = b""  # bytes injected after each turn's first sample
        self.truncate_next = False  # cut the next turn's first sample short
        self._scanning = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.master = -1
        self.open()

    # ------------------------------------------------------------ lifecycle

    def open(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self._slave_name = os.ttyname(slave)
        self._slave = slave  # kept open so the pty survives the driver's reopen
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        self.link.symlink_to(self._slave_name)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def vanish(self) -> None:
        """The device is unplugged: the pty closes and the path goes away."""
        self._stop.set()
        self._scanning.clear()
        if self._thread:
            self._thread.join(2)
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    def close(self) -> None:
        self.vanish()

    # ------------------------------------------------------------ protocol

    def _write(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            os.write(self.master, data)

    def _port_baud(self) -> int | None:
        try:
            raw = fcntl.ioctl(self._slave, TCGETS2, bytes(44))
        except OSError:
            return None
        return struct.unpack_from("<I", raw, 40)[0]

    def _hears(self) -> bool:
        return self.baud is None or self._port_baud() in (None, self.baud)

    def _sample_range_m(self, angle_deg: float) -> float:
        if self.mirrored:  # upside down: what stands at clockwise a is reported at -a
            angle_deg = -angle_deg
        if self.no_return:
            return 0.0
        off = abs((angle_deg - self.obstacle_deg + 180) % 360 - 180)
        return self.obstacle_m if off <= 5.0 else self.wall_m

    def _turn_bytes(self) -> bytes:
        out = bytearray()
        for k in range(self.samples_per_turn):
            angle = 360.0 * k / self.samples_per_turn
            sample = rp.encode_sample(angle, self._sample_range_m(angle) * 1000, 47, k == 0)
            if k == 0 and self.truncate_next:
                sample = sample[:3]
                self.truncate_next = False
            out += sample
            if k == 0:
                out += self.garbage_every_turn
        return bytes(out)

    def _answer(self, cmd: int) -> None:
        self.requests.append(cmd)
        if cmd == rp.CMD_GET_INFO:
            self._write(rp.descriptor(rp.INFO_LEN, 0, rp.TYPE_INFO) +
                        bytes((self.model, 29, 1, 18)) + bytes(range(16)))
        elif cmd == rp.CMD_GET_HEALTH:
            self._write(rp.descriptor(rp.HEALTH_LEN, 0, rp.TYPE_HEALTH) +
                        bytes((self.health,)) + struct.pack("<H", 0x8001 if self.health else 0))
        elif cmd == rp.CMD_RESET:
            self._scanning.clear()
            self.health = 0  # a reset clears the fault
            self._write(b"RP S1 LIDAR System.\r\nFirmware Ver 1.29\r\n")  # the boot banner
        elif cmd == rp.CMD_STOP:
            self._scanning.clear()
        elif cmd == rp.CMD_SCAN:
            self._write(rp.descriptor(rp.SAMPLE_LEN, 1, rp.TYPE_SCAN))
            self._scanning.set()

    def _run(self) -> None:
        buf = bytearray()
        next_turn = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.01)
            except (OSError, ValueError):
                return
            if ready:
                try:
                    buf += os.read(self.master, 256)
                except OSError:
                    return
                while len(buf) >= 2:
                    if buf[0] != rp.SYNC:
                        del buf[0]
                        continue
                    cmd = buf[1]
                    if cmd & 0x80 or cmd == rp.CMD_SET_MOTOR_PWM:  # has a payload
                        if len(buf) < 3 or len(buf) < 4 + buf[2]:
                            break
                        del buf[:4 + buf[2]]
                        self.requests.append(cmd)
                        continue
                    del buf[:2]
                    if self._hears():  # at the wrong speed a request is line noise
                        self._answer(cmd)
            if self._scanning.is_set() and time.monotonic() >= next_turn:
                next_turn = time.monotonic() + 1.0 / self.turn_hz
                self._write(self._turn_bytes())
