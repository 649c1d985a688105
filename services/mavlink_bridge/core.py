"""The bridge's mapping, pure: frames, type masks, modes, the safety envelope.

Everything here is numbers in, numbers out (no pymavlink: the shell encodes). The
rest of the system is ENU; NED and the autopilots' conventions live only here.

Firmware quirks, hidden here so nobody else meets them:

- Frames. We always send MAV_FRAME_LOCAL_NED (1) with world-frame velocities. PX4 also
  accepts BODY_NED (8) but rotates by the *full* attitude and reads yaw as absolute;
  ArduPilot rotates body velocities by yaw only and reads yaw as *relative* in body
  frames. LOCAL_NED means the same on both, so we use nothing else.
- Yaw. NED yaw is clockwise from north; ENU yaw counter-clockwise from east:
  ``yaw_ned = pi/2 - yaw_enu`` (``foam_common.frames`` holds every conversion).
- Altitude. We send velocity + yaw (type mask 2503): PX4 and ArduPilot both take it, and
  ArduPilot refuses a mix of position and velocity fields. Altitude is held by a climb
  rate from the altitude error, computed here.
- Modes. PX4: OFFBOARD (custom main mode 6), entered only after setpoints have streamed
  for more than a second, and kept by streaming (COM_OF_LOSS_T, 1 s by default). Hold =
  AUTO.LOITER. ArduPilot: GUIDED (4), whose velocity commands time out after 3 s
  (GUID_TIMEOUT); hold = BRAKE (17) or LOITER (5).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntFlag

from foam_common.config import BridgeConfig
from foam_common.frames import (
    attitude_ned_to_enu,
    enu_to_ned,
    ned_to_enu,
    yaw_enu_to_ned,
    yaw_rate_ned_to_enu,
)
from foam_common.messages import LidarScan, VehicleState, VelocityCommand
from foam_common.setpoints import target_of_command

# ---------------------------------------------------------------- the type mask


class TypeMask(IntFlag):
    """POSITION_TARGET_TYPEMASK bits: a set bit means *ignore* that field."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048


def type_mask(*, velocity: bool = True, yaw: bool = False, yaw_rate: bool = False) -> int:
    """The mask that uses exactly the given fields (never position, accel or force)."""
    m = TypeMask.X_IGNORE | TypeMask.Y_IGNORE | TypeMask.Z_IGNORE | TypeMask.AX_IGNORE | \
        TypeMask.AY_IGNORE | TypeMask.AZ_IGNORE
    if not velocity:
        m |= TypeMask.VX_IGNORE | TypeMask.VY_IGNORE | TypeMask.VZ_IGNORE
    if not yaw:
        m |= TypeMask.YAW_IGNORE
    if not yaw_rate:
        m |= TypeMask.YAW_RATE_IGNORE
    return int(m)


MASK_VELOCITY_YAW = type_mask(yaw=True)  # 2503
MASK_VELOCITY_YAW_RATE = type_mask(yaw_rate=True)  # 1479
MASK_VELOCITY = type_mask()  # 3527

# ---------------------------------------------------------------- modes

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
            "STABILIZED": 7}
