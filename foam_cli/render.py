"""``foam render FILE.mcap OUT.png [--at S]``: the layout's panels drawn from a recording.

For a machine with no viewer (CI, a report, a bug ticket): the camera image at S seconds
with the sector band coloured by the fused occupancy (the chosen sector outlined), the
scene from above (the sim's obstacles, the path so far, the scan and the sector wedges at
S), the speed (vehicle, commanded, cap) and the middle sector's occupancies over the whole
flight, and the log. It reads the raw envelopes, not the Foxglove views, so it draws what
the services exchanged. Needs matplotlib (the ``sim`` extra).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from foam_cli.replay import ReadReport, read_envelopes
from foam_common import messages as m
from foam_common.codec import DecodeError, decode
from foam_common.frames import enu_from_flu
from services.recorder import core


def add_render_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="an MCAP recording")
    p.add_argument("out", help="the PNG to write")
    p.add_argument("--at", type=float, default=None,
                   help="the moment shown [s into the recording] (default: the middle)")
    p.add_argument("--log-level", default="WARNING")


def _load(path: str) -> tuple[list[tuple[float, str, object]], ReadReport]:
    report = ReadReport()
    rows = []
    for env in read_envelopes(path, report):
        try:
            msg = decode(env.payload)
        except DecodeError:
            continue
        rows.append((env.log_time_ns, env.key, msg))
    t0 = rows[0][0] if rows else 0
    return [((t - t0) / 1e9, k, msg) for t, k, msg in rows], report


def run_render(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon, Rectangle

    rows, report = _load(args.file)
    if not rows:
        raise SystemExit(f"foam render: {args.file}: no FOAM envelopes"
                         + (f" ({report.error})" if report.error else ""))
    end = rows[-1][0]
    at = end / 2 if args.at is None else min(max(args.at, 0.0), end)

    def last(kind: type, before: float = at, source: str | None = None):
        best = None
        for t, _k, msg in rows:
            if t > before:
                break
            if isinstance(msg, kind) and (source is None or msg.source == source):
                best = msg
        return best

    states = [(t, s) for t, _k, s in rows if isinstance(s, m.VehicleState)]
    fig = plt.figure(figsize=(15, 9))
    grid = fig.add_gridspec(2, 3, height_ratios=[1.4, 1])
    # ---------------------------------------------------------------- camera
    ax = fig.add_subplot(grid[0, 0])
    image, decision = last(m.Image), last(m.PlannerDecision)
    if image is not None:
        frame = image.to_array()
        ax.imshow(frame, cmap="gray", vmin=0, vmax=255)
        if decision is not None:
            h = image.height_px
            cols = core.sector_boundary_columns(len(decision.fused_occupancy), image.width_px,
                                                image.hfov_rad)
            top = max(max(decision.fused_occupancy), 1e-9)
            for k in range(len(cols) - 1):
                rgba = core.occupancy_rgba(decision.fused_occupancy[k] / top,
                                           decision.blocked[k], 0.55)
                ax.add_patch(Rectangle((cols[k], 0.88 * h), cols[k + 1] - cols[k], 0.12 * h,
                                       facecolor=rgba, edgecolor="white" if
                                       k == decision.chosen_sector else rgba,
                                       linewidth=2.5 if k == decision.chosen_sector else 0.5))
                ax.axvline(cols[k], color="white", alpha=0.4, linewidth=0.8)
    ax.set_title(f"/camera/image + /camera/annotations at {at:.1f} s")
    ax.axis("off")
    # ---------------------------------------------------------------- scene from above
    ax = fig.add_subplot(grid[0, 1:])
    started = last(m.EpisodeControl, end)
    if started is not None:
        try:
            from sim.worlds import build_world

            w = build_world(started.world, started.world_seed)
            for c in w.cylinders:
                ax.add_patch(Circle((c.x_m, c.y_m), c.radius_m, color="#7a5230"))
            for b in w.boxes:
                ax.add_patch(Rectangle((b.x_m - b.size_x_m / 2, b.y_m - b.size_y_m / 2),
                                       b.size_x_m, b.size_y_m,
                                       angle=math.degrees(b.yaw_rad), rotation_point="center",
                                       color="#9bd" if b.lidar_transparent else "#a55"))
            ax.plot(*w.goal_xy_m, "g*", markersize=16)
        except (ImportError, ValueError, OSError):
            pass
    path = np.array([s.position_enu_m[:2] for t, s in states if t <= at])
    full = np.array([s.position_enu_m[:2] for _, s in states])
    if len(full):
        ax.plot(full[:, 0], full[:, 1], color="#9cf", linewidth=1, label="whole flight")
    if len(path):
        ax.plot(path[:, 0], path[:, 1], color="#1769d2", linewidth=2.5, label=f"to {at:.1f} s")
    state, scan, command = last(m.VehicleState), last(m.LidarScan), last(m.VelocityCommand)
    if state is not None:
        rot = enu_from_flu(state.roll_rad, state.pitch_rad, state.yaw_rad)
        origin = np.array(state.position_enu_m)
        if scan is not None:
            r = np.asarray(scan.ranges_m, dtype=np.float64)
            a = scan.angle_min_rad + scan.angle_increment_rad * np.arange(len(r))
            ok = np.isfinite(r) & (r > 0) & (r < 30)
            pts = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], 1)[ok]
            world_pts = pts @ rot.T + origin
            ax.scatter(world_pts[:, 0], world_pts[:, 1], s=3, c="#e33", label="/lidar/scan")
        if decision is not None:
            for pts, rgba in core.sector_wedges(decision.fused_occupancy, decision.blocked,
                                                image.hfov_rad if image else math.pi / 2):
                world_pts = pts @ rot.T + origin
                for i in range(0, len(world_pts), 3):
                    ax.add_patch(Polygon(world_pts[i:i + 3, :2], facecolor=rgba,
                                         edgecolor="none"))
        if command is not None:
            length = max(1.0, command.speed_m_s)
            ax.arrow(origin[0], origin[1], length * math.cos(command.course_rad),
                     length * math.sin(command.course_rad), width=0.12, color="black",
                     length_includes_head=True, label="command")
        ax.set_xlim(origin[0] - 12, origin[0] + 22)
        ax.set_ylim(origin[1] - 10, origin[1] + 10)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    ax.set_title("3-D panel from above: /world, /vehicle/path, /lidar/scan, /planner/sectors")
    # ---------------------------------------------------------------- plots
    ax = fig.add_subplot(grid[1, 0])
    ax.plot([t for t, _ in states], [math.hypot(*s.velocity_enu_m_s[:2]) for _, s in states],
            label="vehicle")
    cmds = [(t, c) for t, _k, c in rows if isinstance(c, m.VelocityCommand)]
    ax.plot([t for t, _ in cmds], [c.speed_m_s for _, c in cmds], label="commanded")
    decs = [(t, d) for t, _k, d in rows if isinstance(d, m.PlannerDecision)]
    ax.plot([t for t, _ in decs], [d.speed_cap_m_s for _, d in decs], "--", label="cap")
    _time_axes(ax, at, "speed [m/s]")
    ax = fig.add_subplot(grid[1, 1])
    if decs:
        mid = len(decs[0][1].fused_occupancy) // 2
        ax.plot([t for t, _ in decs], [d.fused_occupancy[mid] for _, d in decs], label="fused")
        for source in ("camera", "lidar"):
            occ = [(t, o) for t, _k, o in rows if isinstance(o, m.SectorOccupancy) and
                   o.source == source]
            ax.plot([t for t, _ in occ], [o.occupancy[mid] for _, o in occ], alpha=0.7,
                    label=f"{source} (eq. {1 if source == 'camera' else 2})")
    _time_axes(ax, at, "occupancy of the middle sector")
    ax = fig.add_subplot(grid[1, 2])
    ax.axis("off")
    lines = []
    for t, _k, msg in rows:
        if isinstance(msg, m.LinkStatus):
            lines.append(f"{t:6.1f} s  link {msg.link}: {msg.reason[:50]}")
        elif isinstance(msg, m.EpisodeResult):
            lines.append(f"{t:6.1f} s  {msg.outcome} in {msg.time_s:.1f} s, clearance "
                         f"{msg.min_clearance_m:.2f} m")
        elif isinstance(msg, m.EpisodeControl):
            lines.append(f"{t:6.1f} s  episode {msg.world} seed {msg.world_seed}")
    if decision is not None:
        lines.append(f"at {at:.1f} s: {decision.mode}, {decision.sensors}: {decision.reason[:40]}")
    ax.text(0, 1, "\n".join(lines[-16:]) or "(no log)", va="top", family="monospace",
            fontsize=8)
    ax.set_title("/log")
    fig.suptitle(f"{args.file}: {end:.1f} s recorded"
                 + (f" (truncated: {report.error})" if report.error else ""))
    fig.tight_layout()
    fig.savefig(args.out, dpi=90)
    print(f"foam render: {args.out} ({at:.1f} s of {end:.1f} s)")
    return 0


def _time_axes(ax, at: float, title: str) -> None:
    """A plot over the flight, the moment shown marked."""
    ax.axvline(at, color="gray", linewidth=0.8)
    ax.set_xlabel("time [s]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
