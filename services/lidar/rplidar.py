"""SLAMTEC RPLIDAR (A1, A2, A3, S1) over a serial port: the driver.

The protocol is rplidar_protocol.py (its names are importable from here too). The driver
talks to any object with pyserial's ``read``/``write``/``reset_input_buffer`` and ``dtr``
(the A1/A2 USB adapters drive the motor enable from DTR); :func:`open_serial` makes one
from a path. Only :func:`open_serial` imports pyserial.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable
from typing import Any, Protocol

from services.lidar.rplidar_protocol import (  # noqa: F401  (the protocol's names)
    BAUD,
    CMD_GET_HEALTH,
    CMD_GET_INFO,
    CMD_RESET,
    CMD_SCAN,
    CMD_SET_MOTOR_PWM,
    CMD_STOP,
    DEFAULT_MOTOR_PWM,
    DESCRIPTOR_LEN,
    HEALTH_LEN,
    INFO_LEN,
    MODELS,
    SAMPLE_LEN,
    SYNC,
    SYNC2,
    TURN_BINS,
    TYPE_HEALTH,
    TYPE_INFO,
    TYPE_SCAN,
    DeviceInfo,
    RplidarError,
    ScanParser,
    descriptor,
    encode_sample,
    parse_descriptor,
    parse_health,
    parse_info,
    request,
    turn_to_ranges,
)

log = logging.getLogger(__name__)


class Port(Protocol):
    dtr: bool

    def read(self, size: int = 1) -> bytes: ...
    def write(self, data: bytes) -> int | None: ...
    def reset_input_buffer(self) -> None: ...
    def close(self) -> None: ...


def open_serial(path: str, baud: int, timeout_s: float = 0.1) -> Port:
    import serial  # pyserial: only the hardware path needs it

    try:
        port = serial.Serial(path, baud, timeout=timeout_s)
    except (serial.SerialException, OSError) as e:
        raise RplidarError(f"cannot open {path}: {e}") from e
    except ValueError as e:  # a rate the port's driver refuses (pyserial's custom baud)
        raise RplidarError(f"cannot open {path} at {baud} baud: {e}") from e
    return port  # type: ignore[no-any-return]


class RplidarDriver:
    """One open device: identify, check health, spin up, stream turns."""

    def __init__(self, port: Port, *, motor_pwm: int = DEFAULT_MOTOR_PWM,
                 response_timeout_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.port = port
        self.motor_pwm = motor_pwm
        self.timeout_s = response_timeout_s
        self.clock = clock
        self.parser = ScanParser()
        self.info: DeviceInfo | None = None

    # ---------------------------------------------------------------- requests

    def _read_exact(self, n: int) -> bytes:
        out = bytearray()
        deadline = self.clock() + self.timeout_s
        while len(out) < n:
            chunk = self.port.read(n - len(out))
            if chunk:
                out.extend(chunk)
            elif self.clock() > deadline:
                break
        return bytes(out)

    def _response(self, cmd: int, data_type: int, length: int) -> bytes:
        self.port.write(request(cmd))
        got_len, _, got_type = parse_descriptor(self._read_exact(DESCRIPTOR_LEN))
        if got_type != data_type or got_len != length:
            raise RplidarError(f"request 0x{cmd:02x}: answer of type 0x{got_type:02x} "
                               f"length {got_len}, expected 0x{data_type:02x} length {length}")
        raw = self._read_exact(length)
        if len(raw) != length:
            raise RplidarError(f"request 0x{cmd:02x}: {len(raw)} of {length} bytes")
        return raw

    def stop(self) -> None:
        self.port.write(request(CMD_STOP))
        time.sleep(0.002)  # the protocol asks for >= 1 ms before the next request
        self.port.reset_input_buffer()

    def get_info(self) -> DeviceInfo:
        self.info = parse_info(self._response(CMD_GET_INFO, TYPE_INFO, INFO_LEN))
        return self.info

    def get_health(self) -> tuple[str, int]:
        return parse_health(self._response(CMD_GET_HEALTH, TYPE_HEALTH, HEALTH_LEN))

    def reset(self) -> None:
        self.port.write(request(CMD_RESET))
        time.sleep(0.5)  # the core reboots and prints a banner: drop it
        self.port.reset_input_buffer()

    def _set_dtr(self, level: bool) -> None:
        try:
            self.port.dtr = level
        except OSError:  # a plain UART (the S1 on a Jetson's pins) has no modem lines
            log.debug("rplidar: no DTR line on this port")

    def start_motor(self) -> None:
        self._set_dtr(False)  # A1/A2 adapters: DTR low enables the motor
        if self.info is not None and self.info.name in ("A2", "A3"):
            self.port.write(request(CMD_SET_MOTOR_PWM, struct.pack("<H", self.motor_pwm)))

    def stop_motor(self) -> None:
        if self.info is not None and self.info.name in ("A2", "A3"):
            self.port.write(request(CMD_SET_MOTOR_PWM, struct.pack("<H", 0)))
        self._set_dtr(True)

    # ---------------------------------------------------------------- scanning

    def start(self) -> DeviceInfo:
        """Stop whatever runs, identify, check health (reset once on error), scan."""
        self.stop()
        info = self.get_info()
        status, code = self.get_health()
        if status == "error":
            log.warning("rplidar: health error code 0x%04x: resetting", code)
            self.reset()
            status, code = self.get_health()
            if status == "error":
                raise RplidarError(f"health error code 0x{code:04x} after a reset")
        elif status == "warning":
            log.warning("rplidar: health warning code 0x%04x", code)
        log.info("rplidar %s firmware %s hardware %d serial %s: health %s", info.name,
                 info.firmware, info.hardware, info.serial_number, status)
        self.start_motor()
        self.port.write(request(CMD_SCAN))
        length, mode, data_type = parse_descriptor(self._read_exact(DESCRIPTOR_LEN))
        if (length, mode, data_type) != (SAMPLE_LEN, 1, TYPE_SCAN):
            raise RplidarError(f"scan: answer length {length} mode {mode} "
                               f"type 0x{data_type:02x}, expected 5 / 1 / 0x81")
        self.parser = ScanParser()
        return info

    def read_turns(self, max_bytes: int = 4096) -> list[list[tuple[float, float]]]:
        """Whatever whole turns the bytes read now complete (may be none)."""
        data = self.port.read(max_bytes)
        return self.parser.feed(data) if data else []

    def close(self) -> None:
        try:
            self.stop()
            self.stop_motor()
        except Exception:  # the port may be gone already; closing must not raise
            log.debug("rplidar: stop on close failed", exc_info=True)
        finally:
            self.port.close()


class ReconnectingRplidar:
    """A device path that is (re)opened with backoff; yields turns while it can.

    A port that vanishes (USB unplugged), errors or goes silent for ``silence_s`` is
    closed and opened again, waiting 0.5, 1, 2 ... up to 5 s between attempts.
    """

    def __init__(self, path: str, baud: int, *, silence_s: float = 2.0,
                 opener: Callable[[str, int], Port] = open_serial,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.path, self.baud = path, baud
        self.silence_s = silence_s
        self.opener = opener
        self.clock = clock
        self.driver: RplidarDriver | None = None
        self.info: DeviceInfo | None = None
        self.opened = 0
        self._backoff_s = 0.0
        self._next_try = 0.0
        self._last_data = 0.0
        self.last_error = ""
        self._resyncs = 0
        self._samples = 0

    def _fail(self, why: str) -> None:
        self.last_error = why
        if self.driver is not None:  # keep the counts of the connection that ends
            self._resyncs += self.driver.parser.resyncs
            self._samples += self.driver.parser.samples
        log.warning("rplidar %s: %s; reopening in %.1f s", self.path, why,
                    max(self._backoff_s, 0.5))
        if self.driver is not None:
            self.driver.close()
            self.driver = None
        self._backoff_s = min(max(self._backoff_s * 2, 0.5), 5.0)
        self._next_try = self.clock() + self._backoff_s

    def poll(self) -> list[list[tuple[float, float]]]:
        """One step: open if due, read, return completed turns (never raises)."""
        now = self.clock()
        if self.driver is None:
            if now < self._next_try:
                time.sleep(min(0.1, self._next_try - now))
                return []
            try:
                self.driver = RplidarDriver(self.opener(self.path, self.baud), clock=self.clock)
                self.info = self.driver.start()
            except (RplidarError, OSError) as e:
                self._fail(str(e))
                return []
            except Exception as e:  # pyserial's SerialException is an OSError subclass
                self._fail(f"{type(e).__name__}: {e}")
                return []
            self.opened += 1
            self._backoff_s = 0.0
            self._last_data = self.clock()
        try:
            turns = self.driver.read_turns()
        except Exception as e:  # a vanished port raises from read
            self._fail(f"read failed: {type(e).__name__}: {e}")
            return []
        now = self.clock()
        if turns:
            self._last_data = now
        elif now - self._last_data > self.silence_s:
            self._fail(f"no whole turn for {self.silence_s:.1f} s")
            return []
        return turns

    @property
    def counters(self) -> dict[str, Any]:
        p = self.driver.parser if self.driver else ScanParser()
        return {"opened": self.opened, "resync_bytes": self._resyncs + p.resyncs,
                "samples": self._samples + p.samples, "last_error": self.last_error}

    def close(self) -> None:
        if self.driver is not None:
            self.driver.close()
            self.driver = None

