"""Contract tests of the wire format: round trips, validation, real msgpack encodings."""

from __future__ import annotations

import contextlib
import json
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from foam_common import messages as m
from foam_common.codec import MAX_PAYLOAD_BYTES, DecodeError, decode, encode

SAMPLES = [
    m.Image(1, 2, 4, 2, "mono8", bytes(range(8)), math.pi / 2),
    m.LidarScan(3, 4, -math.pi, 0.5, 40.0, np.array([1.0, 0.0, np.inf, np.nan], np.float32)),
    m.SectorOccupancy(5, 6, "camera", math.pi / 2, (0.25, 0.5, 0.25), (False, True, False),
                      (3, 0, 4), (math.inf,) * 3, (math.inf,) * 3),
    m.SectorOccupancy(5, 6, "lidar", math.pi / 2, (0.0, 1.0, 0.0), (False,) * 3, (0,) * 3,
                      (math.inf, 2.5, 9.0), (math.inf, 1.0, 3.0)),
    m.VehicleState(7, 8, (1.0, -2.0, 2.0), (4.5, 0.1, 0.0), 0.01, -0.05, 1.2, 0.3, True,
                   "OFFBOARD"),
    m.VelocityCommand(9, 10, 8, 4.5, 0.3, 0.3, 2.0, False),
    m.PlannerDecision(11, 12, 10, (0.1, 0.8, 0.1), (False, True, False), 0, 1, "avoid", "fused",
                      4.5, 12.0, "avoiding", True),
    m.Goal(13, 14, (40.0, 0.0, 2.0), 4.5, 1.0, None),
    m.Goal(13, 14, (40.0, 0.0, 2.0), 4.5, 1.0, (0.0, 0.0, 2.0)),
    m.LinkStatus(14, 15, "streaming", "px4", "OFFBOARD", True, "ok"),
    m.SimClock(15, 16, 17, 2.5),
    m.LockstepTick(24, 25, 20, -1, 5.0),
    m.EpisodeControl(18, 19, "reset", "forest", 3, 7.0, 2.0),
    m.WorldGeometry(22, 23, "glass", 1, (40.0, 0.0, 2.0), np.array([1, 2, 0.3, 8], np.float32),
                    np.zeros(0, np.float32), np.array([5, 1, 2, 0.1, 3, 0.5, 1], np.float32)),
    m.EpisodeResult(20, 21, "pole", 0, "collision", 5.2, 21.0, 1.05, 0.3, 1.1, -0.1,
                    (21.0, 1.0, 2.0), "cylinder 43", 1.2, 3.4),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda x: type(x).__name__)
def test_round_trip_gives_an_equal_message(msg):
    # GIVEN a valid message WHEN encoded and decoded THEN it comes back equal, same type
    out = decode(encode(msg))
    assert type(out) is type(msg)
    assert out == msg


def test_every_message_type_has_a_round_trip_sample():
    assert {type(s).__name__ for s in SAMPLES} == set(m.MESSAGE_TYPES)


def _payload(msg, **replace) -> bytes:
    d = msgpack.unpackb(encode(msg), raw=False)
    for k, v in replace.items():
        if v is KeyError:
            del d[k]
        else:
            d[k] = v
    return msgpack.packb(d, use_bin_type=True)


STATE = SAMPLES[4]
LIDAR_OCC = SAMPLES[3]


