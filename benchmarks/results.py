"""Fly the published cells and write ``docs/results.md`` from them (``make results``).

    python benchmarks/results.py                 # every table, then the document
    python benchmarks/results.py --table forest  # one table's episodes (resumes)
    python benchmarks/results.py --write         # the document from what was flown
    python benchmarks/results.py --quick --out /tmp/r   # a few seeds: the generator's test

Each table is one ``foam evaluate`` command into ``runs/results/<table>`` (it resumes: an
interrupted run flies only what is missing). Beside its episodes the table keeps
``flown.json``: the commit it was flown at and the fingerprint of its planners' recorded
flights (``tests/golden/trajectories.json``: the episodes of the planner modes it flies,
and of the realism profile if it uses it). The document uses a table's episodes only
while that fingerprint is today's -- its planners fly as the current commit's do, which
``tests/integration/test_golden.py`` checks bit for bit -- and flies it again otherwise.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import shutil
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from foam_cli.evaluate import parse_seeds  # noqa: E402
from foam_common.config import SimConfig, load_config  # noqa: E402
from sim.metrics import aggregate  # noqa: E402

GOLDEN = REPO / "tests/golden/trajectories.json"
BASELINES = ("px4-cp", "px4-cp-forest", "ardupilot-bendyruler", "ardupilot-bendyruler-forest",
             "vfh-plus", "vfh-plus-forest")
FACTORS = ("lidar_rotation", "lidar_returns", "camera_blur", "camera_rolling_shutter",
           "camera_auto_exposure", "camera_delivery", "state_estimate", "wind")
CAMERA_FACTORS = {f for f in FACTORS if f.startswith("camera")}
FACTOR_SPEEDS = (4.5, 10.0)
FACTOR_SEEDS = "0-4"
SIM_CAMERA = SimConfig().camera_resolution  # what every other table flies
# the vehicle's camera, the paper's resolution
VEHICLE_CAMERA = load_config(str(REPO / "deploy/config/vehicle.toml"), env={}).camera.resolution
AT_VEHICLE_CAMERA = f"sim.camera_resolution={VEHICLE_CAMERA}"


@dataclass(frozen=True)
class Table:
    name: str
    worlds: tuple[str, ...]
    speeds: tuple[float, ...]
    planners: tuple[str, ...]
    seeds: str
    realism: str = "ideal"
    sets: tuple[str, ...] = ()
    about: str = ""

    def command(self, out: Path) -> list[str]:
        cmd = ["foam", "evaluate", "--world", ",".join(self.worlds),
               "--speeds", ",".join(f"{v:g}" for v in self.speeds),
               "--planners", ",".join(self.planners), "--seeds", self.seeds,
               "--realism", self.realism]
        for s in self.sets:
            cmd += ["--set", s]
        return [*cmd, "--workers", "2", "--out", str(out)]


def published() -> list[Table]:
    """Every table docs/results.md shows."""
    forests = ("forest", "forest-dense")
    tables = [
        Table("forests", forests, (4.5, 7.0, 10.0),
              ("foam", "lidar-only", "paper", "straight", "oracle"), "0-9",
              about="the planners in the forests, ideal world"),
        Table("camera-only", forests, (4.5,), ("camera-only",), "0-9",
              about="no lidar, ideal world"),
        Table("forests-vehicle", forests, (4.5, 7.0, 10.0), ("foam", "lidar-only"), "0-9",
              "vehicle", about="the same forests in the realism profile"),
        Table("movers-vehicle", ("forest-movers",), (4.5,), ("foam", "lidar-only"), "0-19",
              "vehicle", about="walkers and a drone crossing, realism profile"),
        Table("camera-only-vehicle", forests, (4.5,), ("camera-only",), "0-9", "vehicle",
              about="no lidar, realism profile"),
        Table("worlds", ("pole", "bugtrap", "town", "glass", "forest-limbs"), (4.5,),
              ("foam", "lidar-only", "paper", "straight", "oracle"), "0-9",
              about="the other worlds, ideal world"),
        Table("worlds-fast", ("pole", "bugtrap", "town"), (7.0, 10.0), ("foam", "lidar-only"),
              "0-4", about="the other worlds at speed, beside the baselines"),
        Table("baselines", ("pole", "forest", "forest-dense", "bugtrap", "town", "glass",
                            "forest-limbs"), (4.5,),
              (*BASELINES, "straight"), "0-9", about="the autopilots' avoidance and VFH+"),
        Table("baselines-fast", ("pole", "forest", "forest-dense", "bugtrap", "town"),
              (7.0, 10.0), (*BASELINES, "straight"), "0-4",
              about="the same at 7 and 10 m/s"),
        Table("oracle-other-worlds", ("pole", "bugtrap", "town"), (7.0, 10.0), ("oracle",),
              "0-4", about="the limit for the baselines at speed"),
    ]
    tables += [  # the camera's planners again at the vehicle's resolution
        Table(f"foam-{VEHICLE_CAMERA}", ("forest", "forest-dense", "glass", "forest-limbs"),
              (4.5,), ("foam",), "0-9", sets=(AT_VEHICLE_CAMERA,),
              about="foam at the vehicle's camera resolution, ideal world"),
        Table(f"foam-{VEHICLE_CAMERA}-fast", forests, (7.0, 10.0), ("foam",), "0-9",
              sets=(AT_VEHICLE_CAMERA,),
              about="the forests at speed at the vehicle's camera resolution, ideal world"),
        Table(f"camera-only-{VEHICLE_CAMERA}", forests, (4.5,), ("camera-only",), "0-9",
              sets=(AT_VEHICLE_CAMERA,),
              about="no lidar at the vehicle's camera resolution, ideal world"),
    ]
    for f in FACTORS:  # each realism factor alone, against the ideal and the whole profile
        planners = ("foam",) if f in CAMERA_FACTORS else ("foam", "lidar-only")
        tables.append(Table(f"factor-{f}", ("forest",), FACTOR_SPEEDS, planners, FACTOR_SEEDS,
                            sets=(f"realism.{f}=true",), about=f"realism factor {f} alone"))
    return tables


def quick() -> list[Table]:
    """Two seeds of a few cells: what the test flies so the generator cannot rot."""
    return [Table("forests", ("pole",), (4.5,), ("lidar-only", "straight", "oracle"), "0-1"),
            Table("forests-vehicle", ("pole",), (4.5,), ("lidar-only",), "0-1", "vehicle"),
            Table("baselines", ("pole",), (4.5,), ("px4-cp", "straight"), "0-1"),
            Table(f"factor-{FACTORS[-1]}", ("pole",), (4.5,), ("lidar-only",), "0-1",
                  sets=(f"realism.{FACTORS[-1]}=true",)),
            Table(f"foam-{VEHICLE_CAMERA}", ("pole",), (4.5,), ("lidar-only",), "0-1",
                  sets=(AT_VEHICLE_CAMERA,))]


# ---------------------------------------------------------------- flying


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True,
                          check=False).stdout.strip()


def family(planner: str) -> str:
    """The planner mode a preset flies: what its recorded flights pin."""
    from foam_common.config import PLANNER_PRESETS

    modes = [o.split("=", 1)[1] for o in PLANNER_PRESETS[planner]
             if o.startswith("planner.mode=")]
    return modes[-1] if modes else "foam"


def fingerprint(planners: Sequence[str], realism: bool) -> str:
    """The hash of the recorded flights of these planners' modes (and of the realism
    profile's): equal while they fly as they did."""
    golden = json.loads(GOLDEN.read_text())["episodes"]
    want = {family(p) for p in planners}
    chosen = [e for e in golden if family(e["planner"]) in want and
              e.get("realism", "ideal") == "ideal"]
    if realism:
        chosen += [e for e in golden if e.get("realism", "ideal") != "ideal"]
    text = json.dumps(sorted(chosen, key=lambda e: json.dumps(e, sort_keys=True)),
                      sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def table_fingerprint(t: Table) -> str:
    return fingerprint(t.planners, t.realism != "ideal" or bool(t.sets))


def fly(table: Table, runs: Path) -> Path:
    """The table's episodes in ``runs/<name>``: kept when flown by today's flight code,
    flown (or completed) otherwise."""
    out = runs / table.name
    stamp = out / "flown.json"
    if stamp.exists() and json.loads(stamp.read_text()).get("flights") != table_fingerprint(table):
        shutil.rmtree(out)  # another flight code's episodes: fly again
    out.mkdir(parents=True, exist_ok=True)
    if not stamp.exists():
        stamp.write_text(json.dumps({"commit": git("rev-parse", "--short", "HEAD"),
                                     "flights": table_fingerprint(table),
                                     "date": datetime.date.today().isoformat()}))
    cmd = [sys.executable, "-m", "foam_cli.main", *table.command(out)[1:]]
    subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL)
    return out


