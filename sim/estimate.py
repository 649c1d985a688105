"""The autopilot's state estimate, between the sim's truth and the published state.

What a Pixhawk's EKF with a GPS gives a companion computer: the position with a slow
correlated error (a first-order Gauss-Markov process) and glitches (multipath under a
canopy: the estimate steps away by up to ``glitch_m`` and, after a while, steps back),
the velocity and attitude with errors that wander over ``error_tau_s`` (the EKF's output
is the IMU integrated: smooth from one state to the next), the heading with a bias held
over the flight, all delayed by ``state_delay_s``. The episode's judge never reads it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from foam_common.config import RealismConfig
from foam_common.messages import VehicleState


class StateEstimate:
    """Errors drawn from one generator, advanced once per control tick."""

    def __init__(self, cfg: RealismConfig, rng: np.random.Generator, control_dt_s: float
                 ) -> None:
        self.cfg, self.rng, self.dt = cfg, rng, control_dt_s
        self.drift = cfg.position_sigma_m * rng.standard_normal(2)  # stationary from the start
        self.glitch = np.zeros(2)
        self._glitch_left_s = 0.0
        self.yaw_bias = math.radians(cfg.yaw_bias_sigma_deg) * float(rng.standard_normal())
        # velocity (3) and roll, pitch, yaw (3), in units of their sigmas, stationary
        self._unit_errors = rng.standard_normal(6)
        self.steps = 0  # position steps (glitches begun and ended), for the tests and docs
        self._delay_ticks = round(cfg.state_delay_s / control_dt_s)
        self._truths: deque[VehicleState] = deque(maxlen=self._delay_ticks + 1)

    def _advance(self) -> None:
        c, dt = self.cfg, self.dt
        a = math.exp(-dt / c.position_tau_s)
        self.drift = a * self.drift + c.position_sigma_m * math.sqrt(1 - a * a) * \
            self.rng.standard_normal(2)
        b = math.exp(-dt / c.error_tau_s)
        self._unit_errors = b * self._unit_errors + math.sqrt(1 - b * b) * \
            self.rng.standard_normal(6)
        if self._glitch_left_s > 0:
            self._glitch_left_s -= dt
            if self._glitch_left_s <= 0:
                self.glitch = np.zeros(2)
                self.steps += 1
        elif self.rng.random() < dt / c.glitch_every_s:
            heading = self.rng.uniform(-math.pi, math.pi)
            size = c.glitch_m * self.rng.uniform(0.3, 1.0)
            self.glitch = size * np.array([math.cos(heading), math.sin(heading)])
            self._glitch_left_s = float(self.rng.exponential(c.glitch_s))
            self.steps += 1

    def state(self, truth: VehicleState) -> VehicleState:
        """The estimate published now: of the truth ``state_delay_s`` ago, stamped when
        it was valid."""
        self._advance()
        self._truths.append(truth)
        old = self._truths[0]
        c = self.cfg
        xy = np.array(old.position_enu_m[:2]) + self.drift + self.glitch
        v = np.array(old.velocity_enu_m_s) + c.velocity_sigma_m_s * self._unit_errors[:3]
        d_roll, d_pitch, d_yaw = math.radians(c.attitude_sigma_deg) * self._unit_errors[3:]
        roll, pitch, yaw = (old.roll_rad + d_roll, old.pitch_rad + d_pitch,
                            old.yaw_rad + self.yaw_bias + d_yaw)
        wrap = (yaw + math.pi) % (2 * math.pi) - math.pi
        return VehicleState(
            stamp_ns=old.stamp_ns, seq=truth.seq,
            position_enu_m=(float(xy[0]), float(xy[1]), old.position_enu_m[2]),
            velocity_enu_m_s=(float(v[0]), float(v[1]), float(v[2])),
            roll_rad=float(np.clip(roll, -math.pi, math.pi)),
            pitch_rad=float(np.clip(pitch, -math.pi, math.pi)), yaw_rad=float(wrap),
            yaw_rate_rad_s=old.yaw_rate_rad_s, armed=old.armed, mode=old.mode)
