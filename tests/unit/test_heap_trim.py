"""The services' C heap is handed back to the system once a minute, not on every tick."""

from __future__ import annotations

import ctypes

import pytest

from foam_common import runtime
from foam_common.runtime import TRIM_EVERY_S, HeapTrim


def test_the_heap_is_trimmed_once_per_period(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [1000.0]
    monkeypatch.setattr(runtime.time, "monotonic", lambda: clock[0])
    trim = HeapTrim()
    calls: list[int] = []
    trim._trim = lambda pad: calls.append(pad) or 1
    for _ in range(3 * 600 + 10):  # three periods (and a second) of ticks every 0.1 s
        trim.maybe()
        clock[0] += TRIM_EVERY_S / 600
    assert calls == [0, 0, 0]


def test_glibc_s_trim_is_the_one_found_here() -> None:
    try:
        glibc = hasattr(ctypes.CDLL("libc.so.6"), "malloc_trim")
    except OSError:
        glibc = False
    if not glibc:
        pytest.skip("not glibc")
    trim = HeapTrim()
    assert trim._trim is not None
    trim._next = 0.0
    trim.maybe()  # hands back what it can; the process goes on
    assert trim._next > 0.0
