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
