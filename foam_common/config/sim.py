"""The simulator's sections: the sim and its realism profile."""

from __future__ import annotations

from dataclasses import dataclass

from foam_common.config.base import REALISMS, opt


@dataclass(frozen=True)
class SimConfig:
    world: str = opt("forest", "pole | forest | forest-dense | bugtrap | town | crossing | "
                     "path to a file")
    world_seed: int = opt(0, "seed of the world and the sensor noise", lo=0, hi=2**31)
    vehicles: int = opt(1, "vehicles in the world, uav1 ... uavN when more than one, each "
                        "flying its own goal (a fleet needs a world with a place for each: "
                        "crossing)", lo=1, hi=8)
    physics_hz: int = opt(240, "physics rate (a multiple of control_hz)", lo=60, hi=2000)
    control_hz: int = opt(30, "control / state rate", lo=1, hi=500)
    camera_hz: float = opt(30.0, "camera rate", lo=1.0, hi=240.0)
    lidar_hz: float = opt(10.0, "lidar turn rate", lo=1.0, hi=100.0)
    camera_resolution: str = opt("320x240", "camera WxH")
    renderer: str = opt("auto", "auto = the faster for the resolution (TinyRenderer up to "
                        "480x320, EGL above); egl; tiny", choices=("auto", "egl", "tiny"))
    lidar_beams: int = opt(920, "beams per turn", lo=8, hi=16384)
    lidar_range_m: float = opt(40.0, "lidar maximum range", lo=1.0, hi=200.0)
    lidar_noise_m: float = opt(0.01, "Gaussian range noise sigma", lo=0.0, hi=5.0)
    lidar_dropout: float = opt(0.0, "probability a beam returns nothing", lo=0.0, hi=1.0)
    pixel_noise: float = opt(2.0, "Gaussian pixel noise sigma (grey levels)", lo=0.0, hi=100.0)
    textureless: bool = opt(False, "obstacles without texture")
    lockstep: bool = opt(True, "wait for the services each tick (deterministic)")
    lockstep_timeout_s: float = opt(2.0, "a service silent this long is skipped", lo=0.01,
                                    hi=120.0)
    t_max_s: float = opt(60.0, "episode timeout", lo=1.0, hi=36000.0)
    speed_m_s: float = opt(4.5, "mission speed", lo=0.1, hi=30.0)
    autopilot: str = opt("none", "none = the sim flies the command key; px4 | ardupilot = "
                         "a MAVLink autopilot for foam-mavlink",
                         choices=("none", "px4", "ardupilot"))
    mavlink: str = opt("udpout:127.0.0.1:14550", "the sim autopilot's MAVLink endpoint")
    faults: str = opt("", "faults in flight, comma-separated KIND@Ts with KIND one of "
                      "lidar-loss, camera-loss, camera-freeze, lidar-zeros, lidar-max, "
                      "mode-refused (with sim.autopilot) (e.g. lidar-loss@3s)")
    start_landed: bool = opt(False, "with an autopilot: start disarmed on the ground; the "
                             "episode succeeds once landed and disarmed at the goal")
    realism: str = opt("ideal", "ideal = the world of the published ideal-world tables (true "
                       "pose, instantaneous scans, perfect frames, no wind); vehicle = the "
                       "factors of the [realism] section at the values of the parts the "
                       "deploy configs name", choices=REALISMS)


