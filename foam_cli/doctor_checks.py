"""What ``foam doctor`` concludes from what it measured: pure functions, numbers in, checks out.

Each :class:`Check` is ok / warn / FAIL with what was measured and, when it is not ok, the
one thing to do. The thresholds come from the services' own limits (the planner's
watchdogs, the bridge's rates) and from what docs/deploy.md asks of the autopilot, so a
check fails exactly where the flight would.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

OK, WARN, FAIL = "ok", "warn", "FAIL"


@dataclass(frozen=True)
class Check:
    group: str  # bus | autopilot | lidar | camera | clocks
    name: str
    status: str  # ok | warn | FAIL
    measured: str
    advice: str = ""

    def line(self) -> str:
        out = f"{self.status:<5} {self.group:<10} {self.name:<16} {self.measured}"
        if self.advice and self.status != OK:
            out += "\n" + textwrap.fill(self.advice, 100, initial_indent=" " * 34 + "-> ",
                                        subsequent_indent=" " * 37)
        return out

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def graded(value: float, ok_at: float, warn_at: float) -> str:
    """ok when ``value >= ok_at``, warn down to ``warn_at``, FAIL below (higher is better)."""
    return OK if value >= ok_at else WARN if value >= warn_at else FAIL


def rate_check(group: str, name: str, hz: float, expected_hz: float, stale_s: float,
               advice: str) -> Check:
    """A stream's rate: ok from 80 % of the configured rate; a FAIL below two messages per
    watchdog period (the consumer would call it stale between two)."""
    status = graded(hz, 0.8 * expected_hz, 2.0 / stale_s)
    return Check(group, name, status, f"{hz:.1f} Hz (configured {expected_hz:g} Hz)", advice)


# ---------------------------------------------------------------- the autopilot

MULTIROTOR_TYPES = {2: "quadrotor", 4: "helicopter", 13: "hexarotor", 14: "octorotor",
                    15: "tricopter", 29: "dodecarotor"}
PX4_LOSS_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Manual", 3: "Return",
                    4: "Land", 5: "Hold", 6: "Terminate", 7: "Disarm"}
ARDUPILOT_BAUD = {1: 1200, 2: 2400, 4: 4800, 9: 9600, 19: 19200, 38: 38400, 57: 57600,
                  111: 111100, 115: 115200, 230: 230400, 256: 256000, 460: 460800,
                  500: 500000, 921: 921600, 1500: 1500000, 2000: 2000000}
PX4_HEIGHT_REF = {0: "barometer", 1: "GNSS", 2: "range sensor", 3: "vision"}
ARDUPILOT_POSZ = {0: "none", 1: "barometer", 2: "range finder", 3: "GPS", 4: "beacon",
                  6: "external nav"}
# what bring-up reads; a name absent from the autopilot's answers is a FAIL of its own
PARAMS = {"px4": ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MAV_1_CONFIG", "SER_TEL2_BAUD",
                  "EKF2_HGT_REF"),
          "ardupilot": ("GUID_TIMEOUT", "SERIAL2_PROTOCOL", "SERIAL2_BAUD", "EK3_SRC1_POSZ")}


def firmware_version(flight_sw_version: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type."""
    v = flight_sw_version
    return f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"


