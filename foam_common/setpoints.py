"""From a planner's command to what an autopilot's velocity controller tracks.

One function for the two places that turn a command into one: the bridge (before it
converts to NED and applies the envelope) and the in-process sim's ideal autopilot. The
sim's MAVLink autopilot tracks the same :class:`VelocityTargetEnu`, decoded from the wire.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from foam_common.messages import VelocityCommand

# PX4's COM_OF_LOSS_T: a setpoint this old is dropped and the vehicle holds (both of the
# sim's autopilots apply it; ArduPilot's GUID_TIMEOUT is the MAVLink autopilot's own)
SETPOINT_LOSS_S = 1.0


@dataclass(frozen=True)
class VelocityTargetEnu:
    """ENU velocity and yaw; the altitude held, or a climb rate when ``vz_enu_m_s`` is
    given."""

    vx_enu_m_s: float = 0.0
    vy_enu_m_s: float = 0.0
    yaw_enu_rad: float = 0.0
    altitude_m: float = 2.0
    vz_enu_m_s: float | None = None


def target_of_command(command: VelocityCommand, yaw_now_enu_rad: float,
                      speed_m_s: float | None = None) -> VelocityTargetEnu:
    """The command as a velocity target: speed along the course with the commanded yaw,
    or (``hold``) zero velocity with the yaw kept. ``speed_m_s`` replaces the commanded
    speed (the bridge's envelope clamps it)."""
    if command.hold:
        return VelocityTargetEnu(0.0, 0.0, yaw_now_enu_rad, command.altitude_m)
    v = command.speed_m_s if speed_m_s is None else speed_m_s
    return VelocityTargetEnu(v * math.cos(command.course_rad), v * math.sin(command.course_rad),
                             command.yaw_rad, command.altitude_m)
