"""What every benchmark does with its figures: add the machine, print, write JSON."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

import numpy as np


def percentile(xs: list[float], q: float) -> float:
    """The q-th percentile, to 3 decimals; NaN for no samples."""
    return round(float(np.percentile(xs, q)), 3) if xs else float("nan")


def report(figures: dict, json_path: str | None, machine: str = "") -> None:
    figures["machine"] = machine or f"{platform.machine()}, {os.cpu_count()} cores"
    print(json.dumps(figures, indent=2))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(figures, indent=2))
