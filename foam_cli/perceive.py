"""``foam perceive camera SOURCE``: run the camera core over recorded footage.

This is how a user tunes the camera on their own footage: it writes per-frame
occupancy, unknown flags and feature counts as JSON, and a picture of occupancy per
sector over time. With ``--speed`` (footage from a camera moving straight ahead, level,
at that speed) the metric depth runs too: per sector the nearest obstacle, the free
distance and the depth confidence, and ``--plot`` also draws them over the last frame
(``OUT_depth.png``: features coloured by range, the sector edges, each sector's
free distance).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from foam_common.config import load_config
from foam_common.frames import Pose
from services.camera.core import CameraCore
from services.camera.sources import FileSource, SourceError

log = logging.getLogger(__name__)


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("sensor", choices=["camera"], help="which perception to run")
    p.add_argument("source", help="a video file or a glob of images (quote it)")
    p.add_argument("--sectors", type=int, default=9, help="number of sectors M (odd)")
    p.add_argument("--fps", type=float, help="frame rate (default: the video's, or 30)")
    p.add_argument("--rotate", type=int, default=0, choices=[0, 90, 180, 270],
                   help="turn each frame counter-clockwise first")
    p.add_argument("--mode", choices=["paper", "foam"], default="foam")
    p.add_argument("--hfov-deg", type=float, default=90.0, help="the camera's horizontal FOV")
    p.add_argument("--json", dest="json_out", metavar="OUT", help="write the results here")
    p.add_argument("--plot", metavar="OUT.png", help="write occupancy over time here")
    p.add_argument("--speed", type=float, default=None, metavar="M/S",
                   help="the camera moved straight ahead, level, at this speed: run the "
                        "metric depth (foam mode) with that motion")
    p.add_argument("--set", action="append", default=[], metavar="camera.FIELD=VALUE")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(overrides=[f"sectors.count={args.sectors}", f"camera.mode={args.mode}",
                                 f"sectors.hfov_deg={args.hfov_deg}", *args.set])
    try:
        source = FileSource(args.source, args.fps, args.rotate)
    except SourceError as exc:
        raise SystemExit(f"foam perceive: {exc}") from None
    if args.speed is not None and (args.mode != "foam" or args.speed <= 0):
        raise SystemExit("foam perceive: --speed needs --mode foam and a speed > 0 m/s")
    core = CameraCore(cfg.camera, cfg.sectors)
    frames = []
    last = None
    for frame in source.frames():
        pose = None
        if args.speed is not None:  # straight, level, along the optical axis (+x, ENU)
            pose = Pose(frame.stamp_ns, np.array([args.speed * frame.stamp_ns / 1e9, 0.0, 0.0]),
                        0.0, 0.0, 0.0)
        occ = core.process(frame.gray, frame.stamp_ns, pose=pose)
        if occ is None:  # the same frame twice
            continue
        row = {"index": frame.index, "stamp_ns": frame.stamp_ns,
               "occupancy": list(occ.occupancy), "unknown": list(occ.unknown),
               "features": list(occ.feature_count)}
        if occ.depth_confidence is not None:
            row.update(nearest_range_m=[_finite(x) for x in occ.nearest_range_m],
                       free_distance_m=[_finite(x) for x in occ.free_distance_m],
                       depth_confidence=list(occ.depth_confidence))
        frames.append(row)
        last = (frame.gray, core.last_depth, occ)
    if not frames:
        raise SystemExit(f"foam perceive: {args.source} gave no frames")
    result = {"frames": frames, "sectors": cfg.sectors.count, "mode": cfg.camera.mode,
              "source": args.source}
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result))
    if args.plot:
        plot_occupancy(result, args.plot)
        if args.speed is not None and last is not None and last[1] is not None:
            plot_depth(last, cfg.sectors.hfov_deg, str(Path(args.plot).with_suffix("")) +
                       "_depth.png")
    occ = np.array([f["occupancy"] for f in frames])
    print(f"{len(frames)} frames, {cfg.sectors.count} sectors ({cfg.camera.mode} mode); "
          f"mean occupancy per sector: {np.round(occ.mean(axis=0), 3).tolist()}")
    return 0


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def plot_depth(last: tuple, hfov_deg: float, out: str) -> None:
    """The last frame with its metric features coloured by range, the sector edges and each
    sector's free distance (``inf``: nothing seen in its corridor)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from foam_common.sectors import centre_bearings_rad, column_of_bearing, edge_bearings_rad

    gray, fd, occ = last
    h, w = gray.shape
    fig, ax = plt.subplots(figsize=(8, 8 * h / w))
    ax.imshow(gray, cmap="gray", vmin=0, vmax=255)
    hfov = np.radians(hfov_deg)
    for b in edge_bearings_rad(occ.sectors, hfov):
        ax.axvline(float(column_of_bearing(b, w, hfov)), color="yellow", lw=0.6, alpha=0.7)
    u, v = fd.pixel_px[:, 0], fd.pixel_px[:, 1]
    m = fd.metric
    sc = ax.scatter(u[m], v[m], c=np.minimum(fd.range_m[m], 20), cmap="turbo_r", s=14,
                    vmin=0, vmax=20)
    ax.scatter(u[~m & fd.consistent], v[~m & fd.consistent], s=6, facecolors="none",
               edgecolors="white", lw=0.5)
    for i, b in enumerate(centre_bearings_rad(occ.sectors, hfov)):
        d = occ.free_distance_m[i]
        ax.text(float(column_of_bearing(b, w, hfov)), h * 0.06,
                "inf" if not np.isfinite(d) else f"{d:.1f}", color="white", ha="center",
                fontsize=8, bbox=dict(facecolor="black", alpha=0.5, lw=0))
    fig.colorbar(sc, ax=ax, label="range [m] (open: lower bound only)", fraction=0.03)
    ax.set_title("metric camera: free distance per sector [m], features by range")
    ax.set_axis_off()
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_occupancy(result: dict, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    occ = np.array([f["occupancy"] for f in result["frames"]])
    t = np.array([f["stamp_ns"] for f in result["frames"]]) / 1e9
    fig, ax = plt.subplots(figsize=(10, 4))
    im = ax.imshow(occ.T, aspect="auto", origin="upper", cmap="magma", vmin=0,
                   vmax=max(0.3, float(occ.max())), extent=(t[0], t[-1] if len(t) > 1 else 1,
                                                            result["sectors"] + 0.5, 0.5))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("sector (1 = leftmost)")
    ax.set_title(f"camera occupancy per sector ({result['mode']} mode)")
    fig.colorbar(im, ax=ax, label="P^C (eq. 1)")
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
