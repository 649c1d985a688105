"""pymavlink, loaded for MAVLink 2 (OBSTACLE_DISTANCE and signing exist only in v2).

pymavlink picks its protocol version from MAVLINK20 when it is first imported, so every
user imports ``mavutil`` from here.
"""

import os

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil

__all__ = ["mavutil"]