def heartbeat_check(kind: str | None, mav_type: int, mode: str, armed: bool, system: int,
                    seconds: float, bad_bytes: int, connection: str, baud: int) -> Check:
    if kind is None:
        if bad_bytes:
            why = (f"{bad_bytes} bytes arrived but none parsed as MAVLink: the baud is wrong "
                   f"(bridge.baud = {baud}; PX4 SER_TEL2_BAUD, ArduPilot SERIAL2_BAUD) or the "
                   f"port speaks another protocol (ArduPilot SERIAL2_PROTOCOL = 2)")
        else:
            why = ("nothing arrived: check the wiring (TX to RX, RX to TX, GND), that the "
                   "autopilot streams on that port (PX4 MAV_1_CONFIG = TELEM 2, ArduPilot "
                   "SERIAL2_PROTOCOL = 2) and the address (bridge.connection)")
        return Check("autopilot", "heartbeat", FAIL,
                     f"no autopilot heartbeat in {seconds:.0f} s on {connection}", why)
    name = MULTIROTOR_TYPES.get(mav_type)
    measured = (f"{kind} (system {system}), {name or f'MAV_TYPE {mav_type}'}, mode {mode}, "
                f"{'armed' if armed else 'disarmed'}")
    if name is None:
        return Check("autopilot", "heartbeat", WARN, measured,
                     "not a multirotor: FOAM's planner assumes a vehicle that can hover and "
                     "turn on the spot")
    return Check("autopilot", "heartbeat", OK, measured)


