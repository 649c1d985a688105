"""Frames, ENU <-> NED, and the vehicle's pose at a sensor's stamp.

The world is ENU, the body FLU (x forward, y left, z up), attitude as roll, pitch, yaw of
FLU in ENU with ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (pybullet's and the MAVLink bridge's
convention after its NED conversion): positive pitch puts the nose *down*. The camera
frame is OpenCV's: x right, y down, z along the optical axis (the nose).

MAVLink and both autopilots are NED (x north, y east, z down; body FRD, yaw clockwise
from north): the bridge and the sim's MAVLink autopilot convert with the functions
here, and nowhere else.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from foam_common.messages import VehicleState
from foam_common.sectors import wrap_angle

# the newest states a perception node holds: a third of a second at 30 Hz covers a lidar's
# turn and a frame delivered late
STATES_HELD = 10
EXTRAPOLATE_MAX_S = 0.1  # a pose is run ahead to a sensor's stamp at most this far
# roll/pitch rates are estimated from two states at least this far apart (the bridge can
# publish two within microseconds: a position and then an attitude update), and never
# taken above a multirotor's (~6 rad/s): a rate from 1 us drove a lidar's pitch past 90 deg
RATE_MIN_DT_S = 0.005
TILT_RATE_MAX_RAD_S = 6.0

# camera (x right, y down, z forward) -> body FLU: forward = z, left = -x, up = -y
FLU_FROM_CAMERA = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


# ---------------------------------------------------------------- ENU <-> NED


def ned_to_enu(x: float, y: float, z: float) -> tuple[float, float, float]:
    """A position or velocity from NED to ENU (the same map both ways)."""
    return y, x, -z


enu_to_ned = ned_to_enu  # swapping x/y and negating z is its own inverse


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    return wrap_angle(math.pi / 2 - yaw_ned_rad)


yaw_enu_to_ned = yaw_ned_to_enu  # pi/2 - yaw is its own inverse


def yaw_rate_ned_to_enu(yaw_rate_ned_rad_s: float) -> float:
    """Clockwise-positive (about down) to counter-clockwise-positive (about up)."""
    return -yaw_rate_ned_rad_s


yaw_rate_enu_to_ned = yaw_rate_ned_to_enu


def attitude_ned_to_enu(roll_frd_rad: float, pitch_frd_rad: float, yaw_ned_rad: float
                        ) -> tuple[float, float, float]:
    """Roll/pitch of FRD in NED to roll/pitch of FLU in ENU, and the yaw.

    FRD->FLU flips y and z: roll keeps its sign (right wing down is positive in both,
    about the forward axis); nose up is positive pitch in FRD, while in FLU a positive
    rotation about +y (left) is nose *down*, so pitch changes sign.
    """
    return roll_frd_rad, -pitch_frd_rad, yaw_ned_to_enu(yaw_ned_rad)


def attitude_enu_to_ned(roll_flu_rad: float, pitch_flu_rad: float, yaw_enu_rad: float
                        ) -> tuple[float, float, float]:
    """The inverse of :func:`attitude_ned_to_enu`."""
    return roll_flu_rad, -pitch_flu_rad, yaw_enu_to_ned(yaw_enu_rad)


# ---------------------------------------------------------------- rotations and poses


def enu_from_flu(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """The rotation taking body (FLU) vectors to the world (ENU)."""
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def quaternion_xyzw(roll_rad: float, pitch_rad: float, yaw_rad: float
                    ) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the same rotation as :func:`enu_from_flu` (ROS's and Foxglove's order)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


@dataclass(frozen=True)
class Pose:
    """Where the vehicle was at ``stamp_ns``: ENU position and FLU attitude."""

    stamp_ns: int
    position_enu_m: np.ndarray  # (3,)
    roll_rad: float
    pitch_rad: float
    yaw_rad: float

    def enu_from_flu(self) -> np.ndarray:
        return enu_from_flu(self.roll_rad, self.pitch_rad, self.yaw_rad)

    def ahead(self, forward_m: float) -> Pose:
        """The same attitude ``forward_m`` along the body's nose (a sensor mounted there)."""
        return dataclasses.replace(self, position_enu_m=self.position_enu_m +
                                   self.enu_from_flu()[:, 0] * forward_m)


