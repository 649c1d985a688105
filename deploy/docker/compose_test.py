"""``make compose-test``: build the images and fly the compose mission on a real Docker engine.

What a new user does, end to end, on a machine with only Debian's packages:

1. installs what is missing (docker.io, docker-compose, debootstrap; needs root);
2. starts its own dockerd on a private socket and data root under runs/compose/ (vfs
   storage, no bridge: the host's network only), stopped by pid at the end;
3. uses the Dockerfile's default base (python:3.11-slim) if it can be pulled, else builds
   a Debian 12 base with debootstrap (carrying this machine's extra CA certificates, for a
   TLS-inspecting proxy) and passes it as ``--build-arg BASE``;
4. builds the sim image (``EXTRAS=sim``) and the vehicle image;
5. runs profile ``sim`` of docker-compose.yml with deploy/docker/compose.local.yml (the
   project's own router instead of the official image, host networking) and checks what a
   user would look for: every container healthy (the image's HEALTHCHECK), the mission
   flown to the goal (the episode result, states and commands seen on the bus from outside
   the containers), the router stopped and started again (each service's health follows),
   ``docker-compose down`` stopping all within the grace period with exit status 0.

The figures (image sizes, build times, time to the first command, the healthcheck's
response to a lost router) go to runs/compose/compose-test.json and the console.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
WORK = ROOT / "runs" / "compose"
SOCK = WORK / "docker.sock"
OFFICIAL_BASE = "python:3.11-slim"
LOCAL_BASE = "foam-base:bookworm"
COMPOSE = ["docker-compose", "-f", str(ROOT / "docker-compose.yml"), "-f",
           str(ROOT / "deploy" / "docker" / "compose.local.yml")]
TOOLS = {"dockerd": "docker.io", "docker": "docker.io", "docker-compose": "docker-compose",
         "debootstrap": "debootstrap"}


def log(msg: str) -> None:
    print(f"[compose-test {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(*cmd: str, check: bool = True, timeout: float = 3600, quiet: bool = False,
        **kw) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, "DOCKER_HOST": f"unix://{SOCK}"}, **kw)
    if check and out.returncode != 0:
        raise SystemExit(f"compose-test: {' '.join(cmd[:4])} ... failed ({out.returncode}):\n"
                         f"{out.stdout[-3000:]}{out.stderr[-3000:]}")
    if not quiet and out.stdout.strip():
        (WORK / "commands.log").open("a").write(f"$ {' '.join(cmd)}\n{out.stdout}{out.stderr}")
    return out


def ensure_tools() -> None:
    missing = sorted({pkg for cmd, pkg in TOOLS.items() if shutil.which(cmd) is None})
    if not missing:
        return
    if os.geteuid() != 0:
        raise SystemExit(f"compose-test: needs {', '.join(missing)}: run as root (sudo make "
                         f"compose-test) or install them with apt-get")
    log(f"installing {', '.join(missing)}")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    subprocess.run(["apt-get", "update", "-q"], check=True, env=env, capture_output=True)
    subprocess.run(["apt-get", "install", "-y", "-q", *missing], check=True, env=env,
                   capture_output=True)


class Dockerd:
    """A private engine: its own socket, data root and exec root, stopped by pid."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        if os.geteuid() != 0:
            raise SystemExit("compose-test: dockerd runs as root here (sudo make compose-test)")
        exec_root = Path(f"/tmp/foam-compose-{os.getpid()}")  # short: socket paths are limited
        self.log = open(WORK / "dockerd.log", "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(
            ["dockerd", "--host", f"unix://{SOCK}", "--data-root", str(WORK / "data"),
             "--exec-root", str(exec_root), "--pidfile", str(WORK / "docker.pid"),
             "--storage-driver", "vfs", "--iptables=false", "--bridge=none"],
            stdout=self.log, stderr=subprocess.STDOUT)
        end = time.monotonic() + 60
        while time.monotonic() < end:
            if run("docker", "version", check=False, quiet=True).returncode == 0:
                log(f"dockerd up (pid {self.proc.pid}, {SOCK})")
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.5)
        raise SystemExit(f"compose-test: dockerd did not start: see {WORK / 'dockerd.log'}")

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        log(f"dockerd stopped (pid {self.proc.pid})")


