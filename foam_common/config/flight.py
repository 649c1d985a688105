"""The flight sections: the planner and the MAVLink bridge."""

from __future__ import annotations

from dataclasses import dataclass

from foam_common.config.base import BASELINE_MODES, PLANNER_MODES, opt


@dataclass(frozen=True)
class PlannerConfig:
    """Settings tagged ``modes`` are read by those planner modes only; setting one away
    from its default in another mode is refused at start (it would do nothing)."""

    mode: str = opt("foam", "paper = the paper; foam = the speed-keeping planner "
                    "(docs/algorithm.md); px4-cp, ardupilot-bendyruler = the autopilots' "
                    "avoidance, vfh-plus = VFH+, as baselines (docs/baselines.md); straight "
                    "= no avoidance (the floor of any comparison); oracle = the sim's world "
                    "instead of the sensors, the fastest way (the limit)",
                    choices=PLANNER_MODES)
    baseline_params: str = opt("defaults", "the baselines' parameters: defaults = the "
                               "firmware's (VFH+: the paper's); forest = what a user flying a "
                               "forest would set (docs/baselines.md)",
                               choices=("defaults", "forest"), modes=BASELINE_MODES)
    w_camera: float = opt(0.5, "eq. 3 camera weight w_C (w_C + w_L = 1)", lo=0.0, hi=1.0)
    w_lidar: float = opt(0.5, "eq. 3 lidar weight w_L", lo=0.0, hi=1.0)
    step_deg: float = opt(10.0, "yaw step per sector of offset", lo=0.0, hi=90.0,
                          modes=("paper",))
    paper_tie_tolerance: float = opt(
        0.05, "sectors within this of min(P) count as minimal (0 = literal equality)",
        lo=0.0, hi=1.0, modes=("paper",))
    paper_goal_seeking: bool = opt(
        True, "when minYawCost keeps the median, turn towards the goal as far as the "
        "sectors on the way are as free as the median (false = Algorithm 1's yaw <- currYaw)",
        modes=("paper",))
    speed_m_s: float = opt(4.5, "cruise speed (a goal may set its own; foam goto's "
                           "default)", lo=0.0, hi=30.0)
    altitude_m: float = opt(2.0, "flight altitude foam goto asks for (a goal carries its "
                            "own)", lo=0.2, hi=500.0)
    goal_directed: bool = opt(True, "the desired course points at the goal (false: at a "
                              "carrot on the start-goal line)", modes=("foam",))
    carrot_m: float = opt(6.0, "with goal_directed false: the carrot's look-ahead on the "
                          "start-goal line", lo=0.5, hi=100.0, modes=("foam",))
    hysteresis: bool = opt(True, "a cost on turning away from the previous course, "
                           "against dithering", modes=("foam",))
    clearance: bool = opt(True, "a cost on passing close to obstacles", modes=("foam",))
    lookahead: bool = opt(True, "prefer courses that stay free far ahead, to the lidar's "
                          "range", modes=("foam",))
    speed_scaling: bool = opt(True, "candidates at fractions of the cruise speed (false: "
                              "the cruise speed or a crawl)", modes=("foam",))
    unknown_as_occupied: bool = opt(True, "a sector the camera could not judge takes the "
                                    "lidar's occupancy alone (blind without a lidar)",
                                    modes=("foam",))
    escape: bool = opt(True, "escape traps: no progress for 4 s steers along a wavefront "
                       "to the goal", modes=("foam",))
    traffic: bool = opt(True, "fly around the other vehicles on the network where their own "
                        "states (foam/<vid>/state) say they are and go, as around a mover; "
                        "off: only what the lidar sees of them", modes=("foam",))
    vehicle_radius_m: float = opt(0.3, "collision radius of the vehicle", lo=0.0, hi=5.0,
                                  modes=("foam", "oracle"))
    safety_margin_m: float = opt(0.25, "kept free beyond the radius along every trajectory, "
                                 "its stop included", lo=0.0, hi=5.0, modes=("foam", "oracle"))
    tilt_max_deg: float = opt(35.0, "the autopilot's tilt limit: the acceleration foam may "
                              "assume is g tan(tilt) (PX4 MPC_TILTMAX_AIR, ArduPilot "
                              "ANGLE_MAX)", lo=5.0, hi=70.0, modes=("foam", "oracle"))
    velocity_tau_s: float = opt(0.55, "the autopilot's velocity loop time constant (PX4: "
                                "1 / MPC_XY_VEL_P_ACC)", lo=0.0, hi=5.0, modes=("foam", "oracle"))
    command_delay_s: float = opt(0.15, "from a decision to the autopilot acting on it "
                                 "(transport, setpoint period, attitude response); with "
                                 "in_flight_commands off, added to the scan's age", lo=0.0,
                                 hi=2.0, modes=("foam", "oracle"))
    in_flight_commands: bool = opt(
        False, "the decision's delay is command_delay_s, flown on every command still on its "
        "way to the autopilot, each from when it reaches it (a planner deciding many times a "
        "delay, as in real time); false = the perception's age + command_delay_s, flown on "
        "the previous command alone, as docs/results.md was flown",
        modes=("foam",))
    arrive_stopped: bool = opt(False, "brake to arrive at the goal stopped (a mission that "
                               "lands or hovers there); false = fly through it at speed "
                               "(how time to goal is measured)", modes=("foam",))
    camera_obstacle_memory_s: float = opt(
        4.0, "the metric camera's obstacles count this long (the lidar's scans 1 s): it "
        "ranges a thin limb only now and then, and a vehicle that stopped before one sees "
        "no parallax", lo=0.0, hi=60.0, modes=("foam",))
    camera_obstacle_hold_s: float = opt(
        20.0, "with this set, camera_obstacle_memory_s counts only while an obstacle is in "
        "the camera's view, and one the lidar was blind to (glass, a limb off its plane) is "
        "kept out of view up to this long: the camera cannot range again what it does not "
        "look at (0 = off)", lo=0.0, hi=600.0, modes=("foam",))
    camera_timeout_s: float = opt(0.3, "camera occupancy older than this is stale", lo=0.01,
                                  hi=60.0)
    lidar_timeout_s: float = opt(0.4, "lidar occupancy older than this is stale", lo=0.01,
                                 hi=60.0)
    state_timeout_s: float = opt(0.3, "vehicle state older than this is stale", lo=0.01, hi=60.0)
    decide_on: str = opt("state", "when the planner service decides: state = on each vehicle "
                         "state (what lockstep sims and the in-process pipeline do); any = also "
                         "on each new occupancy, with the newest state (less latency: no wait "
                         "for the next state)", choices=("state", "any"))
    lidar_only_speed_m_s: float = opt(3.0, "speed cap with the camera lost", lo=0.0, hi=30.0)
    camera_only_speed_m_s: float = opt(1.5, "speed cap with the lidar lost", lo=0.0, hi=30.0)


