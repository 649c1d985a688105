"""`foam perceive camera` over recorded images."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

FOAM = str(Path(sys.executable).parent / "foam")


def test_perceive_over_an_image_glob_in_natural_order(tmp_path):
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((300, 400)) * 255).astype(np.uint8), (0, 0), 1.5)
    for i in range(12):  # frame2 must come before frame10: the shift grows with the index
        cv2.imwrite(str(tmp_path / f"frame{i}.png"), base[20:260, 10 + 3 * i:330 + 3 * i])
    out = tmp_path / "out.json"
    r = subprocess.run([FOAM, "perceive", "camera", str(tmp_path / "frame*.png"), "--sectors",
                        "7", "--mode", "paper", "--json", str(out), "--plot",
                        str(tmp_path / "occ.png"), "--rotate", "180"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert data["sectors"] == 7 and data["mode"] == "paper" and len(data["frames"]) == 12
    f = data["frames"][-1]
    assert set(f) == {"index", "stamp_ns", "occupancy", "unknown", "features"}
    assert len(f["occupancy"]) == 7 and abs(sum(f["occupancy"]) - 1) < 1e-3
    assert (tmp_path / "occ.png").stat().st_size > 3000


def test_perceive_says_why_a_source_is_bad(tmp_path):
    r = subprocess.run([FOAM, "perceive", "camera", str(tmp_path / "nothing*.png")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "no image matches" in r.stderr


def test_image_globs_are_read_in_natural_order(tmp_path):
    from services.camera.sources import FileSource

    for i in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"frame{i}.png"), np.zeros((8, 8), np.uint8))
    names = [Path(p).name for p in FileSource(str(tmp_path / "frame*.png")).images]
    assert names == ["frame1.png", "frame2.png", "frame10.png"]


def test_perceive_with_a_speed_ranges_a_wall_ahead(tmp_path):
    # GIVEN footage of a textured wall 8 m ahead, the camera closing in at 4.5 m/s, 30 fps
    rng = np.random.default_rng(1)
    tex = cv2.resize((rng.random((250, 250)) * 255).astype(np.uint8), (2000, 2000),
                     interpolation=cv2.INTER_NEAREST)
    tex = cv2.GaussianBlur(tex, (0, 0), 2.0)  # 1 px = 1 cm, the wall spans +-10 m
    w, h, f = 320, 240, 160.0  # 90 deg
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    n = 24
    for i in range(n):
        z = 8.0 - 4.5 * i / 30
        mx = ((uu - (w - 1) / 2) / f * z * 100 + 1000).astype(np.float32)
        my = ((vv - (h - 1) / 2) / f * z * 100 + 1000).astype(np.float32)
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), cv2.remap(tex, mx, my, cv2.INTER_LINEAR))
    out, plot = tmp_path / "out.json", tmp_path / "occ.png"
    r = subprocess.run([FOAM, "perceive", "camera", str(tmp_path / "f*.png"), "--speed", "4.5",
                        "--fps", "30", "--json", str(out), "--plot", str(plot)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    last = json.loads(out.read_text())["frames"][-1]
    z_end = 8.0 - 4.5 * (n - 1) / 30
    # THEN the sectors ahead see the wall near its true distance, and the picture is drawn
    ahead = [x for x in last["nearest_range_m"][3:6] if x is not None]
    assert ahead and all(0.75 * z_end <= x <= 1.2 * z_end for x in ahead), ahead
    assert max(last["depth_confidence"]) > 0.2
    assert (tmp_path / "occ_depth.png").stat().st_size > 10000
