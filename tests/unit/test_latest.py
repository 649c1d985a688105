"""The newest value on a key and how old it is, whatever the wall clock does."""

from __future__ import annotations

import time

from foam_common.bus import Latest


def test_age_is_monotonic_so_a_wall_clock_step_changes_nothing():
    slot: Latest[str] = Latest()
    assert slot.age_s == float("inf")  # nothing yet: as stale as can be
    # the wall clock stepped 10 s back (NTP) just before the value arrived: a wall-clock age
    # would be negative and a stale command would stream on as "fresh" for 10 s
    slot.put("command", arrived_ns=time.time_ns() - 10_000_000_000)
    time.sleep(0.05)
    assert 0.04 <= slot.age_s < 5.0
    assert slot.arrived_ns < time.time_ns() - 9_000_000_000  # the wall stamp is kept as given


def test_a_stepped_clock_follows_its_offset_file(tmp_path):
    from foam_common import runtime

    offset = tmp_path / "offset-s"
    clock = runtime._SteppedClock(str(offset))
    assert abs(clock() - time.time_ns()) < 50_000_000  # no file yet: no step
    offset.write_text("-5\n")
    clock._next_read = 0.0  # as 10 ms later
    assert abs(clock() - (time.time_ns() - 5_000_000_000)) < 50_000_000
    offset.write_text("not a number")  # unreadable: no step
    clock._next_read = 0.0
    assert abs(clock() - time.time_ns()) < 50_000_000
