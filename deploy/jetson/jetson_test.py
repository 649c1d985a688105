"""``make jetson-test``: boot the systemd units on an emulated arm64 machine and check them.

What a user does on a Jetson, on this machine's Debian packages (needs root):

1. installs what is missing (debootstrap, qemu-user-static, binfmt-support,
   systemd-container), mounts binfmt_misc and enables qemu-aarch64;
2. makes a Debian bookworm root for arm64 with debootstrap (kept in runs/jetson/ and
   reused), copies it for this run and puts the repository in it;
3. boots it with systemd as PID 1 (``systemd-nspawn --boot``, the host's network) and
   runs ``deploy/jetson/install.sh`` inside, twice: the second run must change nothing;
4. edits /etc/foam/foam.toml as a user would: a video file as the camera, a pty speaking
   the RPLIDAR protocol at /dev/rplidar (``tests/rplidar_device.py``), the MAVLink link
   to the sim autopilot that runs outside on its own router;
5. ``systemctl enable --now foam.target`` and checks each unit: active and healthy in
   ``foam status`` from outside over the network; a service frozen with SIGSTOP is
   restarted by the watchdog; a killed one by ``Restart=`` while the others stay up; the
   journal holds each service's lines; without /dev/rplidar the lidar service says
   "device lost" and retries with its own back-off while the rest runs, and streams again
   when the device is back; ``systemctl stop foam.target`` stops everything cleanly;
   ``foam doctor`` runs inside.

Figures (install time, wheel or build per dependency, restart times, RSS per service) go
to runs/jetson/jetson-test.json and the console. Everything it starts it stops by pid.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from arm64_machine import BASE, WORK, Machine, base_rootfs, ensure_tools, fresh_machine, log, run

SERVICES = ("camera", "lidar", "planner", "mavlink")
UNITS = ("foam-router", *(f"foam@{s}" for s in SERVICES))
SIM_ENDPOINT = "tcp/127.0.0.1:7460"  # the host's own router: the machine's takes 7447
VIDEO_S, VIDEO_FPS = 1200, 10


# ---------------------------------------------------------------- the install


PIP_ENV = {"PIP_CERT": "/etc/ssl/certs/ca-certificates.crt",
           "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_DEFAULT_TIMEOUT": "180"}


def install(m: Machine, report: str) -> tuple[float, subprocess.CompletedProcess]:
    t0 = time.monotonic()
    out = m.sh("/root/foam/deploy/jetson/install.sh", timeout=5400,
               env={**PIP_ENV, "PIP_ARGS": f"--report {report}"})
    return time.monotonic() - t0, out


def installed_state(m: Machine) -> str:
    """What install.sh puts on the system, less the bytecode: equal runs, equal text."""
    return m.sh("id foam; /opt/foam/venv/bin/python -m pip freeze --exclude-editable; "
                "cd / && find etc/foam etc/systemd/system/foam* etc/udev/rules.d/99-foam.rules "
                "opt/foam -path '*__pycache__*' -prune -o -type f -print0 | sort -z | "
                "xargs -0 sha256sum; stat -c '%U:%G %a %n' etc/foam").stdout


def wheels(m: Machine, report: str) -> dict[str, str]:
    """Per installed distribution: wheel (aarch64, or any) or built from source."""
    data = json.loads(m.sh(f"cat {report}").stdout)
    kinds = {}
    for item in data.get("install", []):
        url = item.get("download_info", {}).get("url", "")
        name = item["metadata"]["name"]
        if url.startswith("file://"):
            kinds[name] = "the repository (built)"
        elif url.endswith(".whl"):
            tag = url.rsplit("-", 1)[-1].removesuffix(".whl")
            kinds[name] = f"wheel ({tag})"
        else:
            kinds[name] = "built from source"
    return kinds


# ---------------------------------------------------------------- the vehicle's world


def make_video(path: Path) -> None:
    """A textured scene sliding past: corners for the tracker, VIDEO_S seconds long."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur((rng.random((240, 2400)) * 255).astype(np.uint8), (5, 5), 0)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), VIDEO_FPS, (320, 240),
                        False)
    for i in range(VIDEO_S * VIDEO_FPS):
        x = (i * 3) % (2400 - 320)
        w.write(np.ascontiguousarray(texture[:, x:x + 320]))
    w.release()


