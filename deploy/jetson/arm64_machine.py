"""The emulated arm64 machine ``make jetson-test`` boots: Debian bookworm for arm64 made with
debootstrap, run through qemu-user-static and binfmt_misc, booted with systemd as PID 1 by
``systemd-nspawn``; commands enter it with ``nsenter``. Everything it starts it stops by pid.
"""

from __future__ import annotations

import contextlib
import os
import re
import shlex
import shutil
import signal
import subprocess
import tarfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WORK = ROOT / "runs" / "jetson"
BASE = WORK / "rootfs-base"
MACHINE_NAME = "foamjt"
PACKAGES = "systemd,systemd-sysv,dbus,udev,python3,python3-venv,ca-certificates,iproute2,procps"
TOOLS = {"debootstrap": "debootstrap", "qemu-aarch64-static": "qemu-user-static",
         "update-binfmts": "binfmt-support", "systemd-nspawn": "systemd-container"}
CREDENTIAL_UNITS = ("systemd-sysusers.service", "systemd-tmpfiles-setup.service",
                    "systemd-tmpfiles-setup-dev.service", "systemd-tmpfiles-clean.service",
                    "systemd-sysctl.service", "systemd-firstboot.service", "procps.service")
NSPAWN_RUN = Path("/run/systemd/nspawn")


def log(msg: str) -> None:
    print(f"[jetson-test {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(*cmd: str, check: bool = True, timeout: float = 3600,
        **kw) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    with (WORK / "commands.log").open("a") as f:
        f.write(f"$ {' '.join(cmd)}\n{out.stdout}{out.stderr}")
    if check and out.returncode != 0:
        raise SystemExit(f"jetson-test: {' '.join(cmd[:6])} ... failed ({out.returncode}):\n"
                         f"{out.stdout[-2000:]}{out.stderr[-2000:]}")
    return out


# ---------------------------------------------------------------- the arm64 machine


def ensure_tools() -> None:
    missing = sorted({pkg for cmd, pkg in TOOLS.items() if shutil.which(cmd) is None})
    if missing:
        log(f"installing {', '.join(missing)}")
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update", "-q"], check=True, env=env, capture_output=True)
        subprocess.run(["apt-get", "install", "-y", "-q", *missing], check=True, env=env,
                       capture_output=True)
    binfmt = Path("/proc/sys/fs/binfmt_misc")
    if not (binfmt / "register").exists():
        run("mount", "-t", "binfmt_misc", "binfmt_misc", str(binfmt))
    if not (binfmt / "qemu-aarch64").exists():
        run("update-binfmts", "--enable", "qemu-aarch64")
    entry = (binfmt / "qemu-aarch64").read_text()
    if not entry.startswith("enabled"):
        raise SystemExit(f"jetson-test: qemu-aarch64 is not enabled in binfmt_misc:\n{entry}")


def base_rootfs() -> float:
    """The debootstrapped arm64 root (reused when it is there): the seconds it took."""
    if (BASE / "usr" / "bin" / "python3").exists():
        return 0.0
    log("debootstrap --arch=arm64 bookworm (emulated second stage: several minutes)")
    shutil.rmtree(BASE, ignore_errors=True)
    t0 = time.monotonic()
    run("debootstrap", "--arch=arm64", "--variant=minbase", f"--include={PACKAGES}",
        "bookworm", str(BASE), "http://deb.debian.org/debian", timeout=3600)
    return time.monotonic() - t0


def fresh_machine() -> Path:
    """A copy of the base root for this run, with the repository in /root/foam."""
    machine = WORK / "machine"
    if machine.exists():
        shutil.rmtree(machine)
    run("cp", "-a", str(BASE), str(machine))
    for ca in sorted(Path("/usr/local/share/ca-certificates").glob("*.crt")):
        # a TLS-inspecting proxy's CA: pip inside needs it as the host's does
        shutil.copy(ca, machine / "usr/local/share/ca-certificates" / ca.name)
    run("chroot", str(machine), "update-ca-certificates")
    (machine / "etc" / "hostname").write_text("jetson\n")
    # systemd sets a unit's credentials up on a fresh mount that qemu-user cannot make
    # ("Failed to set up credentials: Invalid argument"): the early units that ask for
    # optional credentials would fail and drop the boot to rescue mode
    for unit in CREDENTIAL_UNITS:
        drop_in = machine / "etc/systemd/system" / f"{unit}.d"
        drop_in.mkdir(parents=True, exist_ok=True)
        (drop_in / "qemu-user.conf").write_text("[Service]\nLoadCredential=\n")
    files = run("git", "ls-files", "-co", "--exclude-standard", cwd=ROOT).stdout.split()
    with tarfile.open(WORK / "repo.tar", "w") as tar:
        for f in files:
            if (ROOT / f).is_file():
                tar.add(ROOT / f, arcname=f"foam/{f}")
    with tarfile.open(WORK / "repo.tar") as tar:
        tar.extractall(machine / "root", filter="tar")
    return machine