@pytest.mark.parametrize("replace, field", [
    ({"seq": "7"}, "VehicleState.seq: expected an integer"),
    ({"seq": 1.5}, "VehicleState.seq: expected an integer"),
    ({"armed": 1}, "VehicleState.armed: expected a bool"),
    ({"yaw_rad": KeyError}, "VehicleState.yaw_rad: missing"),
    ({"yaw_rad": float("nan")}, "VehicleState.yaw_rad: not finite"),
    ({"yaw_rad": float("inf")}, "VehicleState.yaw_rad: not finite"),
    ({"position_enu_m": [1.0, 2.0]}, "VehicleState.position_enu_m: length 2, expected 3"),
    ({"position_enu_m": [1.0, float("nan"), 2.0]}, "VehicleState.position_enu_m[1]"),
    ({"velocity_enu_m_s": [1e9, 0.0, 0.0]}, "outside"),
    ({"stamp_ns": -1}, "VehicleState.stamp_ns: -1 outside"),
    ({"mode": b"OFFBOARD"}, "VehicleState.mode: expected a string"),
    ({"v": 2}, "envelope.v: unknown version 2"),
    ({"type": "Nope"}, "envelope.type: unknown message type"),
])
def test_bad_fields_raise_one_error_naming_the_field(replace, field):
    with pytest.raises(DecodeError, match=field.replace("[", r"\[").replace("]", r"\]")):
        decode(_payload(STATE, **replace))


def test_vector_lengths_must_agree_with_the_occupancy():
    with pytest.raises(DecodeError, match=r"SectorOccupancy.unknown: length 2, expected 3"):
        decode(_payload(LIDAR_OCC, unknown=[False, False]))


def test_occupancy_out_of_range_is_rejected():
    with pytest.raises(DecodeError, match=r"occupancy\[1\]: 1.5 outside"):
        decode(_payload(LIDAR_OCC, occupancy=[0.0, 1.5, 0.0]))


def test_nearest_range_may_be_infinite_but_not_nan():
    ok = decode(_payload(LIDAR_OCC, nearest_range_m=[math.inf, 1.0, 2.0]))
    assert ok.nearest_range_m[0] == math.inf
    with pytest.raises(DecodeError, match="nearest_range_m"):
        decode(_payload(LIDAR_OCC, nearest_range_m=[math.nan, 1.0, 2.0]))
    with pytest.raises(DecodeError, match="nearest_range_m"):
        decode(_payload(LIDAR_OCC, nearest_range_m=[-math.inf, 1.0, 2.0]))


def test_expected_type_is_enforced():
    with pytest.raises(DecodeError, match="expected Goal"):
        decode(encode(STATE), m.Goal)


def test_image_size_must_match_its_data():
    img = SAMPLES[0]
    with pytest.raises(DecodeError, match="mono8 needs 8 bytes"):
        decode(_payload(img, data=b"\x00" * 7))


def test_lidar_array_must_be_whole_float32_values():
    scan = SAMPLES[1]
    with pytest.raises(DecodeError, match="whole number of float32"):
        decode(_payload(scan, ranges_m=b"\x00" * 7))


def test_truncated_and_oversized_payloads_are_rejected():
    good = encode(STATE)
    for cut in (1, len(good) // 2, len(good) - 1):
        with pytest.raises(DecodeError, match="not a msgpack message"):
            decode(good[:cut])
    with pytest.raises(DecodeError, match="more than"):
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1))


def test_encoder_refuses_invalid_messages():
    bad = m.VelocityCommand(1, 1, 1, float("nan"), 0.0, 0.0, 2.0, False)
    with pytest.raises(DecodeError, match="speed_m_s: not finite"):
        encode(bad)


def test_numpy_scalars_are_accepted_when_encoding():
    occ = m.SectorOccupancy(1, 1, "lidar", 1.0, (np.float64(1.0),), (np.bool_(False),),
                            (np.int64(0),), (np.inf,), (np.inf,))
    assert decode(encode(occ)).occupancy == (1.0,)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_only_ever_raise_decode_error(data):
    with contextlib.suppress(DecodeError):
        decode(data)


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.text(max_size=8), st.one_of(st.none(), st.booleans(),
                                                      st.integers(-2**63, 2**64 - 1),
                                                      st.floats(), st.text(max_size=4),
                                                      st.binary(max_size=4)), max_size=8))
def test_random_maps_only_ever_raise_decode_error(d):
    d.setdefault("v", 1)
    d.setdefault("type", "VehicleState")
    with contextlib.suppress(DecodeError):
        decode(msgpack.packb(d, use_bin_type=True))