def base_image() -> str:
    if run("docker", "image", "inspect", OFFICIAL_BASE, check=False, quiet=True).returncode == 0:
        return OFFICIAL_BASE
    if run("docker", "pull", OFFICIAL_BASE, check=False, quiet=True,
           timeout=120).returncode == 0:
        return OFFICIAL_BASE
    if run("docker", "image", "inspect", LOCAL_BASE, check=False, quiet=True).returncode == 0:
        return LOCAL_BASE
    log(f"{OFFICIAL_BASE} cannot be pulled: building {LOCAL_BASE} with debootstrap")
    rootfs = WORK / "rootfs"
    if not (rootfs / "usr" / "bin" / "python3").exists():
        shutil.rmtree(rootfs, ignore_errors=True)
        run("debootstrap", "--variant=minbase", "--include=python3,python3-venv,ca-certificates",
            "bookworm", str(rootfs), "http://deb.debian.org/debian", timeout=1800)
    extra_ca = sorted(Path("/usr/local/share/ca-certificates").glob("*.crt"))
    for ca in extra_ca:  # a TLS-inspecting proxy's CA: pip inside the build needs it too
        shutil.copy(ca, rootfs / "usr/local/share/ca-certificates" / ca.name)
    if extra_ca:
        run("chroot", str(rootfs), "update-ca-certificates")
    tar = subprocess.Popen(["tar", "-C", str(rootfs), "-c", "."], stdout=subprocess.PIPE)
    run("docker", "import", "-c", "ENV LANG=C.UTF-8", "-", LOCAL_BASE, stdin=tar.stdout)
    tar.wait()
    return LOCAL_BASE


def build(base: str, tag: str, extras: str) -> float:
    t0 = time.monotonic()
    run("docker", "build", "--network", "host", "-f", str(ROOT / "deploy/docker/Dockerfile"),
        "--build-arg", f"BASE={base}", "--build-arg", f"EXTRAS={extras}", "-t", tag, str(ROOT),
        timeout=3600)
    return time.monotonic() - t0


def sim_extras() -> str:
    """The extras docker-compose.yml builds foam:sim with (its x-foam build args)."""
    import yaml

    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    return str(compose["x-foam"]["build"]["args"]["EXTRAS"])


def image_mb(tag: str) -> float:
    out = run("docker", "image", "inspect", "--format", "{{.Size}}", tag, quiet=True)
    return int(out.stdout.strip()) / 1e6


def containers() -> dict[str, str]:
    """service name -> container id, for the running project."""
    ids = run(*COMPOSE, "ps", "-q", quiet=True).stdout.split()
    out = {}
    for cid in ids:
        name = run("docker", "inspect", "--format",
                   '{{index .Config.Labels "com.docker.compose.service"}}', cid,
                   quiet=True).stdout.strip()
        out[name] = cid
    return out


def inspect(cid: str, fmt: str) -> str:
    return run("docker", "inspect", "--format", fmt, cid, check=False, quiet=True).stdout.strip()


def wait_health(cids: dict[str, str], want: str, timeout_s: float) -> dict[str, float | None]:
    """Seconds until each container's health is ``want`` (None: not within the timeout)."""
    t0, got = time.monotonic(), dict.fromkeys(cids)
    while time.monotonic() - t0 < timeout_s and any(v is None for v in got.values()):
        for name, cid in cids.items():
            if got[name] is None and inspect(cid, "{{.State.Health.Status}}") == want:
                got[name] = round(time.monotonic() - t0, 1)
        time.sleep(1.0)
    return got


class BusWatch:
    """From outside the containers: states, commands and the episode's result on the bus."""

    def __init__(self) -> None:
        self.states = self.commands = 0
        self.first_command_s: float | None = None
        self.result: dict | None = None
        self.t0 = time.monotonic()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        sys.path.insert(0, str(ROOT))
        import zenoh

        from foam_common import messages as m
        from foam_common.bus import Bus
        from foam_common.config import load_config
        from foam_common.keys import SimKeys

        cfg = load_config(ROOT / "deploy/config/sim.toml", ["zenoh.connect=tcp/127.0.0.1:7447"])
        while not self.stop.is_set():
            try:
                bus = Bus.open(cfg, "compose-test")
                break
            except zenoh.ZError:  # the router is not up yet
                time.sleep(0.5)
        else:
            return

        def on_command(_msg, _t) -> None:
            self.commands += 1
            if self.first_command_s is None:
                self.first_command_s = round(time.monotonic() - self.t0, 1)

        with bus:
            bus.subscribe(bus.keys.state, m.VehicleState,
                          lambda s, t: setattr(self, "states", self.states + 1))
            bus.subscribe(bus.keys.command, m.VelocityCommand, on_command)
            bus.subscribe(SimKeys.episode_result, m.EpisodeResult,
                          lambda r, t: setattr(self, "result", dict(r.__dict__)))
            self.stop.wait()