# ---------------------------------------------------------------- writing


@dataclass
class Flown:
    table: Table
    episodes: list[dict]
    commit: str
    date: str
    out: Path = field(default_factory=Path)


def load(table: Table, runs: Path) -> Flown | None:
    out = runs / table.name
    stamp, eps = out / "flown.json", out / "episodes.jsonl"
    if not stamp.exists() or not eps.exists():
        return None
    meta = json.loads(stamp.read_text())
    if meta.get("flights") != table_fingerprint(table):
        return None
    episodes = [json.loads(line) for line in eps.read_text().splitlines() if line.strip()]
    for e in episodes:
        e["realism"] = table.realism
        e["table"] = table.name
    return Flown(table, episodes, meta["commit"], meta["date"], out)


def cell_text(c: dict | None) -> str:
    if c is None:
        return "–"
    s = f"{100 * c['success_rate']:.0f} % ({100 * c['ci_low']:.0f}–{100 * c['ci_high']:.0f})"
    extra = []
    if c.get("mean_speed_ratio") is not None:
        extra.append(f"{c['mean_speed_ratio']:.2f}")
    if c.get("mean_oracle_ratio") is not None:
        extra.append(f"×{c['mean_oracle_ratio']:.2f}")
    faults = [f"{c[k]} {label}" for k, label in
              (("collisions", "coll"), ("mover_collisions", "mover"), ("timeouts", "t/o"),
               ("lost", "lost")) if c.get(k)]
    return " · ".join([s, *extra, *faults])