def configure(m: Machine, video: Path) -> None:
    """/etc/foam/foam.toml as a user edits it for this bench."""
    shutil.copy(video, m.root / "var/lib/camera.avi")
    toml = (m.root / "etc/foam/foam.toml").read_text()
    for old, new in ((r'source = "/dev/video0"', 'source = "/var/lib/camera.avi"'),
                     (r'resolution = "640x480"', 'resolution = "320x240"'),
                     (r"fps = 30.0", f"fps = {VIDEO_FPS:.1f}"),
                     (r'connection = "/dev/ttyTHS1"', 'connection = "udpin:0.0.0.0:14550"'),
                     # qemu-user has no termios2 ioctl, which the S1's custom 256000 baud
                     # needs (pyserial: "Function not implemented"); a standard rate here
                     ("baud = 256000", "baud = 115200")):
        if old not in toml:
            raise SystemExit(f"jetson-test: {old!r} is no longer in deploy/config/vehicle.toml")
        toml = toml.replace(old, new, 1)
    (m.root / "etc/foam/foam.toml").write_text(toml)
    m.sh("chmod 0644 /var/lib/camera.avi")


FAKE_LIDAR = """
import sys, time, os
sys.path.insert(0, "/root/foam")
from pathlib import Path
from tests.rplidar_device import FakeRplidar
d = FakeRplidar(Path("/dev/rplidar"))
d.open()
os.chmod(os.readlink("/dev/rplidar"), 0o666)
Path("/run/rplidar_fake.pid").write_text(str(os.getpid()))
print("rplidar on", os.readlink("/dev/rplidar"), flush=True)
while True:
    time.sleep(1)
"""


class HostSide:
    """The sim autopilot outside the machine, on its own router: started and stopped by pid."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self) -> None:
        foam = Path(sys.executable).parent / "foam"
        out = open(WORK / "host.log", "ab")  # noqa: SIM115
        self.procs.append(subprocess.Popen([str(foam), "router", "--listen", SIM_ENDPOINT],
                                           stdout=out, stderr=subprocess.STDOUT))
        time.sleep(2)
        self.procs.append(subprocess.Popen(
            [str(foam), "sim", "--world", "pole", "--connect", SIM_ENDPOINT,
             "--set", "sim.autopilot=px4", "--set", "sim.lockstep=false",
             "--set", "sim.t_max_s=36000", "--set", "sim.mavlink=udpout:127.0.0.1:14550"],
            stdout=out, stderr=subprocess.STDOUT))

    def stop(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        log(f"host sim and router stopped (pids {', '.join(str(p.pid) for p in self.procs)})")


# ---------------------------------------------------------------- checks


def units_show(m: Machine, units: tuple[str, ...] = UNITS) -> dict[str, dict[str, str]]:
    """The units' states in one ``systemctl show`` (one nsenter: slow under emulation)."""
    out = m.sh(f"systemctl show {' '.join(units)} -p Id,ActiveState,SubState,MainPID,"
               "NRestarts,Result,ExecMainStatus,ExecMainCode", check=False).stdout
    shown = {}
    for block in out.strip().split("\n\n"):
        props = dict(line.split("=", 1) for line in block.splitlines() if "=" in line)
        shown[props.get("Id", "").removesuffix(".service")] = props
    return {u: shown.get(u, {}) for u in units}


def unit_show(m: Machine, unit: str) -> dict[str, str]:
    return units_show(m, (unit,))[unit]


