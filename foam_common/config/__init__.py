"""All configuration, in one place: typed sections, layered sources, strict checks.

Precedence: defaults < TOML file < ``FOAM_*`` environment < command line.

- TOML: top-level ``vehicle_id`` and one table per section (``[camera]``, ``[planner]``...).
  An unknown key is an error, so a typo never silently keeps a default.
- Environment: ``FOAM_<SECTION>_<FIELD>`` (``FOAM_PLANNER_SPEED_M_S=6``), plus
  ``FOAM_VEHICLE_ID`` and ``FOAM_CONFIG`` (the TOML file).
- Command line: ``--set section.field=value`` (repeatable) and the per-program flags
  that map onto fields (``--mode`` is ``zenoh.mode``...).

A bad value fails at start with a :class:`ConfigError` naming the field, the value and
what is allowed; so does a setting that the selected mode does not read (its ``modes``).
The camera's and lidar's extension switches typed ``bool | None`` read ``auto`` (None) as
"off in paper mode, on in foam mode"; :func:`resolve_switch` applies that rule.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import sys
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from foam_common.config.base import (  # noqa: F401  (the package's names)
    ALGORITHM_MODES,
    BASELINE_MODES,
    PLANNER_MODES,
    REALISMS,
    ConfigError,
    opt,
)
from foam_common.config.flight import BridgeConfig, PlannerConfig
from foam_common.config.sensors import CameraConfig, LidarConfig, SectorsConfig
from foam_common.config.sim import RealismConfig, SimConfig
from foam_common.config.system import RecordConfig, RosConfig, ZenohConfig
from foam_common.keys import DEFAULT_VEHICLE_ID, check_vehicle_id

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)


SECTIONS: dict[str, type] = {
    "zenoh": ZenohConfig,
    "sectors": SectorsConfig,
    "camera": CameraConfig,
    "lidar": LidarConfig,
    "planner": PlannerConfig,
    "sim": SimConfig,
    "realism": RealismConfig,
    "bridge": BridgeConfig,
    "record": RecordConfig,
    "ros": RosConfig,
}


@dataclass(frozen=True)
class FoamConfig:
    vehicle_id: str = DEFAULT_VEHICLE_ID
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    sectors: SectorsConfig = field(default_factory=SectorsConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    realism: RealismConfig = field(default_factory=RealismConfig)
    bridge: BridgeConfig = field(default_factory=BridgeConfig)
    record: RecordConfig = field(default_factory=RecordConfig)
    ros: RosConfig = field(default_factory=RosConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# Planner variants compared side by side by `foam evaluate`: name -> overrides.
PLANNER_SWITCHES = ("goal_directed", "hysteresis", "clearance", "speed_scaling",
                    "unknown_as_occupied", "escape", "lookahead")
PAPER = ("planner.mode=paper", "camera.mode=paper", "lidar.mode=paper")
FOAM = ("planner.mode=foam", "camera.mode=foam", "lidar.mode=foam")
PLANNER_PRESETS: dict[str, tuple[str, ...]] = {
    "paper": PAPER,
    "paper-literal": (*PAPER, "planner.paper_tie_tolerance=0",
                      "planner.paper_goal_seeking=false"),
    "paper-lidar-only": (*PAPER, "planner.w_camera=0", "planner.w_lidar=1"),
    "foam": FOAM,
    "lidar-only": (*FOAM, "planner.w_camera=0", "planner.w_lidar=1"),
    # a vehicle without a lidar: the camera alone must range what stands on the ground, and
    # a trunk's bark 0.6-1.5 m above and below the camera's height ranges it far more often
    # (docs/algorithm.md, "The obstacle band"); with a lidar the wider band only slows it.
    # Its obstacles are all it avoids: one more agreeing depth before a feature is one
    # (docs/algorithm.md, "Without a lidar")
    "camera-only": (*FOAM, "planner.w_camera=1", "planner.w_lidar=0",
                    "camera.obstacle_band_m=1.5", "camera.depth_confirmations=3"),
    "straight": ("planner.mode=straight",),
    "oracle": ("planner.mode=oracle",),
    # the baselines, with their defaults and with a forest's parameters
    **{f"{mode}{suffix}": (*FOAM, f"planner.mode={mode}", "planner.w_camera=0",
                           "planner.w_lidar=1", f"planner.baseline_params={params}")
       for mode in BASELINE_MODES
       for suffix, params in (("", "defaults"), ("-forest", "forest"))},
    # the ablations: foam with one extension off
    **{f"foam-no-{s.replace('_', '-')}": (*FOAM, f"planner.{s}=false")
       for s in PLANNER_SWITCHES},
}


Flags = Sequence[tuple[str, str]]


def add_realism_arg(p: Any) -> None:
    """``--realism``: the sim's world, ``sim.realism`` (commands that fly the sim)."""
    p.add_argument("--realism", choices=REALISMS, default=None,
                   help="ideal = true pose, instantaneous scans, no blur, wind or delay; "
                        "vehicle = a vehicle's sensors, pose estimate, wind and latency "
                        "(the [realism] settings)")


