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