def world_table(world: str, flown: Sequence[Flown]) -> str:
    """One world: a row per (planner, realism), a column per speed."""
    ideal_oracle = [e for f in flown for e in f.episodes
                    if e["planner"] == "oracle" and e["realism"] == "ideal"]
    rows: dict[tuple[str, str], dict[float, dict]] = {}
    for realism in ("ideal", "vehicle"):
        # a cell two tables fly (straight in the forests and the baselines) counts once
        eps = list({e["key"]: e for f in flown for e in f.episodes if e["world"] == world and
                    e["realism"] == realism and not f.table.sets}.values())
        if not eps:
            continue
        extra = [] if realism == "ideal" else [e for e in ideal_oracle if e["world"] == world]
        for c in aggregate(eps + extra):
            if realism == "vehicle" and c["planner"] == "oracle":
                continue
            rows.setdefault((c["planner"], realism), {})[c["speed_m_s"]] = c
    speeds = sorted({v for r in rows.values() for v in r})
    head = "| planner | world | " + " | ".join(f"{v:g} m/s" for v in speeds) + " |"
    lines = [head, "|---|---|" + "---|" * len(speeds)]
    order = {p: i for i, p in enumerate(("foam", "lidar-only", "camera-only", "paper",
                                         *BASELINES, "straight", "oracle"))}
    for (planner, realism), cells in sorted(rows.items(),
                                            key=lambda kv: (kv[0][1], order.get(kv[0][0], 99))):
        lines.append(f"| `{planner}` | {realism} | " +
                     " | ".join(cell_text(cells.get(v)) for v in speeds) + " |")
    return "\n".join(lines) + "\n"