def param_checks(kind: str, params: Mapping[str, float | None], *, serial: bool, baud: int,
                 speed_m_s: float) -> list[Check]:
    """The parameters that decide whether offboard/GUIDED works and what a lost companion
    does, against what docs/deploy.md asks for."""
    out: list[Check] = []

    def add(name: str, status: str, measured: str, advice: str = "") -> None:
        out.append(Check("autopilot", name, status, measured, advice))

    for name in PARAMS[kind]:
        if params.get(name) is None:
            add(name, FAIL, "no answer to PARAM_REQUEST_READ",
                "the autopilot did not answer for this parameter: is the firmware older than "
                "PX4 v1.14 / ArduCopter 4.3, or the link dropping messages?")
    get = {k: v for k, v in params.items() if v is not None}
    if kind == "px4":
        if "COM_OF_LOSS_T" in get:
            t = get["COM_OF_LOSS_T"]
            add("COM_OF_LOSS_T", OK if t <= 1.0 else WARN if t <= 3.0 else FAIL, f"{t:g} s",
                f"set COM_OF_LOSS_T = 1: after losing the companion PX4 keeps flying the last "
                f"velocity setpoint this long ({t * speed_m_s:.0f} m at {speed_m_s:g} m/s)")
        if "COM_OBL_RC_ACT" in get:
            a = int(get["COM_OBL_RC_ACT"])
            what = PX4_LOSS_ACTIONS.get(a, f"value {a}")
            add("COM_OBL_RC_ACT", OK if a in (0, 4, 5) else WARN if a == 3 else FAIL,
                f"{a} ({what}) on offboard loss",
                "set COM_OBL_RC_ACT = 0 (Position) or 5 (Hold): the vehicle must stop where "
                "it is; Return climbs and flies back through the clutter, Altitude and Manual "
                "drift, Terminate and Disarm drop it")
        if "MAV_1_CONFIG" in get and "SER_TEL2_BAUD" in get:
            cfg, tel_baud = int(get["MAV_1_CONFIG"]), int(get["SER_TEL2_BAUD"])
            if not serial:
                add("MAV_1_CONFIG", OK, f"{cfg} (not a serial link: not compared)")
            elif cfg != 102:
                add("MAV_1_CONFIG", WARN, f"{cfg}, the companion is not on TELEM 2",
                    "docs/deploy.md wires the companion to TELEM 2: MAV_1_CONFIG = 102 "
                    "(this link works, so it is on another port: note which)")
            else:
                add("SER_TEL2_BAUD", OK if tel_baud == baud else FAIL,
                    f"{tel_baud} (bridge.baud {baud})",
                    f"set SER_TEL2_BAUD = {baud} or bridge.baud = {tel_baud}: both ends of the "
                    f"UART must agree")
        if "EKF2_HGT_REF" in get:
            h = int(get["EKF2_HGT_REF"])
            add("EKF2_HGT_REF", WARN if h == 1 else OK, PX4_HEIGHT_REF.get(h, f"value {h}"),
                "GNSS height wanders by metres; at FOAM's constant 2 m a downward range "
                "sensor (EKF2_HGT_REF = 2) or the barometer (0) holds the height steadier")
    else:
        if "GUID_TIMEOUT" in get:
            t = get["GUID_TIMEOUT"]
            # the default 3 s is a warning: with a killed bridge the sim's ArduCopter flew
            # on for 3 s and met a tree (docs/reliability.md); PX4's default is 1 s
            add("GUID_TIMEOUT", OK if t <= 1.0 else WARN if t <= 3.0 else FAIL, f"{t:g} s",
                f"set GUID_TIMEOUT = 1: after losing the companion ArduCopter keeps the last "
                f"velocity this long ({t * speed_m_s:.0f} m at {speed_m_s:g} m/s)")
        if "SERIAL2_PROTOCOL" in get and "SERIAL2_BAUD" in get:
            proto, code = int(get["SERIAL2_PROTOCOL"]), int(get["SERIAL2_BAUD"])
            port_baud = ARDUPILOT_BAUD.get(code, code * 1000)
            if not serial:
                add("SERIAL2_PROTOCOL", OK, f"{proto} (not a serial link: not compared)")
            else:
                add("SERIAL2_PROTOCOL", OK if proto == 2 else FAIL,
                    f"{proto} ({'MAVLink 2' if proto == 2 else 'not MAVLink 2'})",
                    "set SERIAL2_PROTOCOL = 2: OBSTACLE_DISTANCE and signing exist only in "
                    "MAVLink 2")
                want = next((k for k, v in ARDUPILOT_BAUD.items() if v == baud), baud // 1000)
                add("SERIAL2_BAUD", OK if port_baud == baud else FAIL,
                    f"{code} = {port_baud} baud (bridge.baud {baud})",
                    f"set SERIAL2_BAUD = {want} or bridge.baud = {port_baud}: both ends of the "
                    f"UART must agree")
        if "EK3_SRC1_POSZ" in get:
            z = int(get["EK3_SRC1_POSZ"])
            add("EK3_SRC1_POSZ", WARN if z in (0, 3) else OK, ARDUPILOT_POSZ.get(z, f"value {z}"),
                "GPS height wanders by metres; at FOAM's constant 2 m the barometer "
                "(EK3_SRC1_POSZ = 1) or a range finder (2) holds the height steadier")
    return out


def telemetry_checks(attitude_hz: float, position_hz: float, telemetry_hz: float,
                     state_timeout_s: float, kind: str) -> list[Check]:
    advice = (f"the bridge asks for {telemetry_hz:g} Hz with SET_MESSAGE_INTERVAL; a slower "
              f"stream means a busy or slow link (raise the baud) or a stream limit "
              f"({'MAV_1_RATE' if kind == 'px4' else 'SR2_* parameters'})")
    att = rate_check("autopilot", "ATTITUDE", attitude_hz, telemetry_hz, state_timeout_s, advice)
    if position_hz == 0.0:
        pos = Check("autopilot", "position", FAIL, "no LOCAL_POSITION_NED: no position estimate",
                    "the EKF has no position: offboard/GUIDED velocity control needs one (GPS "
                    "with a fix, optical flow, or motion capture); "
                    + ("ArduPilot also needs an EKF origin" if kind == "ardupilot" else
                       "PX4 streams it only with a valid xy estimate"))
    else:
        pos = rate_check("autopilot", "LOCAL_POSITION", position_hz, telemetry_hz,
                         state_timeout_s, advice)
    return [att, pos]


def origin_check(origin: tuple[float, float, float] | None) -> Check:
    if origin is None:
        return Check("autopilot", "EKF origin", FAIL, "no GPS_GLOBAL_ORIGIN",
                     "ArduCopter refuses GUIDED velocity without an EKF origin: wait for a GPS "
                     "fix, or set one from the ground station (Mission Planner: Set EKF Origin "
                     "Here; MAVProxy: module load ekf; ekf origin)")
    lat, lon, alt = origin
    return Check("autopilot", "EKF origin", OK, f"{lat:.6f}, {lon:.6f}, {alt:.0f} m AMSL")


# ---------------------------------------------------------------- the lidar


NO_RETURN_ADVICE = ("most samples return nothing: the window is covered or dirty, the laser is "
                    "off, or everything is beyond range (open sky: test indoors)")


def lidar_scan_checks(turn_hz: float, points_per_turn: float, no_return_share: float,
                      lidar_timeout_s: float) -> list[Check]:
    return [
        Check("lidar", "scan rate", graded(turn_hz, 5.0, 2.0 / lidar_timeout_s),
              f"{turn_hz:.1f} turns/s",
              "the S1 and A3 turn at about 10 Hz, A1/A2 at 5.5: a slower turn is a motor "
              "fault (A1/A2: DTR, A2/A3: the PWM command) or a saturated serial line"),
        Check("lidar", "points per turn", graded(points_per_turn, 360, 100),
              f"{points_per_turn:.0f}",
              "too few samples a turn: the line drops bytes (a USB hub, a long cable) or the "
              "device is in a slow mode"),
        Check("lidar", "no returns", OK if no_return_share <= 0.3 else
              WARN if no_return_share <= 0.9 else FAIL, f"{100 * no_return_share:.0f} % of samples",
              NO_RETURN_ADVICE),
    ]


HOLD_BEARING_DEG = {"nose": 0.0, "left": 90.0}
HOLD_TOLERANCE_DEG = {"nose": 10.0, "left": 15.0}
HOLD_RANGE_M = 2.5  # the object held "at about 1 m" must be the nearest thing within this


def wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def orientation_check(hold: str, bearing_deg: float, range_m: float, mount_yaw_deg: float,
                      upside_down: bool) -> Check:
    """The nearest return while an object is held at the nose (or the left): it must come
    from that bearing. Mirrored (left seen right) and turned mounts get their setting."""
    want = HOLD_BEARING_DEG[hold]
    measured = f"nearest return {range_m:.2f} m at bearing {bearing_deg:+.0f} deg " \
               f"(object held at the {hold}: {want:+.0f} deg)"
    if not math.isfinite(range_m) or range_m > HOLD_RANGE_M:
        return Check("lidar", f"orientation {hold}", FAIL, measured,
                     f"nothing within {HOLD_RANGE_M} m: hold a board about 1 m from the "
                     f"{hold} at the lidar's height and run again")
    off = wrap_deg(bearing_deg - want)
    if abs(off) <= HOLD_TOLERANCE_DEG[hold]:
        return Check("lidar", f"orientation {hold}", OK, measured)
    if hold == "left" and abs(wrap_deg(bearing_deg + want)) <= HOLD_TOLERANCE_DEG[hold]:
        return Check("lidar", f"orientation {hold}", FAIL, measured + ": mirrored",
                     f"left is seen on the right: the scan is mirrored (the device upside "
                     f"down): set lidar.upside_down = {str(not upside_down).lower()}")
    return Check("lidar", f"orientation {hold}", FAIL, measured,
                 f"set lidar.mount_yaw_deg = {wrap_deg(mount_yaw_deg - off):.0f} "
                 f"(now {mount_yaw_deg:g}), then check --hold left for a mirrored mount")


# ---------------------------------------------------------------- the camera


def hfov_from_target(width_m: float, distance_m: float, left_px: float, right_px: float,
                     image_width_px: int) -> float:
    """The horizontal field of view [deg] of a pinhole camera that sees a target of known
    width, square to the optical axis at a known distance, between two image columns."""
    if not (width_m > 0 and distance_m > 0 and right_px > left_px and image_width_px > 0):
        raise ValueError("--fov-target W,D,LEFT,RIGHT: width and distance > 0 and the right "
                         "edge's column right of the left's")
    cx = image_width_px / 2.0
    # the target spans [x0, x0 + W] at depth D, unknown x0 and focal length f: columns
    # u = cx + f * x / D; two columns, two unknowns
    f = (right_px - left_px) * distance_m / width_m
    return math.degrees(2.0 * math.atan(cx / f))


def camera_checks(frames: int, width: int, height: int, want_wh: tuple[int, int] | None,
                  fps: float, want_fps: float, camera_timeout_s: float, mean_grey: float,
                  saturated_share: float, dark_share: float, corners_median: float,
                  min_corners_ok: int, exposure: str) -> list[Check]:
    out = []
    if frames == 0:
        return [Check("camera", "frames", FAIL, "no frame read",
                      "the source opened but gave no frame: another process holds the device "
                      "(systemctl stop foam@camera), or the file is empty")]
    res = f"{width}x{height}"
    if want_wh is not None and (width, height) != want_wh:
        out.append(Check("camera", "resolution", WARN,
                         f"{res}, configured {want_wh[0]}x{want_wh[1]}",
                         "the device chose another mode: a cropped mode narrows the field of "
                         "view; set camera.resolution to one the device lists "
                         "(v4l2-ctl --list-formats-ext)"))
    else:
        out.append(Check("camera", "resolution", OK, res))
    out.append(rate_check("camera", "frame rate", fps, want_fps, camera_timeout_s,
                          "the device delivers fewer frames than asked: low light lengthens "
                          "the exposure (set camera.exposure), or USB bandwidth is short "
                          "(use MJPG, another port)"))
    if mean_grey < 10 or mean_grey > 245:
        status = FAIL
    elif mean_grey < 40 or mean_grey > 215 or saturated_share > 0.05 or dark_share > 0.3:
        status = WARN
    else:
        status = OK
    out.append(Check("camera", "exposure", status,
                     f"mean grey {mean_grey:.0f}, {100 * saturated_share:.1f} % saturated, "
                     f"{100 * dark_share:.0f} % black ({exposure})",
                     "the image is too dark or too bright for corners: lens cap? Set a fixed "
                     "camera.exposure for the light (auto exposure also pumps the flow)"))
    out.append(Check("camera", "corners", graded(corners_median, 100, min_corners_ok),
                     f"{corners_median:.0f} Shi-Tomasi corners per frame (median)",
                     "few corners on this view: a textureless scene, a defocused lens or a "
                     "dirty one; eq. 1 needs camera.min_features_per_sector in every sector"))
    return out


def fov_check(measured_deg: float, configured_deg: float) -> Check:
    err = abs(measured_deg - configured_deg) / configured_deg
    return Check("camera", "field of view", OK if err <= 0.05 else WARN if err <= 0.10 else FAIL,
                 f"{measured_deg:.1f} deg measured, sectors.hfov_deg = {configured_deg:g}",
                 f"set sectors.hfov_deg = {measured_deg:.0f}: a sector must cover the same "
                 f"bearings in the image and in the scan")


# ---------------------------------------------------------------- clocks

SIM_TIME_NS = 86_400 * 10**9  # stamps a day or more behind the wall clock are sim time


def clock_check(source: str, offset_ms: float) -> Check:
    """``offset_ms``: the smallest (arrival - stamp) over a stream, which is the clock
    offset plus the quickest hop (about a millisecond on one machine or a good link)."""
    if offset_ms * 1e6 > SIM_TIME_NS:
        return Check("clocks", source, OK, "stamped with sim time (lockstep): not compared")
    return Check("clocks", source, OK if abs(offset_ms) <= 10 else WARN if abs(offset_ms) <= 50
                 else FAIL, f"offset {offset_ms:+.1f} ms (arrival minus stamp, the fastest of the "
                 f"stream)",
                 "the vehicle's and this machine's clocks disagree: the planner judges a "
                 "message's age by its stamp; run chrony (or NTP) on both against the same "
                 "server, or the vehicle as the ground station's server")


def summary(checks: list[Check]) -> dict[str, int]:
    return {s: sum(c.status == s for c in checks) for s in (OK, WARN, FAIL)}