PX4_AUTO_SUB = {"TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
ARDUCOPTER = {"STABILIZE": 0, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
              "LAND": 9, "POSHOLD": 16, "BRAKE": 17}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = next((k for k, v in PX4_MAIN.items() if v == main), f"MAIN{main}")
    if name == "AUTO":
        return "AUTO." + next((k for k, v in PX4_AUTO_SUB.items() if v == sub), f"SUB{sub}")
    return name


def mode_name(autopilot: str, custom_mode: int) -> str:
    if autopilot == "px4":
        return px4_mode_name(custom_mode)
    return next((k for k, v in ARDUCOPTER.items() if v == custom_mode), f"MODE{custom_mode}")


def set_mode_params(autopilot: str, mode: str) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for a named mode."""
    if autopilot == "px4":
        main, _, sub = mode.partition(".")
        if main not in PX4_MAIN:
            raise ValueError(f"PX4 mode {mode!r}: not one of {', '.join(PX4_MAIN)}")
        return (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN[main],
                PX4_AUTO_SUB.get(sub, 0) if sub else 0)
    if mode not in ARDUCOPTER:
        raise ValueError(f"ArduCopter mode {mode!r}: not one of {', '.join(ARDUCOPTER)}")
    return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER[mode], 0


MAV_PARAM_TYPE_REAL32 = 9


def encode_param(kind: str, value: float, param_type: int) -> float:
    """PARAM_VALUE's float field: PX4 sends an integer's bytes (PARAM_ENCODE_BYTEWISE),
    ArduPilot the integer cast to a float (PARAM_ENCODE_C_CAST)."""
    if kind == "px4" and param_type != MAV_PARAM_TYPE_REAL32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(kind: str, value: float, param_type: int) -> float:
    """The inverse of :func:`encode_param`, for the companion's side."""
    if kind == "px4" and param_type != MAV_PARAM_TYPE_REAL32:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


def autopilot_kind(heartbeat_autopilot: int) -> str | None:
    return {MAV_AUTOPILOT_PX4: "px4", MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}.get(
        heartbeat_autopilot)


def flight_mode(autopilot: str) -> str:
    return "OFFBOARD" if autopilot == "px4" else "GUIDED"


def hold_mode(autopilot: str) -> str:
    return "AUTO.LOITER" if autopilot == "px4" else "BRAKE"


# ---------------------------------------------------------------- state


def vehicle_state(stamp_ns: int, seq: int, pos_ned: tuple[float, float, float],
                  vel_ned: tuple[float, float, float], roll: float, pitch: float,
                  yaw_ned: float, yaw_rate_ned: float, armed: bool, mode: str) -> VehicleState:
    """LOCAL_POSITION_NED + ATTITUDE as a VehicleState in ENU."""
    r, p, y = attitude_ned_to_enu(roll, pitch, yaw_ned)
    return VehicleState(stamp_ns=stamp_ns, seq=seq, position_enu_m=ned_to_enu(*pos_ned),
                        velocity_enu_m_s=ned_to_enu(*vel_ned), roll_rad=r, pitch_rad=p,
                        yaw_rad=y, yaw_rate_rad_s=yaw_rate_ned_to_enu(yaw_rate_ned),
                        armed=armed, mode=mode)


# ---------------------------------------------------------------- the envelope


@dataclass(frozen=True)
class LocalNedSetpoint:
    """What goes on the wire (SET_POSITION_TARGET_LOCAL_NED): velocity and yaw."""

    vx_ned: float
    vy_ned: float
    vz_ned: float
    yaw_ned: float
    type_mask: int = MASK_VELOCITY_YAW


@dataclass(frozen=True)
class Decision:
    """Per setpoint tick: what to send, and which state the link is in."""

    setpoint: LocalNedSetpoint | None  # None: send nothing (the autopilot's failsafe governs)
    link: str  # streaming | hold (stale command: zero velocity) | lost | waiting
    reason: str
    clamped: bool = False
    rejected: bool = False


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def latency_speed_cap(cfg: BridgeConfig, round_trip_s: float | None) -> float:
    """The speed at which one round trip of the link covers ``latency_budget_m``: a
    command acts that much later and a state is that much older than the planner assumes
    (a radio link's delay, a congested serial port)."""
    if cfg.latency_budget_m <= 0 or not round_trip_s or round_trip_s <= 0:
        return cfg.max_speed_m_s
    return min(cfg.max_speed_m_s, cfg.latency_budget_m / round_trip_s)


WIRE_AGE_BUCKETS_MS = (50, 100, 300)


def wire_age_bucket(age_ns: int) -> str:
    """The counter a streamed setpoint's command age falls in: the age on the wire
    (setpoint sent − the command's stamp) as a histogram in the bridge's status."""
    age_ms = age_ns / 1e6
    for edge in WIRE_AGE_BUCKETS_MS:
        if age_ms <= edge:
            return f"wire_age_le_{edge}ms"
    return f"wire_age_over_{WIRE_AGE_BUCKETS_MS[-1]}ms"


def decide(cfg: BridgeConfig, command: VelocityCommand | None, command_age_s: float,
           state: VehicleState | None, home_enu: tuple[float, float] | None,
           round_trip_s: float | None = None) -> Decision:
    """The setpoint for this tick, whatever the planner sent.

    A command that is stale, not finite or outside the envelope never reaches the wire:
    stale (> command_stale_s) -> zero velocity; lost (> command_lost_s) or no command ->
    nothing (the shell asks the autopilot to hold); speed clamped (to ``max_speed_m_s``, and
    lower when the link's ``round_trip_s`` is long); altitude target clamped into the band;
    outward motion at the geofence zeroed.
    """
    if state is None:
        return Decision(None, "waiting", "no vehicle state yet")
    hold = LocalNedSetpoint(0.0, 0.0, _climb(cfg, state, state.position_enu_m[2]),
                    yaw_enu_to_ned(state.yaw_rad))
    if command is None:
        return Decision(None, "waiting", "no command yet")
    if command_age_s > cfg.command_lost_s:
        return Decision(None, "lost", f"command {command_age_s:.2f} s old")
    if not _finite(command.speed_m_s, command.course_rad, command.yaw_rad, command.altitude_m):
        return Decision(hold, "hold", "non-finite command rejected", rejected=True)
    if command_age_s > cfg.command_stale_s:
        return Decision(hold, "hold", f"command {command_age_s:.2f} s old: holding")
    alt = min(max(command.altitude_m, cfg.altitude_min_m), cfg.altitude_max_m)
    clamped = alt != command.altitude_m
    if command.hold:
        hold = LocalNedSetpoint(0.0, 0.0, _climb(cfg, state, alt), yaw_enu_to_ned(state.yaw_rad))
        return Decision(hold, "streaming", "hold requested", clamped)
    speed = min(max(command.speed_m_s, 0.0), latency_speed_cap(cfg, round_trip_s))
    clamped |= speed != command.speed_m_s
    target = target_of_command(command, state.yaw_rad, speed)
    ve, vn = target.vx_enu_m_s, target.vy_enu_m_s
    if cfg.geofence_radius_m > 0 and home_enu is not None:
        dx = state.position_enu_m[0] - home_enu[0]
        dy = state.position_enu_m[1] - home_enu[1]
        r = math.hypot(dx, dy)
        if r >= cfg.geofence_radius_m - 1.0:  # at the fence: no motion outwards
            out = (ve * dx + vn * dy) / max(r, 1e-9)
            if out > 0:
                ve -= out * dx / r
                vn -= out * dy / r
                clamped = True
    vx, vy, _ = enu_to_ned(ve, vn, 0.0)
    sp = LocalNedSetpoint(vx, vy, _climb(cfg, state, alt), yaw_enu_to_ned(target.yaw_enu_rad))
    return Decision(sp, "streaming", "clamped" if clamped else "ok", clamped)


def _climb(cfg: BridgeConfig, state: VehicleState, altitude_m: float) -> float:
    """NED vz (down positive) towards ``altitude_m``."""
    up = cfg.z_gain * (altitude_m - state.position_enu_m[2])
    return -min(max(up, -cfg.vz_max_m_s), cfg.vz_max_m_s)


# ---------------------------------------------------------------- OBSTACLE_DISTANCE

OBSTACLE_BINS = 72
OBSTACLE_INCREMENT_DEG = 5
UINT16_MAX = 65535


def obstacle_distances(scan: LidarScan, min_cm: int = 10) -> tuple[list[int], int, int]:
    """The scan as 72 bins of 5 deg, clockwise from the nose (MAV_FRAME_BODY_FRD).

    Per bin: the nearest return in cm; ``max + 1`` where beams saw nothing (free);
    UINT16_MAX where no beam fell (unknown). Returns (distances, min_cm, max_cm).
    """
    max_cm = int(min(scan.range_max_m * 100, UINT16_MAX - 2))
    out = [UINT16_MAX] * OBSTACLE_BINS
    n = scan.ranges_m.size
    for k in range(n):
        ccw = scan.angle_min_rad + scan.angle_increment_rad * k
        cw_deg = math.degrees(-ccw) % 360.0  # FRD bearings grow clockwise
        b = int(cw_deg // OBSTACLE_INCREMENT_DEG) % OBSTACLE_BINS
        r = float(scan.ranges_m[k])
        if math.isfinite(r) and r * 100 >= min_cm and r <= scan.range_max_m:
            cm = int(r * 100)
            out[b] = cm if out[b] in (UINT16_MAX, max_cm + 1) else min(out[b], cm)
        elif out[b] == UINT16_MAX:
            out[b] = max_cm + 1
    return out, min_cm, max_cm
