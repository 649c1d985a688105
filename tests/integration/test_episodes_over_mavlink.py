"""Episode after episode with the sim playing the autopilot over MAVLink (foam up
--autopilot): the autopilot's clock runs on across resets (found by the soak: the second
episode's heartbeats and telemetry stalled for as long as the first had lasted), and
between episodes it heartbeats on (found by the next soak: idle for 5 s, the bridge lost it)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from foam_common import messages as m
from foam_common.bus import Bus
from foam_common.config import load_config
from foam_common.keys import SimKeys
from tests.conftest import free_port
from tests.integration.procs import wait_for

pytestmark = pytest.mark.integration


def test_a_second_episode_over_mavlink_flies_too(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    up = subprocess.Popen([str(Path(sys.executable).parent / "foam"), "up", "--autopilot",
                           "px4", "--world", "pole", "--listen", endpoint, "--run-dir",
                           str(tmp_path), "--log-level", "WARNING"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    results: list[m.EpisodeResult] = []
    links: list[str] = []
    try:
        time.sleep(3.0)
        with Bus.open(load_config(None, [f"zenoh.connect={endpoint}"]), "t") as bus:
            bus.subscribe(SimKeys.episode_result, m.EpisodeResult,
                          lambda r, t: results.append(r))
            control = bus.publisher(SimKeys.episode_control, lossless=True)
            bus.subscribe(bus.keys.link, m.LinkStatus, lambda s, t: links.append(s.reason))
            assert wait_for(lambda: len(results) >= 1, 90)
            time.sleep(6.0)  # idle longer than the bridge waits for a heartbeat (5 s)
            control.put(m.EpisodeControl(time.time_ns(), 2, "reset", "pole", 1, 4.5, 2.0))
            assert wait_for(lambda: len(results) >= 2, 90)
    finally:
        up.send_signal(2)
        up.wait(30)
    assert [r.outcome for r in results[:2]] == ["success", "success"]
    assert results[1].world_seed == 1 and results[1].time_s < 20
    assert "autopilot heartbeat lost" not in links
