"""What each service is, in one declaration: the keys it subscribes and publishes, their
message types and rates, its settings, its environment and how to start it.

Everything that names a service's keys is checked against these (tests/unit/
test_manifests.py): the access control of ``deploy/zenoh/secure/router.json5``, the
services of ``docker-compose.yml``, the keys each running service declares (its status
reply, which ``foam status`` compares), and ``docs/services.md``, generated from here
(``python -m foam_common.manifests > docs/services.md``).
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from foam_common.keys import Keys, SimKeys

COMMON_ENVIRONMENT = (
    ("FOAM_CONFIG", "the TOML configuration file"),
    ("FOAM_VEHICLE_ID", "the vehicle's key namespace (foam/<id>/...)"),
    ("FOAM_ZENOH_MODE, FOAM_ZENOH_CONNECT, ...", "the session ([zenoh] settings)"),
    ("FOAM_FAULT_CLOCK_OFFSET_FILE", "tests only: a file whose seconds step the wall clock"),
)


@dataclass(frozen=True)
class Topic:
    """One key a service uses. ``key`` names a :class:`Keys` property (``state``) or a
    :class:`SimKeys` attribute (``sim.clock``); ``when`` is empty if it is always used."""

    key: str
    message: str
    rate: str
    when: str = ""

    def expr(self, keys: Keys) -> str:
        if self.key.startswith("sim."):
            return getattr(SimKeys, self.key.removeprefix("sim."))
        if self.key == "record.keys":
            return "foam/**"  # the recorder's default (record.keys)
        return getattr(keys, self.key)


@dataclass(frozen=True)
class Manifest:
    name: str  # its liveliness token, status key, Zenoh user and FOAM_SERVICE
    module: str  # python -m MODULE runs it
    summary: str
    sections: tuple[str, ...]  # the configuration it reads besides [zenoh]
    subscribes: tuple[Topic, ...]
    publishes: tuple[Topic, ...]
    onboard: bool  # runs on the vehicle (else: a simulator or ground station tool)

    @property
    def console_script(self) -> str:
        return f"foam-{self.name}"

    def environment(self) -> tuple[tuple[str, str], ...]:
        own = tuple((f"FOAM_{s.upper()}_<FIELD>", f"any [{s}] setting") for s in self.sections)
        return COMMON_ENVIRONMENT + own

    def key_exprs(self, keys: Keys, direction: str, optional: bool = True) -> set[str]:
        topics = self.subscribes if direction == "subscribes" else self.publishes
        return {t.expr(keys) for t in topics if optional or not t.when}

    def differences(self, keys: Keys, status: dict) -> list[str]:
        """What a running service's status reply declares against this manifest: keys it
        lacks (always used) or has beyond it; empty when they agree."""
        out = []
        for direction in ("publishes", "subscribes"):
            declared = set(status.get(direction, ()))
            out += [f"{direction} no {k}" for k in
                    sorted(self.key_exprs(keys, direction, optional=False) - declared)]
            out += [f"{direction} {k} (not in its manifest)" for k in
                    sorted(declared - self.key_exprs(keys, direction))]
        return out


STATE_RATE = "telemetry_hz (50 Hz) on a vehicle; 100 Hz in the sim"
MANIFESTS: dict[str, Manifest] = {m.name: m for m in (
    Manifest(
        "camera", "services.camera.service",
        "camera perception: Shi-Tomasi corners + pyramidal Lucas-Kanade flow, eq. 1 and the "
        "metric depth per sector", ("sectors", "camera"),
        subscribes=(Topic("state", "VehicleState", STATE_RATE),
                    Topic("image", "Image", "camera.fps", "camera.source = zenoh")),
        publishes=(Topic("camera_occupancy", "SectorOccupancy", "one per frame"),
                   Topic("image", "Image", "camera.publish_image_hz",
                         "camera.publish_image (perception off-board)")),
        onboard=True),
    Manifest(
        "lidar", "services.lidar.service",
        "lidar perception: eq. 2 per sector, the ground filter, the RPLIDAR driver",
        ("sectors", "lidar"),
        subscribes=(Topic("state", "VehicleState", STATE_RATE),
                    Topic("scan", "LidarScan", "10 Hz", "lidar.source = zenoh")),
        publishes=(Topic("lidar_occupancy", "SectorOccupancy", "one per scan"),
                   Topic("scan", "LidarScan", "the RPLIDAR's turn rate (10 Hz)",
                         "lidar.source = serial:...")),
        onboard=True),
    Manifest(
        "planner", "services.planner.service",
        "fusion (eq. 3), the sector choice and the local planner", ("sectors", "planner"),
        subscribes=(Topic("camera_occupancy", "SectorOccupancy", "camera frame rate"),
                    Topic("lidar_occupancy", "SectorOccupancy", "lidar scan rate"),
                    Topic("state", "VehicleState", STATE_RATE),
                    Topic("goal", "Goal", "once per mission"),
                    Topic("lockstep_tick", "LockstepTick", "before each state",
                          "the sim in lockstep publishes it"),
                    Topic("traffic", "VehicleState", "every other vehicle's state rate",
                          "planner.traffic, in a fleet")),
        publishes=(Topic("command", "VelocityCommand",
                         "one per decision: each state (planner.decide_on = any: and each "
                         "occupancy), at least 20 Hz while a goal is active"),
                   Topic("decision", "PlannerDecision", "with every command")),
        onboard=True),
    Manifest(
        "mavlink", "services.mavlink_bridge.service",
        "the MAVLink bridge: commands to PX4/ArduPilot within the envelope, telemetry back",
        ("bridge",),
        subscribes=(Topic("command", "VelocityCommand", "planner rate"),
                    Topic("decision", "PlannerDecision", "planner rate"),
                    Topic("scan", "LidarScan", "10 Hz; sent on as OBSTACLE_DISTANCE with "
                          "bridge.obstacle_distance")),
        publishes=(Topic("state", "VehicleState", STATE_RATE),
                   Topic("link", "LinkStatus", "on every change of the link's state")),
        onboard=True),
    Manifest(
        "sim", "sim.service",
        "the pybullet simulator: worlds, the vehicle, camera and lidar, episodes; in "
        "lockstep or real time, or as a MAVLink autopilot",
        ("sectors", "sim", "realism", "camera", "lidar"),
        subscribes=(Topic("camera_occupancy", "SectorOccupancy", "camera frame rate"),
                    Topic("lidar_occupancy", "SectorOccupancy", "lidar scan rate"),
                    Topic("decision", "PlannerDecision", "planner rate"),
                    Topic("command", "VelocityCommand", "planner rate"),
                    Topic("sim.episode_control", "EpisodeControl", "on request")),
        publishes=(Topic("image", "Image", "sim.camera_hz (30 Hz)"),
                   Topic("scan", "LidarScan", "sim.lidar_hz (10 Hz)"),
                   Topic("state", "VehicleState", "sim.control_hz (100 Hz); with "
                         "sim.autopilot the bridge publishes it instead"),
                   Topic("goal", "Goal", "once per episode"),
                   Topic("sim.clock", "SimClock", "every control tick"),
                   Topic("lockstep_tick", "LockstepTick", "every control tick, before "
                         "the state", "sim.lockstep"),
                   Topic("sim.episode_started", "EpisodeControl", "once per episode"),
                   Topic("sim.world", "WorldGeometry", "once per episode"),
                   Topic("sim.episode_result", "EpisodeResult", "once per episode")),
        onboard=False),
    Manifest(
        "record", "services.recorder.service",
        "every message to MCAP, and the live Foxglove view", ("record",),
        subscribes=(Topic("record.keys", "any", "everything on record.keys (foam/**)"),),
        publishes=(), onboard=True),
    Manifest(
        "ros", "services.ros2.service",
        "the ROS 2 mirror: scan, image, odometry and command as rmw_zenoh topics",
        ("ros", "lidar"),
        subscribes=(Topic("scan", "LidarScan", "10 Hz"), Topic("image", "Image", "camera.fps"),
                    Topic("state", "VehicleState", STATE_RATE),
                    Topic("command", "VelocityCommand", "planner rate")),
        publishes=(), onboard=False),
)}
# the ROS 2 mirror also publishes outside foam/**, on rmw_zenoh's own keys (<domain>/<topic>/...)


def console_script(name: str) -> list[str]:
    """The command that runs ``foam-<name>``: beside this Python first, then PATH, then
    ``python -m`` its module."""
    script = f"foam-{name}"
    local = Path(sys.executable).parent / script
    if local.exists():
        return [str(local)]
    found = shutil.which(script)
    if found:
        return [found]
    if name == "router":  # foam-router is a tool, not a service with a manifest
        return [sys.executable, "-c", "from foam_cli.bus_tools import router_main; "
                "raise SystemExit(router_main())"]
    return [sys.executable, "-m", MANIFESTS[name].module]


def key_matches(pattern: str, key: str) -> bool:
    """Whether a Zenoh key expression covers a concrete key: ``*`` is one chunk, ``**``
    zero or more."""
    def match(p: list[str], k: list[str]) -> bool:
        if not p:
            return not k
        if p[0] == "**":
            return any(match(p[1:], k[i:]) for i in range(len(k) + 1))
        return bool(k) and (p[0] == "*" or p[0] == k[0]) and match(p[1:], k[1:])

    return match(pattern.split("/"), key.split("/"))


FLEET_GROUND_SERVICES = ("camera", "lidar")  # what a ground station serves every vehicle
FLEET_OBSERVE = ("declare_subscriber", "query", "declare_queryable", "reply",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")


def fleet_user(vid: str, service: str) -> str:
    """The Zenoh user a vehicle's service logs in as: ``uav2-planner``."""
    return f"{vid}-{service}"