def factor_table(flown: Sequence[Flown]) -> str:
    """The factors' world (the forest), foam and lidar-only: each realism factor alone,
    none, and all of them."""
    base = {f.table.name: f for f in flown}
    world = next(f.table.worlds[0] for f in flown if f.table.name.startswith("factor-"))
    rows = []
    sources = [("none (ideal)", base.get("forests"), "ideal")]
    sources += [(f, base.get(f"factor-{f}"), "ideal") for f in FACTORS]
    sources += [("all (vehicle)", base.get("forests-vehicle"), "vehicle")]
    speeds = FACTOR_SPEEDS
    seeds = set(parse_seeds(FACTOR_SEEDS))
    for label, f, _ in sources:
        if f is None:
            continue
        eps = [e for e in f.episodes if e["world"] == world and e["seed"] in seeds and
               e["planner"] in ("foam", "lidar-only")]
        cells = {(c["planner"], c["speed_m_s"]): c for c in aggregate(eps)}
        cols = []
        for planner in ("foam", "lidar-only"):
            for v in speeds:
                c = cells.get((planner, v))
                cols.append("–" if c is None else
                            f"{100 * c['success_rate']:.0f} % · "
                            f"{(c['mean_speed_ratio'] or 0):.2f}")
        rows.append(f"| {label} | " + " | ".join(cols) + " |")
    head = ("| factor | " + " | ".join(f"`foam` {v:g}" for v in speeds) + " | " +
            " | ".join(f"`lidar-only` {v:g}" for v in speeds) + " |")
    return "\n".join([head, "|---|" + "---|" * 2 * len(speeds), *rows]) + "\n"


def one_cell(episodes: Sequence[dict], world: str, planner: str, speed_m_s: float,
             seeds: set[int]) -> str:
    c = aggregate([e for e in episodes if e["world"] == world and e["seed"] in seeds and
                   e["planner"] == planner and e["speed_m_s"] == speed_m_s])
    return cell_text(c[0] if c else None)


def resolution_table(flown: Sequence[Flown]) -> str:
    """Each cell flown at the vehicle's camera resolution, beside the same cell (the same
    seeds) at the sim's default."""
    default = list({e["key"]: e for f in flown if not f.table.sets and
                    f.table.realism == "ideal" for e in f.episodes}.values())
    lines = [f"| world | planner | {SIM_CAMERA} (the sim's default) | {VEHICLE_CAMERA} |",
             "|---|---|---|---|"]
    for f in flown:
        if AT_VEHICLE_CAMERA not in f.table.sets:
            continue
        seeds = set(parse_seeds(f.table.seeds))
        for w in f.table.worlds:
            for planner in f.table.planners:
                for v in f.table.speeds:
                    speed = f" {v:g} m/s" if len(f.table.speeds) > 1 else ""
                    lines.append(f"| `{w}`{speed} | `{planner}` | "
                                 f"{one_cell(default, w, planner, v, seeds)} | "
                                 f"{one_cell(f.episodes, w, planner, v, seeds)} |")
    return "\n".join(lines) + "\n"


def resolution_section(flown: Sequence[Flown]) -> str:
    return (f"\n## At the vehicle's camera resolution\n\nEvery table above flies the "
            f"sim's {SIM_CAMERA} camera (it renders twice as fast);\nthe vehicle's camera is "
            f"{VEHICLE_CAMERA} (`deploy/config/vehicle.toml`, the paper's). The planners\n"
            f"that read the camera, the same seeds, ideal world (`--camera {VEHICLE_CAMERA}`):"
            f"\n\n" + resolution_table(flown))