# ------------------------------------------------ against msgpack-test-suite.json


def _raw_map(msg, field: str, raw_value: bytes) -> bytes:
    """The message's envelope with one field's value replaced by raw msgpack bytes."""
    d = msgpack.unpackb(encode(msg), raw=False)
    out = bytes([0x80 | len(d)])
    for k, v in d.items():
        out += msgpack.packb(k) + (raw_value if k == field else msgpack.packb(v,
                                                                              use_bin_type=True))
    return out


def _suite(shared_data):
    return json.loads((shared_data / "msgpack-test-suite.json").read_text())


def _hex(h: str) -> bytes:
    return bytes.fromhex(h.replace("-", ""))


def test_every_integer_width_decodes_in_an_integer_field(shared_data):
    suite = _suite(shared_data)
    cases = suite["20.number-positive.yaml"] + suite["23.number-bignum.yaml"]
    checked = 0
    for case in cases:
        n = int(case["bignum"]) if "bignum" in case else case["number"]
        if not isinstance(n, int) or n < 0 or n >= 2**63:
            continue
        for enc in case["msgpack"]:
            raw = _hex(enc)
            if raw[0] in (0xCA, 0xCB):  # a float on the wire is not an integer
                with pytest.raises(DecodeError, match="expected an integer"):
                    decode(_raw_map(STATE, "seq", raw))
                continue
            assert decode(_raw_map(STATE, "seq", raw)).seq == n
            checked += 1
    assert checked > 20


def test_every_number_width_decodes_in_a_float_field(shared_data):
    suite = _suite(shared_data)
    checked = 0
    for name in ("20.number-positive.yaml", "21.number-negative.yaml", "22.number-float.yaml"):
        for case in suite[name]:
            n = case["number"]
            if abs(n) > math.pi:  # VehicleState.roll_rad is bounded to [-pi, pi]
                continue
            for enc in case["msgpack"]:
                assert decode(_raw_map(STATE, "roll_rad", _hex(enc))).roll_rad == float(n)
                checked += 1
    assert checked > 20


def test_bin_and_str_are_not_interchangeable(shared_data):
    suite = _suite(shared_data)
    img = m.Image(1, 1, 1, 1, "mono8", b"\x00", 1.0)
    for case in suite["12.binary.yaml"]:
        want = _hex(case["binary"]) if case["binary"] else b""
        for enc in case["msgpack"]:
            raw = _hex(enc)
            if len(want) == 1:
                assert decode(_raw_map(img, "data", raw)).data == want
            with pytest.raises(DecodeError, match="VehicleState.mode: expected a string"):
                decode(_raw_map(STATE, "mode", raw))
    for name in ("30.string-ascii.yaml", "31.string-utf8.yaml", "32.string-emoji.yaml"):
        for case in suite[name]:
            for enc in case["msgpack"]:
                raw = _hex(enc)
                assert decode(_raw_map(STATE, "mode", raw)).mode == case["string"]
                with pytest.raises(DecodeError, match="Image.data: expected bin"):
                    decode(_raw_map(img, "data", raw))


def test_encoder_uses_the_shortest_integer_encoding(shared_data):
    for case in _suite(shared_data)["20.number-positive.yaml"]:
        n = case["number"]
        if isinstance(n, int) and 0 <= n < 2**63:
            raw = msgpack.unpackb(encode(m.SimClock(0, n, 0, 1.0)), raw=False)
            assert raw["seq"] == n
            assert msgpack.packb(n) == _hex(case["msgpack"][0])


@pytest.mark.parametrize("version", [1.0, True, "1", None, 2])
def test_only_the_integer_wire_version_is_read(version):
    # found by benchmarks/reliability.py fuzz: 1.0 == 1 in Python, and was read as version 1
    env = msgpack.unpackb(encode(m.Goal(1, 1, (1.0, 2.0, 2.0), 3.0, 1.0, None)))
    env["v"] = version
    with pytest.raises(DecodeError, match="envelope.v"):
        decode(msgpack.packb(env))