def wait_units(m: Machine, units: tuple[str, ...], state: str, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if all(s.get("ActiveState") == state for s in units_show(m, units).values()):
            return True
        time.sleep(1)
    return False


def status_from_outside(timeout_s: float = 5.0) -> dict[str, dict]:
    foam = Path(sys.executable).parent / "foam"
    out = run(str(foam), "status", "--json", "--timeout", str(timeout_s), "--connect",
              "tcp/127.0.0.1:7447", check=False)
    services = {}
    for line in out.stdout.splitlines():
        try:
            s = json.loads(line)
        except ValueError:
            continue
        services[s.get("service", "?")] = s
    return services


class Checks:
    def __init__(self) -> None:
        self.results: list[dict] = []

    def record(self, name: str, ok: bool, detail: str) -> None:
        self.results.append({"check": name, "ok": ok, "detail": detail})
        log(f"{'PASS' if ok else 'FAIL'} {name}: {detail}")


def restart_after(m: Machine, unit: str, sig: str, timeout_s: float) -> tuple[bool, float, str]:
    """Send ``sig`` to the unit's main process; seconds until it is active with a new pid."""
    before = unit_show(m, unit)
    pid = before.get("MainPID", "0")
    t0 = time.monotonic()
    m.sh(f"kill -{sig} {pid}")
    end = t0 + timeout_s
    while time.monotonic() < end:
        now = unit_show(m, unit)
        if now.get("ActiveState") == "active" and now.get("MainPID") not in ("0", pid):
            return True, time.monotonic() - t0, now.get("NRestarts", "?")
        time.sleep(0.5)
    return False, time.monotonic() - t0, unit_show(m, unit).get("NRestarts", "?")


def rss_mb(m: Machine) -> dict[str, float]:
    out = m.sh("ps -u foam -o rss=,args=", check=False).stdout
    rss = {}
    for line in out.splitlines():
        kb, _, args = line.strip().partition(" ")
        match = re.search(r"foam-(\w+)", args)
        if match and kb.isdigit():
            rss[match.group(1)] = round(int(kb) / 1024, 1)
    return rss


def run_checks(m: Machine, checks: Checks, figures: dict) -> None:
    t0 = time.monotonic()
    m.sh("systemctl enable --now foam.target")
    ok = wait_units(m, UNITS, "active", 600)
    figures["start_s"] = round(time.monotonic() - t0, 1)
    checks.record("units active", ok, f"{', '.join(UNITS)} active after "
                  f"{figures['start_s']} s" if ok else
                  ", ".join(f"{u} {s.get('ActiveState')}" for u, s in units_show(m).items()))
    time.sleep(15)
    live = status_from_outside()
    published = {n: live.get(n, {}).get("counters", {}).get("published", 0) for n in SERVICES}
    flowing = all(published[n] > 0 for n in ("camera", "lidar"))
    checks.record("foam status from outside", set(SERVICES) <= set(live) and flowing,
                  "over tcp/127.0.0.1:7447: " + ", ".join(
                      f"{n} {live[n].get('mode', '?')} ({published[n]} published)"
                      if n in live else f"{n} NOT LIVE" for n in SERVICES))
    figures["rss_mb"] = rss_mb(m)
    log(f"RSS per service [MB]: {figures['rss_mb']}")

    ok, dt, n = restart_after(m, "foam@planner", "STOP", 60)
    figures["watchdog_restart_s"] = round(dt, 1)
    checks.record("watchdog restarts a frozen service", ok,
                  f"foam@planner SIGSTOP -> active again with a new pid after {dt:.1f} s "
                  f"(WatchdogSec=5, RestartSec=2; NRestarts={n})")
    others = {u: s.get("MainPID") for u, s in units_show(m).items() if u != "foam@lidar"}
    ok, dt, n = restart_after(m, "foam@lidar", "KILL", 60)
    figures["kill_restart_s"] = round(dt, 1)
    now = units_show(m)
    same = all(now[u].get("MainPID") == pid for u, pid in others.items())
    checks.record("a killed service restarts, the others stay", ok and same,
                  f"foam@lidar SIGKILL -> active again after {dt:.1f} s (NRestarts={n}); "
                  f"the other units' pids {'unchanged' if same else 'CHANGED'}")

    journal = {u: m.sh(f"journalctl -u {u} --no-pager -o cat | wc -l", check=False)
               .stdout.strip() for u in UNITS}
    checks.record("the journal holds each service's lines",
                  all(v.isdigit() and int(v) > 0 for v in journal.values()),
                  ", ".join(f"{u} {n}" for u, n in journal.items()))
    return_lidar_device = fake_lidar_gone(m, checks, figures)
    return_lidar_device()

    doctor = m.sh("systemctl stop foam@lidar foam@mavlink; /opt/foam/venv/bin/foam doctor "
                  "--config /etc/foam/foam.toml --duration 3 --json", check=False,
                  timeout=300)
    figures["doctor"] = doctor.stdout[-4000:]
    try:
        report = json.loads(doctor.stdout)
        lines = "; ".join(f"{c['group']}/{c['name']} {c['status']}"
                          for c in report.get("checks", []))
        checks.record("foam doctor inside", "Traceback" not in doctor.stderr,
                      f"exit {doctor.returncode}, {report.get('summary')}: {lines}")
    except ValueError:
        checks.record("foam doctor inside", False,
                      f"exit {doctor.returncode}: {(doctor.stdout + doctor.stderr)[-300:]}")

    m.sh("systemctl start foam.target")
    wait_units(m, UNITS, "active", 300)
    t0 = time.monotonic()
    m.sh("systemctl stop foam.target", timeout=120)
    wait_units(m, UNITS, "inactive", 60)  # the PartOf stops run on after the target's
    dt = time.monotonic() - t0
    shown = units_show(m)
    clean = all(s.get("ActiveState") == "inactive" and s.get("Result") == "success"
                for s in shown.values())
    figures["stop_s"] = round(dt, 1)
    checks.record("systemctl stop foam.target stops everything cleanly", clean,
                  f"{dt:.1f} s; " + ", ".join(f"{u} {s.get('ActiveState')}/{s.get('Result')}"
                                              f"/status {s.get('ExecMainStatus')}"
                                              for u, s in shown.items()))


def fake_lidar_gone(m: Machine, checks: Checks, figures: dict):
    """No /dev/rplidar: the lidar service says so and retries with back-off (its own, up to
    5 s, so that the unit's restart limit is never spent on an unplugged cable) while the
    rest runs; the device back, it streams again."""
    m.sh("kill $(cat /run/rplidar_fake.pid); rm -f /dev/rplidar", check=False)
    time.sleep(20)
    lidar = status_from_outside().get("lidar", {})
    s = unit_show(m, "foam@lidar")
    msg = m.sh("journalctl -u foam@lidar --no-pager -o cat -n 50 | grep -m1 "
               "'rplidar /dev/rplidar: cannot open'", check=False).stdout.strip()
    retries = m.sh("journalctl -u foam@lidar --no-pager -o cat | grep -c 'reopening in'",
                   check=False).stdout.strip()
    rest = all(st.get("ActiveState") == "active"
               for u, st in units_show(m).items() if u != "foam@lidar")
    ok = lidar.get("mode") == "device lost" and bool(msg) and rest
    figures["missing_device"] = {"unit": s, "status_mode": lidar.get("mode"),
                                 "message": msg, "retries_logged": retries}
    checks.record("a missing lidar says so and backs off while the rest runs", ok,
                  f"foam status: lidar {lidar.get('mode')!r} ({lidar.get('reason', '')!r}); "
                  f"journal: {msg[-120:]!r}, {retries} retries logged; unit "
                  f"{s.get('ActiveState')}; the rest {'active' if rest else 'NOT active'}")

    def back() -> None:
        before = status_from_outside().get("lidar", {}).get("counters", {}).get("published", 0)
        t0 = time.monotonic()
        start_fake_lidar(m)
        end = t0 + 60
        after = before
        while time.monotonic() < end and after <= before:
            time.sleep(2)
            after = status_from_outside().get("lidar", {}).get("counters", {}).get(
                "published", 0)
        figures["device_back_s"] = round(time.monotonic() - t0, 1)
        checks.record("the lidar back, it streams again", after > before,
                      f"publishing again {figures['device_back_s']} s after the device "
                      f"came back ({before} -> {after} published)")
    return back


def start_fake_lidar(m: Machine) -> None:
    (m.root / "root" / "rplidar_fake.py").write_text(FAKE_LIDAR)
    m.spawn("exec /opt/foam/venv/bin/python /root/rplidar_fake.py", "rplidar.log")
    end = time.monotonic() + 120
    while time.monotonic() < end:
        if m.sh("test -e /dev/rplidar", check=False).returncode == 0:
            return
        time.sleep(1)
    raise SystemExit(f"jetson-test: the fake RPLIDAR did not start: {WORK / 'rplidar.log'}")


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fresh", action="store_true", help="debootstrap the arm64 root again")
    args = p.parse_args(argv)
    if os.geteuid() != 0:
        raise SystemExit("jetson-test: needs root (debootstrap, binfmt_misc, systemd-nspawn)")
    WORK.mkdir(parents=True, exist_ok=True)
    # a stop from outside (SIGTERM) still powers the machine off and stops the host's sim
    signal.signal(signal.SIGTERM, lambda *_: sys.exit("jetson-test: stopped (SIGTERM)"))
    if args.fresh:
        shutil.rmtree(BASE, ignore_errors=True)
    figures: dict = {"date": time.strftime("%Y-%m-%d")}
    checks = Checks()
    t_all = time.monotonic()
    ensure_tools()
    figures["debootstrap_s"] = round(base_rootfs(), 1)
    machine = Machine(fresh_machine())
    host = HostSide()
    try:
        figures["boot_s"] = round(machine.boot(), 1)
        log(f"booted to systemd in {figures['boot_s']} s "
            f"({machine.sh('uname -m; systemctl --version | head -1').stdout.split()})")
        report = "/var/tmp/pip-report.json"
        dt, _ = install(machine, report)
        figures["install_s"] = round(dt, 1)
        figures["wheels"] = wheels(machine, report)
        built = [k for k, v in figures["wheels"].items() if "source" in v]
        checks.record("install.sh", True, f"{dt:.0f} s; {len(figures['wheels'])} "
                      f"distributions, built from source: {', '.join(built) or 'none'}")
        first = installed_state(machine)
        dt2, _ = install(machine, "/var/tmp/pip-report-2.json")
        second = installed_state(machine)
        figures["install_again_s"] = round(dt2, 1)
        checks.record("install.sh twice changes nothing", first == second,
                      f"second run {dt2:.0f} s; installed files, packages, user and "
                      f"permissions {'equal' if first == second else 'DIFFER'}")
        video = WORK / "camera.avi"
        if not video.exists():
            make_video(video)
        configure(machine, video)
        start_fake_lidar(machine)
        host.start()
        run_checks(machine, checks, figures)
    finally:
        host.stop()
        machine.poweroff()
    figures["total_s"] = round(time.monotonic() - t_all, 1)
    figures["checks"] = checks.results
    (WORK / "jetson-test.json").write_text(json.dumps(figures, indent=2))
    failed = [c["check"] for c in checks.results if not c["ok"]]
    log(f"{len(checks.results) - len(failed)} of {len(checks.results)} checks passed in "
        f"{figures['total_s']:.0f} s; figures in {WORK / 'jetson-test.json'}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