def fleet_access_control(vids: list[str]) -> dict:
    """The access control of a fleet's router (``access_control`` of its JSON5): each
    vehicle's onboard services as their own users, each let put only on what its manifest
    publishes for that vehicle; ``ground`` (perception off-board) what the camera and
    lidar publish, for every vehicle; ``sim`` what the sim publishes, for every vehicle;
    ``operator`` goals and episodes; everyone may subscribe, query and announce itself."""
    rules = [{"id": "deliver", "permission": "allow", "flows": ["egress"],
              "messages": ["put", "delete", *FLEET_OBSERVE], "key_exprs": ["foam/**"]},
             {"id": "observe", "permission": "allow", "flows": ["ingress"],
              "messages": list(FLEET_OBSERVE), "key_exprs": ["foam/**"]}]
    subjects: list[dict] = []
    policies: list[dict] = []

    def grant(user: str, keys: set[str]) -> None:
        rules.append({"id": f"put-{user}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put"], "key_exprs": sorted(keys)})
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"rules": [f"put-{user}"], "subjects": [user]})

    onboard = [mf for mf in MANIFESTS.values() if mf.onboard and mf.publishes]
    for vid in vids:
        for mf in onboard:
            grant(fleet_user(vid, mf.name), mf.key_exprs(Keys(vid), "publishes"))
    grant("ground", {k for vid in vids for name in FLEET_GROUND_SERVICES  # their outputs
                     for k in MANIFESTS[name].key_exprs(Keys(vid), "publishes", False)})
    grant("sim", {k for vid in vids for k in MANIFESTS["sim"].key_exprs(Keys(vid), "publishes")})
    grant("operator", {*(Keys(vid).goal for vid in vids), "foam/sim/**"})
    everyone = [u for s in subjects for u in s["usernames"]] + ["record"]
    subjects.append({"id": "everyone", "usernames": everyone})
    policies.insert(0, {"rules": ["deliver", "observe"], "subjects": ["everyone"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def markdown() -> str:
    """docs/services.md."""
    keys = Keys()
    out = ["# Services", "",
           "Generated from `foam_common/manifests.py` (`python -m foam_common.manifests > "
           "docs/services.md`); a test fails when this file, the ACL, docker-compose.yml or a "
           "running service disagrees with the manifests. Keys for vehicle `uav1`.", ""]
    for mf in MANIFESTS.values():
        where = "on the vehicle" if mf.onboard else "off the vehicle (sim, ground station)"
        out += [f"## `{mf.console_script}` ({where})", "", mf.summary[0].upper() + mf.summary[1:]
                + ".", "",
                f"Run: `{mf.console_script}` or `python -m {mf.module}`; settings: "
                + ", ".join(f"`[{s}]`" for s in ("zenoh", *mf.sections)) + ".", ""]
        for title, topics in (("Subscribes", mf.subscribes), ("Publishes", mf.publishes)):
            if not topics:
                continue
            out += [f"| {title} | message | rate | when |", "|---|---|---|---|"]
            out += [f"| `{t.expr(keys)}` | {t.message} | {t.rate} | {t.when or 'always'} |"
                    for t in topics]
            out.append("")
        out += ["Environment: " + "; ".join(f"`{k}` ({v})" for k, v in mf.environment()) + ".",
                ""]
    return "\n".join(out)


if __name__ == "__main__":
    print(markdown(), end="")
