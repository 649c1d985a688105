"""Camera sources: what counts as a device, and clear errors where a source cannot work."""

from __future__ import annotations

import pytest

from services.camera import sources


@pytest.mark.parametrize("spec, device", [
    ("0", True), ("/dev/video2", True), ("gst:v4l2src ! videoconvert ! appsink", True),
    ("clip.mp4", False), ("frames/*.png", False), ("zenoh", False)])
def test_what_is_a_device(spec, device):
    assert sources.is_device(spec) is device


def test_a_pipeline_without_gstreamer_says_why(monkeypatch):
    monkeypatch.setattr(sources, "has_gstreamer", lambda: False)
    with pytest.raises(sources.SourceError, match="GStreamer"):
        sources.DeviceSource("gst:videotestsrc ! appsink", 320, 240, 30).open()


def test_a_missing_device_says_so():
    with pytest.raises(sources.SourceError, match="cannot open"):
        sources.DeviceSource("/dev/video97", 320, 240, 30).open()