def pose_at(states: Sequence[VehicleState], stamp_ns: int) -> Pose:
    """The pose at ``stamp_ns``, run ahead from the newest of ``states`` (oldest first).

    The newest state a driver holds is older than its frame or scan, and a multirotor
    pitches at 100+ deg/s when it accelerates: 3 deg of pitch error at 6 m puts a lidar's
    ground hit 0.3 m above the ground, an obstacle for the ground filter (phantom trunks
    at every hard start, seen in the sim), and a camera's depth from parallax needs the
    baseline between frames to a few centimetres. Position runs ahead with the velocity,
    yaw with the yaw rate, roll and pitch with their rate between the two newest states;
    never more than ``EXTRAPOLATE_MAX_S`` (a stale state is not run far ahead). A stamp
    older than the newest state (a frame delivered late) is interpolated between the
    states about it.
    """
    new = states[-1]
    if stamp_ns < new.stamp_ns and len(states) >= 2:
        p = poses_at(states, np.array([stamp_ns]))
        return Pose(stamp_ns, p.position_enu_m[0], float(p.roll_rad[0]),
                    float(p.pitch_rad[0]), float(p.yaw_rad[0]))
    ahead = min(max((stamp_ns - new.stamp_ns) / 1e9, 0.0), EXTRAPOLATE_MAX_S)
    pos = np.array(new.position_enu_m, np.float64) + \
        np.array(new.velocity_enu_m_s, np.float64) * ahead
    roll, pitch = new.roll_rad, new.pitch_rad
    rates = tilt_rates(states)
    if rates is not None:
        roll += rates[0] * ahead
        pitch += rates[1] * ahead
    return Pose(stamp_ns, pos, roll, pitch, new.yaw_rad + new.yaw_rate_rad_s * ahead)


def tilt_rates(states: Sequence[VehicleState]) -> tuple[float, float] | None:
    """(roll, pitch) rates between the two newest states, bounded; None with one."""
    if len(states) < 2:
        return None
    new, old = states[-1], states[-2]
    dt = (new.stamp_ns - old.stamp_ns) / 1e9
    if dt < RATE_MIN_DT_S:
        return None
    lim = TILT_RATE_MAX_RAD_S
    return (min(max((new.roll_rad - old.roll_rad) / dt, -lim), lim),
            min(max((new.pitch_rad - old.pitch_rad) / dt, -lim), lim))


@dataclass(frozen=True)
class Poses:
    """Poses at many instants (N,): ENU positions (N, 3) and FLU attitudes."""

    position_enu_m: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    yaw_rad: np.ndarray


def poses_at(states: Sequence[VehicleState], stamps_ns: np.ndarray) -> Poses:
    """The poses at ``stamps_ns``: between two of ``states`` (oldest first) interpolated
    linearly (yaw the short way round), after the newest run ahead as :func:`pose_at`
    does, before the oldest the oldest's."""
    t = np.asarray(stamps_ns, np.int64)
    st = np.array([s.stamp_ns for s in states], np.int64)
    pos = np.array([s.position_enu_m for s in states], np.float64)
    att = np.array([(s.roll_rad, s.pitch_rad, s.yaw_rad) for s in states], np.float64)
    att[:, 2] = np.unwrap(att[:, 2])
    i = np.clip(np.searchsorted(st, t, side="right") - 1, 0, len(st) - 1)
    j = np.minimum(i + 1, len(st) - 1)
    span = np.maximum(st[j] - st[i], 1)
    w = np.where(j > i, np.clip((t - st[i]) / span, 0.0, 1.0), 0.0)[:, None]
    p = pos[i] + (pos[j] - pos[i]) * w
    a = att[i] + (att[j] - att[i]) * w
    after = t > st[-1]
    if after.any():
        dt = np.minimum((t[after] - st[-1]) / 1e9, EXTRAPOLATE_MAX_S)[:, None]
        new = states[-1]
        p[after] = pos[-1] + np.array(new.velocity_enu_m_s) * dt
        tilt = tilt_rates(states) or (0.0, 0.0)
        a[after] = att[-1] + np.array([*tilt, new.yaw_rate_rad_s]) * dt
    return Poses(p, a[:, 0], a[:, 1], a[:, 2])