@dataclass(frozen=True)
class BridgeConfig:
    connection: str = opt("udpin:127.0.0.1:14550", "pymavlink connection: /dev/ttyTHS1, "
                          "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, or a .tlog")
    baud: int = opt(921600, "serial baud rate", lo=1200, hi=4_000_000)
    autopilot: str = opt("auto", "auto = from the autopilot's heartbeat",
                         choices=("auto", "px4", "ardupilot"))
    source_system: int = opt(1, "our MAVLink system id (the vehicle's)", lo=1, hi=255)
    source_component: int = opt(191, "our component id (191 onboard computer, 196 avoidance)",
                                lo=1, hi=255)
    setpoint_hz: float = opt(20.0, "setpoint stream rate (PX4 offboard needs >= 2 Hz)",
                             lo=2.0, hi=200.0)
    telemetry_hz: float = opt(50.0, "LOCAL_POSITION_NED and ATTITUDE rate asked for",
                              lo=1.0, hi=500.0)
    max_speed_m_s: float = opt(12.0, "envelope: horizontal speed clamp", lo=0.0, hi=50.0)
    altitude_min_m: float = opt(0.5, "envelope: lowest altitude target", lo=-100.0, hi=1000.0)
    altitude_max_m: float = opt(30.0, "envelope: highest altitude target", lo=0.0, hi=1000.0)
    geofence_radius_m: float = opt(200.0, "envelope: radius around home (0 = off)", lo=0.0,
                                   hi=100000.0)
    command_stale_s: float = opt(0.3, "older command: a zero-velocity hold setpoint", lo=0.05,
                                 hi=10.0)
    command_lost_s: float = opt(1.5, "older still: ask the autopilot to hold, stop streaming",
                                lo=0.1, hi=60.0)
    z_gain: float = opt(1.0, "altitude error to climb rate [1/s]", lo=0.0, hi=10.0)
    vz_max_m_s: float = opt(1.5, "climb/sink rate limit", lo=0.1, hi=10.0)
    arm: bool = opt(False, "arm and take off (to takeoff_m) at start")
    takeoff_m: float = opt(2.0, "takeoff altitude", lo=0.5, hi=100.0)
    land_on_arrival: bool = opt(False, "land when the planner reports arrival")
    obstacle_distance: bool = opt(True, "forward the lidar as OBSTACLE_DISTANCE at 10 Hz")
    latency_budget_m: float = opt(
        0.5, "envelope: the speed is clamped so that one round trip of the link (TIMESYNC, "
        "the worst of the last few) covers at most this; 0 = off", lo=0.0, hi=100.0)
    signing_key_file: str = opt("", "MAVLink 2 signing: a file holding the 32-byte key (hex)")
    replay: bool = opt(False, "the connection is a recorded log: publish its state only")
    replay_rate: float = opt(1.0, "replay speed (0 = as fast as possible)", lo=0.0, hi=1000.0)
