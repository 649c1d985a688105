"""Perception on a ground station: the vehicle's camera captures only, another process
(the ground station's foam-camera) perceives from the published images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from foam_common import messages as m
from foam_common.bus import Bus
from foam_common.config import load_config
from tests.integration.procs import Procs, wait_for

pytestmark = pytest.mark.integration


def test_capture_on_the_vehicle_perception_on_the_ground(router_endpoint, tmp_path):
    # GIVEN footage: a textured scene sliding left, 90 frames
    rng = np.random.default_rng(3)
    scene = (rng.random((240, 800)) * 255).astype(np.uint8)
    scene = cv2.GaussianBlur(scene, (0, 0), 1.5)
    for i in range(90):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), scene[:, 2 * i: 2 * i + 320])
    bus = Bus.open(load_config(overrides=[f"zenoh.connect={router_endpoint}"], env={}), "t")
    images: list[m.Image] = []
    occ: list[m.SectorOccupancy] = []
    bus.subscribe(bus.keys.image, m.Image, lambda x, t: images.append(x))
    bus.subscribe(bus.keys.camera_occupancy, m.SectorOccupancy, lambda x, t: occ.append(x))
    try:
        with Procs(router_endpoint, tmp_path) as procs:
            # WHEN the ground station perceives from the bus, the vehicle only captures
            procs.start("camera", "--source", "zenoh")
            assert wait_for(lambda: "camera running" in procs.log("camera"), 20)
            procs.procs["ground"] = procs.procs.pop("camera")
            procs.start("camera", "--source", str(tmp_path / "f*.png"), "--capture-only",
                        "--jpeg", "--set", "camera.publish_image_hz=30", "--set",
                        "camera.fps=15")
            # THEN JPEG images cross, and the occupancy comes from the ground station only
            assert wait_for(lambda: len(occ) >= 10, 30), procs.log("camera")
            assert images and all(i.encoding == "jpeg" for i in images)
            assert len(occ) <= len(images)  # one occupancy per image, none from the vehicle
            assert {o.stamp_ns for o in occ} <= {i.stamp_ns for i in images}
            assert any(sum(o.feature_count) > 0 for o in occ)
    finally:
        bus.close()
