"""The RPLIDAR protocol against the published packet layouts, and the driver through a pty."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from services.lidar import rplidar as rp
from tests.rplidar_device import FakeRplidar


def test_request_checksums_match_the_protocol_document() -> None:
    # the protocol document's examples: STOP, SCAN, and EXPRESS_SCAN with its 5-byte payload
    assert rp.request(rp.CMD_STOP) == bytes.fromhex("a525")
    assert rp.request(rp.CMD_SCAN) == bytes.fromhex("a520")
    assert rp.request(0x82, bytes(5)) == bytes.fromhex("a582050000000000" "22")
    pwm = rp.request(rp.CMD_SET_MOTOR_PWM, (660).to_bytes(2, "little"))
    assert pwm[:4] == bytes.fromhex("a5f00294") and pwm[-1] == 0xA5 ^ 0xF0 ^ 0x02 ^ 0x94 ^ 0x02


def test_scan_descriptor_is_the_documented_one() -> None:
    raw = rp.descriptor(5, 1, rp.TYPE_SCAN)
    assert raw == bytes.fromhex("a55a0500004081")
    assert rp.parse_descriptor(raw) == (5, 1, 0x81)
    assert rp.parse_descriptor(bytes.fromhex("a55a1400000004")) == (20, 0, 0x04)
    with pytest.raises(rp.RplidarError, match="descriptor"):
        rp.parse_descriptor(bytes.fromhex("a55b0500004081"))


def test_sample_bits() -> None:
    raw = rp.encode_sample(90.0, 1234.5, 15, start=True)
    assert raw[0] == (15 << 2) | 0b01  # quality, !S = 0, S = 1
    assert raw[1] & 1 == 1  # the check bit
    assert ((raw[1] >> 1) | (raw[2] << 7)) == 90 * 64
    assert int.from_bytes(raw[3:5], "little") == 4938
    assert rp.encode_sample(90.0, 0, 15, start=False)[0] & 0b11 == 0b10


def _turns(*angles_ranges: list[tuple[float, float]]) -> bytes:
    out = b""
    for turn in angles_ranges:
        for k, (a, r) in enumerate(turn):
            out += rp.encode_sample(a, r * 1000, 40, k == 0)
    return out


def test_parser_assembles_turns_across_arbitrary_chunks() -> None:
    turn = [(float(a), 2.0 + a / 360) for a in range(0, 360, 10)]
    stream = _turns(turn, turn, turn[:1])  # the third turn's first sample closes the second
    for chunk in (1, 3, 7, 64):
        p = rp.ScanParser()
        turns = [t for i in range(0, len(stream), chunk) for t in p.feed(stream[i:i + chunk])]
        assert len(turns) == 2 and p.resyncs == 0
        assert [a for a, _ in turns[0]] == [a for a, _ in turn]
        assert turns[1][5][1] == pytest.approx(turn[5][1], abs=0.00025)  # q2: 0.25 mm


def test_parser_resynchronises_after_garbage_and_truncation() -> None:
    turn = [(float(a), 3.0) for a in range(0, 360, 5)]
    good = _turns(turn)
    # a truncated sample (3 of 5 bytes) and line noise in the middle of the second turn
    broken = good[:40] + good[40:43] + bytes([0xFF, 0x00, 0xA5, 0x5A, 0x13]) + good[45:]
    p = rp.ScanParser()
    turns = p.feed(good + broken + good[:5])
    assert len(turns) == 2
    assert len(turns[0]) == len(turn)
    assert p.resyncs > 0
    # the damaged turn loses only the samples the damage touched; the one whose header
    # survived reads a wrong distance (the standard scan has no checksum to catch it)
    assert len(turn) - 3 <= len(turns[1]) <= len(turn)
    wrong = [(a, r) for a, r in turns[1] if r != pytest.approx(3.0, abs=0.001)]
    assert [a for a, _ in wrong] in ([], [40.0])


def test_parser_ignores_zero_distances_and_the_partial_first_turn() -> None:
    p = rp.ScanParser()
    partial = b"".join(rp.encode_sample(a, 1000, 40, False) for a in (350.0, 355.0))
    turn = [(float(a), 0.0 if a == 10 else 1.0) for a in range(0, 360, 5)]
    turns = p.feed(partial + _turns(turn, turn[:1]))
    assert len(turns) == 1 and [a for a, _ in turns[0]] == [a for a, r in turn if r]


def test_turn_to_ranges_is_counter_clockwise_flu() -> None:
    # the device's angles run clockwise: 90 deg on the device is the right side, -90 in FLU
    angle_min, inc, ranges = rp.turn_to_ranges([(0.0, 1.0), (90.0, 2.0), (90.2, 1.5)])
    assert angle_min == 0.0 and inc == pytest.approx(2 * math.pi / rp.TURN_BINS)
    assert ranges[0] == 1.0
    right = round((2 * math.pi - math.pi / 2) / inc)
    assert ranges[right] == 1.5  # nearest return in the beam wins
    assert np.isinf(ranges).sum() == rp.TURN_BINS - 2
    _, _, mounted = rp.turn_to_ranges([(0.0, 1.0)], mount_yaw_deg=90.0)  # device 0 deg = left
    assert mounted[round((math.pi / 2) / inc)] == 1.0


# ---------------------------------------------------------------- through a pty


@pytest.fixture
def device(tmp_path: Path):
    dev = FakeRplidar(tmp_path / "rplidar", obstacle_deg=0.0, obstacle_m=1.5, wall_m=5.0)
    yield dev
    dev.close()


def _poll_turns(lidar: rp.ReconnectingRplidar, n: int, timeout_s: float = 10.0) -> list:
    out: list = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += lidar.poll()
    return out


def test_driver_identifies_and_streams_through_pyserial(device: FakeRplidar) -> None:
    lidar = rp.ReconnectingRplidar(str(device.link), 256000)
    try:
        turns = _poll_turns(lidar, 3)
        assert len(turns) >= 3
        assert lidar.info is not None and lidar.info.name == "S1"
        assert lidar.info.firmware == "1.29" and lidar.info.range_max_m == 40.0
        _, inc, ranges = rp.turn_to_ranges(turns[-1])
        assert ranges[0] == pytest.approx(1.5, abs=0.01)  # the obstacle on the nose
        assert ranges[round(math.pi / inc)] == pytest.approx(5.0, abs=0.01)
        assert device.requests[:3] == [rp.CMD_STOP, rp.CMD_GET_INFO, rp.CMD_GET_HEALTH]
        assert rp.CMD_SCAN in device.requests
    finally:
        lidar.close()
    assert device.requests[-1] == rp.CMD_STOP  # closing stops the scan


def test_health_error_resets_the_device_once(tmp_path: Path) -> None:
    dev = FakeRplidar(tmp_path / "rplidar", health=2)
    lidar = rp.ReconnectingRplidar(str(dev.link), 256000)
    try:
        assert len(_poll_turns(lidar, 1)) == 1
        assert rp.CMD_RESET in dev.requests
    finally:
        lidar.close()
        dev.close()


def test_noise_on_the_line_costs_samples_not_the_stream(device: FakeRplidar) -> None:
    device.garbage_every_turn = bytes([0x00, 0xFF, 0xA5, 0x5A, 0x13, 0x37])
    lidar = rp.ReconnectingRplidar(str(device.link), 256000)
    try:
        turns = _poll_turns(lidar, 4)
        device.truncate_next = True
        turns += _poll_turns(lidar, 3)
        assert len(turns) >= 6
        assert lidar.counters["resync_bytes"] > 0
        assert all(len(t) >= device.samples_per_turn - 3 for t in turns[1:])
        assert lidar.counters["opened"] == 1
    finally:
        lidar.close()


def test_a_vanished_port_is_reopened_with_backoff(device: FakeRplidar) -> None:
    lidar = rp.ReconnectingRplidar(str(device.link), 256000, silence_s=1.0)
    try:
        assert _poll_turns(lidar, 2)
        device.vanish()
        deadline = time.monotonic() + 5
        while lidar.driver is not None and time.monotonic() < deadline:
            lidar.poll()
        assert lidar.driver is None and lidar.last_error  # noticed, never raised
        for _ in range(5):
            lidar.poll()  # the path is gone: attempts fail quietly, with backoff
        assert lidar.driver is None
        device.open()  # plugged in again: a new pty behind the same path
        assert _poll_turns(lidar, 2, timeout_s=15)
        assert lidar.counters["opened"] == 2
    finally:
        lidar.close()


def test_a_baud_rate_the_port_refuses_is_a_driver_error_not_a_crash(monkeypatch) -> None:
    # pyserial raises ValueError when the kernel refuses a custom rate (the S1's 256000
    # needs termios2; an emulated arm64 machine has none): the service's reopen loop and
    # foam doctor only catch the driver's own error
    import serial

    def refuse(*_a: object, **_k: object) -> None:
        raise ValueError("Failed to set custom baud rate (256000): [Errno 38] Function not "
                         "implemented")

    monkeypatch.setattr(serial, "Serial", refuse)
    with pytest.raises(rp.RplidarError, match=r"cannot open /dev/rplidar at 256000 baud: "):
        rp.open_serial("/dev/rplidar", 256000)
