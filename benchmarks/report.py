"""What every benchmark does with its figures: add the machine, print, write JSON."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path


def report(figures: dict, json_path: str | None, machine: str = "") -> None:
    figures["machine"] = machine or f"{platform.machine()}, {os.cpu_count()} cores"
    print(json.dumps(figures, indent=2))
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(figures, indent=2))