@dataclass(frozen=True)
class RealismConfig:
    """The factors of the sim's realism profile, each its own switch: auto follows
    ``sim.realism`` (on with ``vehicle``, off with ``ideal``), true or false sets it alone.
    The values are those of the parts ``deploy/config/vehicle.toml`` names: an RPLIDAR S1,
    a Logitech C930e on USB, a Pixhawk 4 with its u-blox M8N GPS module, a 500-class
    quadcopter. The episode's judge (collision, clearance, arrival) reads the truth."""

    lidar_rotation: bool | None = opt(
        None, "each beam cast at its own time within the turn, from the pose then, and the "
        "scan stamped at the turn's start with the time between samples (RPLIDAR S1 "
        "datasheet: 10 Hz, 9.2 k samples/s: sim.lidar_hz, sim.lidar_beams)")
    lidar_returns: bool | None = opt(
        None, "the S1's ranging: noise and resolution, a shorter reach on dark surfaces, no "
        "return at grazing incidence")
    lidar_range_sigma_m: float = opt(0.025, "range noise, 1 sigma (S1 datasheet: accuracy "
                                     "+-5 cm, taken as 2 sigma)", lo=0.0, hi=1.0)
    lidar_resolution_m: float = opt(0.03, "range resolution (S1 datasheet: 3 cm)", lo=0.0,
                                    hi=1.0)
    lidar_dark_range_m: float = opt(10.0, "reach on a 10 %-reflective surface (S1 "
                                    "datasheet: 10 m on black, 40 m on 70 % white)", lo=0.5,
                                    hi=200.0)
    lidar_grazing_deg: float = opt(80.0, "no return beyond this angle of incidence",
                                   lo=30.0, hi=90.0)
    camera_blur: bool | None = opt(None, "motion blur over the exposure, along each pixel's "
                                   "own image motion")
    camera_exposure_s: float = opt(0.01, "exposure time (the C930e's auto exposure in a "
                                   "forest's shade; V4L2 exposure_absolute 100 = 10 ms)",
                                   lo=0.0, hi=0.1)
    camera_rolling_shutter: bool | None = opt(None, "rows read out one after the other")
    camera_readout_s: float = opt(0.03, "first to last row (a rolling-shutter USB webcam "
                                  "at 30 Hz reads out over most of the frame period)",
                                  lo=0.0, hi=0.1)
    camera_auto_exposure: bool | None = opt(
        None, "the light changes along the course (sun and shade) and the auto exposure "
        "follows it late: frames too bright or too dark, then corrected")
    camera_light_contrast: float = opt(0.6, "sun to shade: the light varies by this share "
                                       "either side of its mean, in patches ~10 m across",
                                       lo=0.0, hi=0.95)
    camera_exposure_tau_s: float = opt(0.5, "the auto exposure's time constant (UVC "
                                       "webcams settle in about a second)", lo=0.01, hi=10.0)
    camera_delivery: bool | None = opt(None, "frames delivered late, and some never")
    camera_delay_s: float = opt(0.06, "capture to delivery (a USB webcam's buffering: two "
                                "frames at 30 Hz)", lo=0.0, hi=1.0)
    camera_drop: float = opt(0.01, "share of frames never delivered", lo=0.0, hi=0.5)
    state_estimate: bool | None = opt(
        None, "the planner gets the autopilot's estimate, not the truth: a slow position "
        "error with glitches, velocity and attitude noise, a yaw bias, and the delay")
    position_sigma_m: float = opt(0.3, "slow horizontal position error, 1 sigma per axis "
                                  "(EKF2 with a u-blox M8N under a clear sky)", lo=0.0,
                                  hi=20.0)
    position_tau_s: float = opt(60.0, "its correlation time", lo=1.0, hi=3600.0)
    glitch_every_s: float = opt(20.0, "mean time between position glitches (multipath "
                                "under a canopy)", lo=1.0, hi=3600.0)
    glitch_m: float = opt(1.5, "a glitch's largest step (each 0.3-1 of this)", lo=0.0,
                          hi=50.0)
    glitch_s: float = opt(3.0, "a glitch's mean duration, after which the estimate steps "
                          "back", lo=0.1, hi=600.0)
    velocity_sigma_m_s: float = opt(0.05, "velocity error, 1 sigma per axis (u-blox M8: "
                                    "0.05 m/s)", lo=0.0, hi=5.0)
    attitude_sigma_deg: float = opt(0.3, "roll, pitch and yaw error, 1 sigma", lo=0.0,
                                    hi=10.0)
    error_tau_s: float = opt(2.0, "the velocity and attitude errors' correlation time "
                             "(the EKF integrates the IMU and corrects with the GPS and "
                             "compass a few times a second: from one state to the next its "
                             "output is smooth, the PX4 flight log of the test data moves "
                             "0.001 deg and 0.0002 m/s at 30 Hz, and its error wanders "
                             "over seconds)", lo=0.01, hi=3600.0)
    yaw_bias_sigma_deg: float = opt(1.0, "the heading's bias over a flight, 1 sigma (EKF2 "
                                    "fusing the compass and, in flight, the GPS velocity)",
                                    lo=0.0, hi=30.0)
    state_delay_s: float = opt(0.03, "truth to published estimate (the EKF's output "
                               "predictor, the telemetry link)", lo=0.0, hi=1.0)
    wind: bool | None = opt(None, "a mean wind with gusts, through the airframe's drag")
    wind_mean_m_s: float = opt(3.0, "the mean wind (a light breeze), from a direction "
                               "drawn per episode", lo=0.0, hi=20.0)
    wind_gust_sigma_m_s: float = opt(1.0, "gusts, 1 sigma per axis (MIL-F-8785C Dryden, "
                                     "low altitude, light turbulence)", lo=0.0, hi=10.0)
    wind_gust_length_m: float = opt(15.0, "the gusts' scale length (Dryden at 2 m above "
                                    "the ground)", lo=1.0, hi=1000.0)

    def on(self, factor: str, profile: str) -> bool:
        """Whether ``factor`` (a switch's name) is on under ``profile``."""
        value = getattr(self, factor)
        return (profile == "vehicle") if value is None else bool(value)
