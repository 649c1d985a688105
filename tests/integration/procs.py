"""Helpers to run the real services as processes against an embedded router."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path

from foam_common.manifests import console_script


class Procs:
    """Started processes, stopped (SIGTERM, then SIGKILL) on exit."""

    def __init__(self, endpoint: str, log_dir: Path, overrides: Sequence[str] = ()) -> None:
        self.endpoint, self.log_dir = endpoint, log_dir
        self.overrides = list(overrides)
        self.procs: dict[str, subprocess.Popen] = {}

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env.update({"FOAM_ZENOH_MODE": "client", "FOAM_ZENOH_CONNECT": self.endpoint,
                    "PYTHONUNBUFFERED": "1"})
        return env

    def start(self, name: str, *extra: str, vehicle_id: str | None = None) -> subprocess.Popen:
        """``name`` (a service), for ``vehicle_id`` when given: then known as name-vid."""
        sets = [a for o in self.overrides for a in ("--set", o)]
        label = f"{name}-{vehicle_id}" if vehicle_id else name
        env = self.env() | ({"FOAM_VEHICLE_ID": vehicle_id} if vehicle_id else {})
        log = open(self.log_dir / f"{label}.log", "ab")  # noqa: SIM115
        p = subprocess.Popen([*console_script(name), *sets, *extra], env=env, stdout=log,
                             stderr=subprocess.STDOUT)
        self.procs[label] = p
        return p

    def stop(self, name: str, sig: int = signal.SIGTERM) -> int:
        p = self.procs.pop(name)
        p.send_signal(sig)
        try:
            return p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            return p.wait()

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text(errors="replace")

    def __enter__(self) -> Procs:
        return self

    def __exit__(self, *exc: object) -> None:
        for name in list(self.procs):
            self.stop(name)


def run_sim(procs: Procs, world: str, seed: int, out: Path, *extra: str,
            timeout_s: float = 240.0) -> dict:
    p = procs.start("sim", "--world", world, "--seed", str(seed), "--exit-after",
                    "--result-json", str(out), *extra)
    try:
        p.wait(timeout_s)
    finally:
        procs.procs.pop("sim", None)
        if p.poll() is None:
            p.kill()
    assert out.exists(), procs.log("sim")[-3000:]
    return json.loads(out.read_text())


def wait_for(pred, timeout_s: float = 10.0, period_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(period_s)
    return bool(pred())