def write(flown: Sequence[Flown], path: Path, pictures: Path | None) -> None:
    worlds = []
    for f in flown:
        for w in f.table.worlds:
            if w not in worlds:
                worlds.append(w)
    head = git("rev-parse", "--short", "HEAD")
    dirty = " (with uncommitted changes)" if git("status", "--porcelain", "--", "services",
                                                  "sim", "foam_common") else ""
    out = [f"""# Results

Generated {datetime.date.today().isoformat()} at commit `{head}`{dirty} by
`python benchmarks/results.py` (`make results`). Each table was flown by code whose
planners fly their recorded flights (`tests/golden/trajectories.json`) as this commit's
do, bit for bit: the numbers describe the current code. The commit each was flown at is
with its command, at the end. What the worlds, the planners and each number mean:
[evaluation.md](evaluation.md).

A cell is **success (95 % Wilson interval) · speed ratio · ×time over the oracle's** (on
the seeds both reached the goal), then the failures: `coll` collisions, `mover` collisions
with a mover, `t/o` timeouts (60 s), `lost` (25 m outside the world). The speed ratio is
the straight-line distance over (time × commanded speed), successes only. `ideal` is the
world of true pose and instantaneous sensors, `vehicle` the realism profile
(docs/realism.md).
"""]
    if pictures is not None and pictures.exists():  # the document's own folder: this run's
        for old in pictures.glob("*.png"):
            old.unlink()
    for w in worlds:
        out.append(f"\n## `{w}`\n\n" + world_table(w, flown))
        if pictures is not None:
            for f in flown:
                pic = f.out / f"fast_and_safe_{w}.png"
                if w in f.table.worlds and pic.exists() and not f.table.sets and \
                        f.table.realism == "ideal":
                    pictures.mkdir(parents=True, exist_ok=True)
                    shutil.copy(pic, pictures / pic.name)
                    out.append(f"\n![{w}: success against speed ratio]"
                               f"({pictures.name}/{pic.name})\n")
                    break
    if any(f.table.name.startswith("factor-") for f in flown):
        out.append(f"\n## What each realism factor costs\n\nForest, seeds {FACTOR_SEEDS}, "
                   "success · "
                   "speed ratio; each factor alone (`--set realism.<factor>=true`), none, "
                   "and all of them (`--realism vehicle`). A lidar-only planner renders no "
                   "camera, so the camera's factors have no row for it.\n\n" +
                   factor_table(flown))
    if any(AT_VEHICLE_CAMERA in f.table.sets for f in flown):
        out.append(resolution_section(flown))
    out.append("\n## The commands\n\nEach table, as `python benchmarks/results.py --table "
               "NAME` runs it (the commit it was flown at in brackets):\n")
    for f in flown:
        cmd = " ".join(f.table.command(Path("runs/results") / f.table.name))
        out.append(f"\n- **{f.table.name}** ({f.table.about or 'quick'}; `{f.commit}`, "
                   f"{f.date}):\n  `{cmd}`")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--table", action="append", help="fly only this table (repeatable)")
    p.add_argument("--write", action="store_true", help="only write the document")
    p.add_argument("--quick", action="store_true", help="two seeds of a few cells")
    p.add_argument("--runs", default=str(REPO / "runs/results"), help="episodes go here")
    p.add_argument("--out", default=str(REPO / "docs/results.md"), help="the document")
    args = p.parse_args(argv)
    tables = quick() if args.quick else published()
    runs, out = Path(args.runs), Path(args.out)
    if args.table:
        unknown = set(args.table) - {t.name for t in tables}
        if unknown:
            raise SystemExit(f"results.py: no table {', '.join(sorted(unknown))} (one of "
                             f"{', '.join(t.name for t in tables)})")
        tables = [t for t in tables if t.name in args.table]
    if not args.write:
        for t in tables:
            print(f"{t.name}: {' '.join(t.command(runs / t.name))}", flush=True)
            fly(t, runs)
    if args.table and not args.write:
        return 0
    flown = [f for t in (quick() if args.quick else published()) if (f := load(t, runs))]
    missing = [t.name for t in (quick() if args.quick else published())
               if t.name not in {f.table.name for f in flown}]
    if missing:
        print(f"results.py: not flown by today's flight code, left out: {', '.join(missing)}")
    write(flown, out, out.parent / "results")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