def flag_overrides(args: Any, flags: Flags) -> list[str]:
    """Command-line flags as ``section.field=value`` overrides, in the order of ``flags``.

    Each pair is (attribute of ``args``, target). A target ``section.field`` takes the
    flag's value (``true`` for a store_true flag); a target ``section.field=value`` is set
    as written whenever the flag is given. Flags left unset (None or False) set nothing.
    """
    out = []
    for attr, target in flags:
        value = getattr(args, attr, None)
        if value is None or value is False:
            continue
        if "=" in target:
            out.append(target)
        else:
            out.append(f"{target}={'true' if value is True else value}")
    return out


def planner_preset(name: str) -> tuple[str, ...]:
    if name not in PLANNER_PRESETS:
        raise ConfigError(f"planner {name!r}: must be one of {', '.join(PLANNER_PRESETS)}")
    return PLANNER_PRESETS[name]


def resolve_switch(value: bool | None, mode: str) -> bool:
    """An extension switch: explicit True/False wins; ``None`` (auto) is on in every mode
    but paper (and the paper's is the only one that reads them off)."""
    return (mode != "paper") if value is None else bool(value)


# ---------------------------------------------------------------- parsing


def _parse(where: str, tp: Any, raw: Any) -> Any:
    """A value from TOML (typed) or from a string (env, command line) into ``tp``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        if raw is None or (isinstance(raw, str) and raw.strip().lower() in ("auto", "")):
            return None
        return _parse(where, next(a for a in args if a is not type(None)), raw)
    if tp is bool:
        if isinstance(raw, bool):
            return raw
        if isinstance(raw, str) and raw.strip().lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(raw, str) and raw.strip().lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{where} = {raw!r}: must be true or false")
    if tp is int:
        try:
            if isinstance(raw, bool) or (isinstance(raw, float) and not raw.is_integer()):
                raise ValueError
            return int(raw)
        except (TypeError, ValueError):
            raise ConfigError(f"{where} = {raw!r}: must be an integer") from None
    if tp is float:
        try:
            if isinstance(raw, bool):
                raise ValueError
            v = float(raw)
        except (TypeError, ValueError):
            raise ConfigError(f"{where} = {raw!r}: must be a number") from None
        if v != v or v in (float("inf"), float("-inf")):
            raise ConfigError(f"{where} = {raw!r}: must be a finite number")
        return v
    if tp is str:
        if not isinstance(raw, str):
            raise ConfigError(f"{where} = {raw!r}: must be a string")
        return raw
    if origin is tuple:
        if isinstance(raw, str):
            items: Sequence[Any] = [s.strip() for s in raw.split(",") if s.strip()]
        elif isinstance(raw, list | tuple):
            items = raw
        else:
            raise ConfigError(f"{where} = {raw!r}: must be a list (or comma-separated)")
        return tuple(_parse(f"{where}[{i}]", args[0], v) for i, v in enumerate(items))
    raise TypeError(f"config: unsupported type {tp!r} for {where}")


def _check_rules(where: str, value: Any, meta: Mapping[str, Any]) -> None:
    if value is None:
        return
    if "choices" in meta and value not in meta["choices"]:
        allowed = ", ".join(map(str, meta["choices"]))
        raise ConfigError(f"{where} = {value!r}: must be one of {allowed}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if isinstance(value, int | float) and not isinstance(value, bool) and (
            (lo is not None and value < lo) or (hi is not None and value > hi)):
        raise ConfigError(f"{where} = {value!r}: must be in [{lo}, {hi}]")
    if meta.get("odd") and value % 2 == 0:
        raise ConfigError(f"{where} = {value!r}: must be odd (a median sector looks ahead)")


MOVED = {"camera.sectors": "sectors.count", "lidar.sectors": "sectors.count",
         "camera.hfov_deg": "sectors.hfov_deg", "lidar.hfov_deg": "sectors.hfov_deg"}


def _build_section(name: str, cls: type, values: Mapping[str, Any]) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, raw in values.items():
        if f"{name}.{key}" in MOVED:
            raise ConfigError(f"{name}.{key}: moved to {MOVED[f'{name}.{key}']} (one sector "
                              f"geometry for camera, lidar, planner and sim)")
        if key not in known:
            raise ConfigError(f"{name}.{key}: unknown setting (known: {', '.join(known)})")
        v = _parse(f"{name}.{key}", hints[key], raw)
        _check_rules(f"{name}.{key}", v, known[key].metadata)
        kwargs[key] = v
    return cls(**kwargs)


# faults the sim injects (sim.faults): a sensor lost, frozen, or a lidar whose every beam
# reads 0 (no measurement: a failed receiver) or range_max (saturated: "nothing there")
SIM_FAULTS = ("lidar-loss", "camera-loss", "camera-freeze", "lidar-zeros", "lidar-max",
              "mode-refused")  # the last: the MAVLink autopilot refuses OFFBOARD/GUIDED


def parse_faults(text: str, where: str = "sim.faults") -> list[tuple[str, float]]:
    """``"lidar-loss@3s,camera-freeze@5"`` -> [("lidar-loss", 3.0), ("camera-freeze", 5.0)]."""
    faults = []
    for item in filter(None, (x.strip() for x in text.split(","))):
        kind, _, at = item.partition("@")
        try:
            t_s = float(at.removesuffix("s"))
        except ValueError:
            t_s = math.nan
        if kind not in SIM_FAULTS or not math.isfinite(t_s) or t_s < 0:
            raise ConfigError(f"{where} = {text!r}: {item!r} is not KIND@Ts with KIND one of "
                              f"{', '.join(SIM_FAULTS)} and T >= 0 seconds")
        faults.append((kind, t_s))
    return faults


def _check_modes(cfg: FoamConfig) -> None:
    """A setting tagged ``modes`` that is set away from its default while its section's
    mode is another one would do nothing: refuse it, saying which mode reads it."""
    for name in SECTIONS:
        section = getattr(cfg, name)
        mode = getattr(section, "mode", None)
        for f in dataclasses.fields(section):
            modes = f.metadata.get("modes")
            if modes and mode not in modes and getattr(section, f.name) != f.default:
                raise ConfigError(f"{name}.{f.name} = {getattr(section, f.name)!r}: read only "
                                  f"by {name}.mode = {' or '.join(modes)} (the mode is {mode})")


def _cross_checks(cfg: FoamConfig) -> None:
    parse_faults(cfg.sim.faults)
    _check_modes(cfg)
    if abs(cfg.planner.w_camera + cfg.planner.w_lidar - 1.0) > 1e-6:
        raise ConfigError(f"planner.w_camera + planner.w_lidar = "
                          f"{cfg.planner.w_camera + cfg.planner.w_lidar:g}: must be 1 (eq. 3)")
    if cfg.sim.start_landed and cfg.sim.autopilot == "none":
        raise ConfigError("sim.start_landed = true: needs sim.autopilot = px4 or ardupilot "
                          "(someone must arm it and take off)")
    if cfg.sim.physics_hz % cfg.sim.control_hz:
        raise ConfigError(f"sim.physics_hz = {cfg.sim.physics_hz}: must be a multiple of "
                          f"sim.control_hz ({cfg.sim.control_hz})")
    if cfg.bridge.altitude_min_m >= cfg.bridge.altitude_max_m:
        raise ConfigError(f"bridge.altitude_min_m = {cfg.bridge.altitude_min_m}: must be below "
                          f"bridge.altitude_max_m ({cfg.bridge.altitude_max_m})")
    if cfg.bridge.command_lost_s <= cfg.bridge.command_stale_s:
        raise ConfigError(f"bridge.command_lost_s = {cfg.bridge.command_lost_s}: must exceed "
                          f"bridge.command_stale_s ({cfg.bridge.command_stale_s})")
    src = cfg.lidar.source
    if src != "zenoh" and not (src.startswith("serial:") and len(src) > len("serial:")):
        raise ConfigError(f"lidar.source = {src!r}: must be 'zenoh' or 'serial:/dev/PORT'")
    if not cfg.camera.perceive and (cfg.camera.source == "zenoh" or not cfg.camera.publish_image):
        raise ConfigError("camera.perceive = false: a capture-only camera needs a device or file "
                          "camera.source and camera.publish_image = true")
    for where, res in (("camera.resolution", cfg.camera.resolution),
                       ("sim.camera_resolution", cfg.sim.camera_resolution)):
        parse_resolution(res, where)


def parse_resolution(text: str, where: str = "resolution") -> tuple[int, int]:
    """``"640x480"`` → (640, 480)."""
    try:
        w, h = (int(p) for p in text.lower().split("x"))
        if not (16 <= w <= 8192 and 16 <= h <= 8192):
            raise ValueError
    except ValueError:
        raise ConfigError(f"{where} = {text!r}: must be WIDTHxHEIGHT, e.g. 640x480") from None
    return w, h


def load_config(config_file: str | os.PathLike | None = None,
                overrides: Sequence[str] = (),
                env: Mapping[str, str] | None = None) -> FoamConfig:
    """The effective configuration. ``overrides`` are ``section.field=value`` strings."""
    env = os.environ if env is None else env
    layers: dict[str, dict[str, Any]] = {name: {} for name in SECTIONS}
    top: dict[str, Any] = {}

    path = config_file or env.get("FOAM_CONFIG") or None
    if path:
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError(f"config file {path}: not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"config file {path}: not valid TOML ({exc})") from None
        for key, value in data.items():
            if key in SECTIONS and isinstance(value, dict):
                layers[key].update(value)
            elif key == "vehicle_id":
                top[key] = value
            else:
                raise ConfigError(f"{path}: unknown key {key!r} (known: vehicle_id, "
                                  f"{', '.join(SECTIONS)})")

    for name, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            var = f"FOAM_{name}_{f.name}".upper()
            if var in env:
                layers[name][f.name] = env[var]
    if "FOAM_VEHICLE_ID" in env:
        top["vehicle_id"] = env["FOAM_VEHICLE_ID"]

    for item in overrides:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or (dot and section not in SECTIONS) or (not dot and key != "vehicle_id"):
            raise ConfigError(f"--set {item!r}: must be section.field=value with section one "
                              f"of {', '.join(SECTIONS)} (or vehicle_id=...)")
        if dot:
            layers[section][name] = value
        else:
            top["vehicle_id"] = value

    vid = str(top.get("vehicle_id", DEFAULT_VEHICLE_ID))
    try:
        check_vehicle_id(vid)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    cfg = FoamConfig(vehicle_id=vid,
                     **{name: _build_section(name, cls, layers[name])
                        for name, cls in SECTIONS.items()})
    _cross_checks(cfg)
    return cfg


def log_effective(cfg: FoamConfig, program: str, sections: Sequence[str] = ()) -> None:
    """Log the configuration a program runs with, once, at start."""
    d = cfg.to_dict()
    shown = {k: d[k] for k in ("vehicle_id", *sections)} if sections else d
    log.info("%s effective config: %s", program, json.dumps(shown, sort_keys=True))