class Machine:
    """The arm64 root booted with systemd as PID 1; commands enter it with nsenter."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.proc: subprocess.Popen | None = None
        self.init_pid = 0
        self.mounted = False
        self.spawned: list[subprocess.Popen] = []

    def boot(self) -> float:
        t0 = time.monotonic()
        # nspawn removes what it made under /run/systemd/nspawn only on a tmpfs (the host
        # here boots without systemd, so /run/systemd is a plain directory)
        if run("findmnt", "-n", "-o", "FSTYPE", str(NSPAWN_RUN),
               check=False).stdout.strip() != "tmpfs":
            NSPAWN_RUN.mkdir(parents=True, exist_ok=True)
            run("mount", "-t", "tmpfs", "tmpfs", str(NSPAWN_RUN))
            self.mounted = True
        self.log = open(WORK / "boot.log", "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(
            ["systemd-nspawn", "--boot", "-D", str(self.root), "-M", MACHINE_NAME,
             "--register=no", "--keep-unit", "--console=pipe", "--resolv-conf=copy-host",
             # nspawn's seccomp filter refuses mlock() to what the machine's systemd starts
             # (EPERM): Zenoh locks its shared-memory segments at start. A Jetson's systemd
             # filters nothing unless a unit asks.
             "--system-call-filter=@memlock"],
            stdin=subprocess.DEVNULL, stdout=self.log, stderr=subprocess.STDOUT)
        end = time.monotonic() + 600
        while time.monotonic() < end and not self.init_pid:
            if self.proc.poll() is not None:
                raise SystemExit(f"jetson-test: systemd-nspawn exited ({self.proc.returncode}):"
                                 f" see {WORK / 'boot.log'}")
            self.init_pid = self._find_init()
            time.sleep(1)
        while time.monotonic() < end:
            state = self.sh("systemctl is-system-running", check=False).stdout.strip()
            if state in ("running", "degraded"):
                return time.monotonic() - t0
            time.sleep(2)
        raise SystemExit(f"jetson-test: the machine did not finish booting: {WORK / 'boot.log'}")

    def _find_init(self) -> int:
        """The machine's PID 1: the nspawn's child that is pid 1 in its own namespace."""
        assert self.proc is not None
        for pid in (p for p in os.listdir("/proc") if p.isdigit()):
            try:
                status = Path(f"/proc/{pid}/status").read_text()
            except OSError:
                continue
            if (re.search(rf"^PPid:\s+{self.proc.pid}$", status, re.M) and
                    re.search(r"^NSpid:\s+\d+\s+1$", status, re.M)):
                return int(pid)
        return 0

    def sh(self, script: str, check: bool = True, timeout: float = 600,
           env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
        """A shell command inside the booted machine, as root."""
        pre = " ".join(f"{k}={shlex.quote(v)}" for k, v in (env or {}).items())
        return run("nsenter", "-t", str(self.init_pid), "-m", "-u", "-i", "-n", "-p", "-r",
                   "-w", "/usr/bin/env", "-i", "PATH=/usr/sbin:/usr/bin:/sbin:/bin",
                   "HOME=/root", "/bin/bash", "-c", f"{pre} {script}" if pre else script,
                   check=check, timeout=timeout)

    def spawn(self, script: str, log_name: str) -> subprocess.Popen:
        """A background command inside the machine; ended with the machine."""
        out = open(WORK / log_name, "ab")  # noqa: SIM115
        proc = subprocess.Popen(
            ["nsenter", "-t", str(self.init_pid), "-m", "-u", "-i", "-n", "-p", "-r", "-w",
             "/bin/bash", "-c", script], stdout=out, stderr=subprocess.STDOUT)
        self.spawned.append(proc)
        return proc

    def poweroff(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            # nspawn's own halt request is SIGRTMIN+3 to the machine's PID 1, which
            # qemu-user does not deliver: ask its systemd instead
            if self.init_pid:
                self.sh("systemctl poweroff", check=False, timeout=60)
            try:
                self.proc.wait(90)  # systemd-shutdown's last reboot() does not end it
            except subprocess.TimeoutExpired:
                if self.init_pid:  # the machine's PID 1: its namespace goes with it
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(self.init_pid, signal.SIGKILL)
                try:
                    self.proc.wait(20)
                except subprocess.TimeoutExpired:  # nspawn itself waits on: it is ours
                    self.proc.kill()
                    self.proc.wait()
            log(f"machine powered off (systemd-nspawn pid {self.proc.pid})")
        for p in self.spawned:  # the nsenter of each background command, its child gone
            if p.poll() is None:
                p.kill()
                p.wait()
        if self.mounted:
            run("umount", str(NSPAWN_RUN), check=False)
