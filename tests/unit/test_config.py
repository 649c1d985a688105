"""Configuration layering and errors that name the field."""

from __future__ import annotations

import re

import pytest

from foam_common.config import (
    PLANNER_PRESETS,
    ConfigError,
    load_config,
    planner_preset,
    resolve_switch,
)


def test_defaults_load():
    cfg = load_config(env={})
    assert cfg.vehicle_id == "uav1"
    assert cfg.sectors.count == 9 and cfg.lidar.d_max_m == 10.0
    assert cfg.zenoh.mode == "client"


def test_layers_file_then_env_then_command_line(tmp_path):
    f = tmp_path / "foam.toml"
    f.write_text('vehicle_id = "uav7"\n[planner]\nspeed_m_s = 5.0\nw_camera = 0.3\n'
                 'w_lidar = 0.7\n[sectors]\ncount = 7\n')
    cfg = load_config(f, env={})
    assert (cfg.vehicle_id, cfg.planner.speed_m_s, cfg.sectors.count) == ("uav7", 5.0, 7)
    cfg = load_config(f, env={"FOAM_PLANNER_SPEED_M_S": "6", "FOAM_VEHICLE_ID": "uav8"})
    assert (cfg.vehicle_id, cfg.planner.speed_m_s) == ("uav8", 6.0)
    cfg = load_config(f, ["planner.speed_m_s=7.5"], env={"FOAM_PLANNER_SPEED_M_S": "6"})
    assert cfg.planner.speed_m_s == 7.5


def test_config_file_from_environment(tmp_path):
    f = tmp_path / "x.toml"
    f.write_text("[sim]\nworld = \"pole\"\n")
    assert load_config(env={"FOAM_CONFIG": str(f)}).sim.world == "pole"


def test_zenoh_endpoints_from_environment():
    cfg = load_config(env={"FOAM_ZENOH_MODE": "peer",
                           "FOAM_ZENOH_CONNECT": "tcp/10.0.0.2:7447,tcp/10.0.0.3:7447"})
    assert cfg.zenoh.mode == "peer"
    assert cfg.zenoh.connect == ("tcp/10.0.0.2:7447", "tcp/10.0.0.3:7447")


@pytest.mark.parametrize("override, message", [
    ("sectors.count=8", r"sectors.count = 8: must be odd"),
    ("camera.sectors=9", r"camera.sectors: moved to sectors.count"),
    ("sectors.count=0", r"sectors.count = 0: must be in \[1, 63\]"),
    ("zenoh.mode=server", r"zenoh.mode = 'server': must be one of router, peer, client"),
    ("planner.speed_m_s=fast", r"planner.speed_m_s = 'fast': must be a number"),
    ("planner.speed_m_s=nan", r"must be a finite number"),
    ("planner.hysteresis=maybe", r"planner.hysteresis = 'maybe': must be true or false"),
    ("planner.nope=1", r"planner.nope: unknown setting"),
    ("planner.w_camera=0.9", r"w_camera \+ planner.w_lidar = 1.4: must be 1"),
    ("sim.physics_hz=250", r"sim.physics_hz = 250: must be a multiple of sim.control_hz"),
    ("sim.camera_resolution=big", r"sim.camera_resolution = 'big': must be WIDTHxHEIGHT"),
    ("vehicle_id=bad id", r"vehicle_id = 'bad id'"),
    ("justtext", r"must be section.field=value"),
])
def test_bad_values_name_the_field_and_the_rule(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[override], env={})


def test_unknown_file_key_and_bad_toml(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[camrea]\nsectors = 9\n")
    with pytest.raises(ConfigError, match="unknown key 'camrea'"):
        load_config(f, env={})
    f.write_text("[camera\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(f, env={})
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.toml", env={})


def test_extension_switches_follow_the_mode_unless_set():
    assert resolve_switch(None, "foam") and not resolve_switch(None, "paper")
    assert resolve_switch(True, "paper") and not resolve_switch(False, "foam")
    cfg = load_config(overrides=["camera.derotate=auto"], env={})
    assert cfg.camera.derotate is None


@pytest.mark.parametrize("overrides, mode", [
    (["planner.mode=paper", "planner.escape=false"], "foam"),
    (["planner.mode=px4-cp", "planner.safety_margin_m=0.5"], "foam"),
    (["planner.paper_tie_tolerance=0"], "paper"),
])
def test_a_setting_the_mode_does_not_read_is_refused_naming_the_mode_that_does(overrides,
                                                                              mode):
    with pytest.raises(ConfigError, match=f"read only by planner.mode = {mode}"):
        load_config(overrides=overrides, env={})


def test_every_preset_sets_only_what_its_mode_reads():
    for name in PLANNER_PRESETS:
        load_config(overrides=list(planner_preset(name)), env={})


def test_planner_presets_are_valid_and_unknown_names_are_refused():
    for name in ("paper", "foam", "lidar-only", "camera-only", "straight", "foam-no-hysteresis"):
        load_config(overrides=list(planner_preset(name)), env={})
    with pytest.raises(ConfigError, match="planner 'best': must be one of"):
        planner_preset("best")


def test_the_camera_alone_counts_a_taller_slice_of_the_world_as_obstacles():
    alone = load_config(overrides=list(planner_preset("camera-only")), env={})
    fused = load_config(overrides=list(planner_preset("foam")), env={})
    assert alone.camera.obstacle_band_m == 1.5 and fused.camera.obstacle_band_m == 0.6
    # ... and the ground stays no obstacle below it at the default 2 m altitude
    assert alone.planner.altitude_m - alone.camera.obstacle_band_m > alone.camera.ground_margin_m
    # its obstacles are all it avoids: one more agreeing depth than beside a lidar
    assert alone.camera.depth_confirmations == fused.camera.depth_confirmations + 1


@pytest.mark.parametrize("override, message", [
    ("lidar.source=usb0", "lidar.source = 'usb0': must be 'zenoh' or 'serial:/dev/PORT'"),
    ("lidar.source=serial:", "lidar.source = 'serial:'"),
    ("camera.perceive=false", "camera.perceive = false"),
    ("sim.start_landed=true", "sim.start_landed = true: needs sim.autopilot"),
    ("lidar.baud=9600", "lidar.baud"),
])
def test_deployment_settings_are_checked_at_start(override, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(overrides=[override], env={})


def test_flags_become_overrides_in_order_and_unset_flags_set_nothing():
    import argparse

    from foam_common.config import flag_overrides

    flags = (("source", "camera.source"), ("capture_only", "camera.publish_image=true"),
             ("capture_only", "camera.perceive=false"), ("seed", "sim.world_seed"),
             ("jpeg", "camera.publish_jpeg"))
    args = argparse.Namespace(source="/dev/video2", capture_only=True, seed=0, jpeg=False)
    assert flag_overrides(args, flags) == ["camera.source=/dev/video2",
                                           "camera.publish_image=true", "camera.perceive=false",
                                           "sim.world_seed=0"]
    none = argparse.Namespace(source=None, capture_only=False, seed=None, jpeg=False)
    assert flag_overrides(none, flags) == []
    cfg = load_config(overrides=flag_overrides(args, flags), env={})
    assert (cfg.camera.source, cfg.camera.perceive, cfg.sim.world_seed) == ("/dev/video2",
                                                                           False, 0)