def motion_integral(states: Sequence[VehicleState], stamps_ns: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle's own motion at ``stamps_ns``, from the states' velocities and yaw rates
    integrated (trapezoids; run on at the end ones' past the ends): displacement (N, 3) and
    yaw turned (N,), both from the oldest state. Unlike the positions' differences, a
    step of the position estimate between two states (a GPS glitch) is no motion here."""
    st = np.array([s.stamp_ns for s in states], np.int64)
    v = np.array([s.velocity_enu_m_s for s in states], np.float64)
    w = np.array([s.yaw_rate_rad_s for s in states], np.float64)
    dt = np.diff(st) / 1e9
    disp = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt[:, None],
                                                       axis=0)])
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dt)])
    t = np.asarray(stamps_ns, np.int64)
    out_d = np.stack([np.interp(t, st, disp[:, k]) for k in range(3)], axis=1)
    out_y = np.interp(t, st, yaw)
    for edge, k in ((t > st[-1], -1), (t < st[0], 0)):
        if edge.any():
            ahead = ((t[edge] - st[k]) / 1e9)[:, None]
            out_d[edge] = disp[k] + v[k] * ahead
            out_y[edge] = yaw[k] + w[k] * ahead[:, 0]
    return out_d, out_y


# more between two states than their velocities explain is a step of the estimate, not a
# flight (a vehicle at 10 m/s braking at 7 m/s^2 strays 4 mm from it in 33 ms)
POSE_STEP_M = 0.25
POSE_STEP_WINDOW_S = 0.5  # states further apart than this are not compared


class StepFilter:
    """A position estimate less every step it took that no flight could (a GPS glitch
    moves the estimate a metre between two states): the part of a state's move beyond
    what its velocity explains, larger than ``POSE_STEP_M``, is taken out and counted, so
    what the filtered positions place stays where it is."""

    def __init__(self) -> None:
        self.offset = np.zeros(2)  # estimate - filtered
        self.steps = 0
        self._last: VehicleState | None = None

    def note(self, state: VehicleState) -> None:
        last = self._last
        if last is not None and state.stamp_ns > last.stamp_ns:
            dt = (state.stamp_ns - last.stamp_ns) / 1e9
            if dt <= POSE_STEP_WINDOW_S:
                moved = np.array(state.position_enu_m[:2]) - np.array(last.position_enu_m[:2])
                flown = 0.5 * dt * (np.array(state.velocity_enu_m_s[:2]) +
                                    np.array(last.velocity_enu_m_s[:2]))
                jump = moved - flown
                if float(np.hypot(*jump)) > POSE_STEP_M:
                    self.offset = self.offset + jump
                    self.steps += 1
        if last is None or state.stamp_ns > last.stamp_ns:
            self._last = state

    def filter(self, state: VehicleState) -> VehicleState:
        """Note ``state``; the same state at its filtered position (a perception node's
        states: the parallax and the de-skew between two of them see no step)."""
        self.note(state)
        if not self.steps:
            return state
        x, y = self.filtered(state.position_enu_m[:2])
        return dataclasses.replace(state, position_enu_m=(float(x), float(y),
                                                          state.position_enu_m[2]))

    def filtered(self, xy: Sequence[float] | np.ndarray) -> np.ndarray:
        """A horizontal position of the estimate's frame, less the steps."""
        return np.asarray(xy, np.float64) - self.offset if self.steps else \
            np.asarray(xy, np.float64)
