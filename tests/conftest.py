"""Shared test fixtures: free loopback ports, the shared real data, an embedded router."""

from __future__ import annotations

import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present")
    return SHARED_DATA


@pytest.fixture
def router_endpoint() -> Iterator[str]:
    """An embedded Zenoh router (a Python session in router mode) on a free port."""
    from foam_common.bus import open_session, router_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = open_session(router_config([endpoint]))
    try:
        yield endpoint
    finally:
        session.close()