def sim_mode() -> str:
    """The sim's mode from its status (``success`` after the episode), asked from outside."""
    out = subprocess.run([sys.executable, "-m", "foam_cli.main", "status", "--json", "--connect",
                          "tcp/127.0.0.1:7447", "--log-level", "WARNING"], capture_output=True,
                         text=True, timeout=30, cwd=ROOT)
    for line in out.stdout.splitlines():
        status = json.loads(line)
        if status.get("service") == "sim":
            return str(status.get("mode"))
    return "not live"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--mission-timeout", type=float, default=240.0, help="[s]")
    p.add_argument("--keep-engine", action="store_true", help="leave dockerd running")
    args = p.parse_args()
    WORK.mkdir(parents=True, exist_ok=True)
    ensure_tools()
    figures: dict = {}
    engine = Dockerd()
    engine.start()
    failures: list[str] = []
    try:
        base = base_image()
        figures["base_image"] = base
        for tag, extras in (("foam:sim", sim_extras()), ("foam:latest", "")):
            log(f"building {tag} (EXTRAS={extras or 'none'}) on {base}")
            figures[f"build_s {tag}"] = round(build(base, tag, extras), 1)
            figures[f"size_mb {tag}"] = round(image_mb(tag), 1)
            log(f"{tag}: {figures[f'build_s {tag}']} s, {figures[f'size_mb {tag}']} MB")
        watch = BusWatch()
        run(*COMPOSE, "up", "-d", "--no-build", cwd=ROOT, timeout=300)
        log("docker-compose up -d: profile sim started")
        cids = containers()
        figures["containers"] = sorted(cids)
        healthy = wait_health(cids, "healthy", 120)
        figures["healthy_after_s"] = healthy
        failures += [f"{n} never healthy" for n, t in healthy.items() if t is None]
        end = time.monotonic() + args.mission_timeout
        while watch.result is None and time.monotonic() < end:
            time.sleep(0.5)
        figures["sim_mode"] = sim_mode()
        figures["first_command_after_up_s"] = watch.first_command_s
        figures["states_seen"], figures["commands_seen"] = watch.states, watch.commands
        figures["episode"] = watch.result and {k: watch.result[k] for k in (
            "world", "world_seed", "outcome", "time_s", "min_clearance_m")}
        if watch.result is None or watch.result["outcome"] != "success":
            failures.append(f"mission: {watch.result and watch.result['outcome']}")
            for name in cids:
                (WORK / f"{name}.log").write_text(run(*COMPOSE, "logs", "--no-color", name,
                                                      check=False, quiet=True).stdout)
        log(f"mission: {figures['episode']}, first command {watch.first_command_s} s after up")
        # the router lost and back: the services' health follows it
        services = {n: c for n, c in cids.items() if n != "zenoh"}
        run(*COMPOSE, "stop", "zenoh", cwd=ROOT)
        figures["unhealthy_after_router_stop_s"] = wait_health(services, "unhealthy", 90)
        run(*COMPOSE, "start", "zenoh", cwd=ROOT)
        figures["healthy_after_router_start_s"] = wait_health(services, "healthy", 90)
        figures["restarts"] = {n: int(inspect(c, "{{.RestartCount}}") or 0)
                               for n, c in cids.items()}
        failures += [f"{n} healthy again: never" for n, t in
                     figures["healthy_after_router_start_s"].items() if t is None]
        watch.stop.set()
        t0 = time.monotonic()
        run(*COMPOSE, "stop", "-t", "10", cwd=ROOT, timeout=120)
        figures["stop_s"] = round(time.monotonic() - t0, 1)
        codes = {n: int(inspect(c, "{{.State.ExitCode}}") or -1) for n, c in cids.items()}
        figures["exit_codes"] = codes
        failures += [f"{n} exited {c}" for n, c in codes.items() if c != 0]
        if figures["stop_s"] > 10 + 5:
            failures.append(f"stop took {figures['stop_s']} s (grace 10 s)")
        run(*COMPOSE, "down", cwd=ROOT, timeout=120)
    finally:
        if run(*COMPOSE, "ps", "-q", check=False, quiet=True).stdout.strip():
            run(*COMPOSE, "down", "-t", "1", check=False, quiet=True)
        if not args.keep_engine:
            engine.stop()
    figures["failures"] = failures
    (WORK / "compose-test.json").write_text(json.dumps(figures, indent=2))
    print(json.dumps(figures, indent=2))
    log("PASSED" if not failures else f"FAILED: {'; '.join(failures)}")
    return 0 if not failures else 1


if __name__ == "__main__":
    raise SystemExit(main())
