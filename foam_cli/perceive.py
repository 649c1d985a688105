"""``foam perceive camera SOURCE``: run the camera core over recorded footage.

This is how a user tunes the camera on their own footage: it writes per-frame
occupancy, unknown flags and feature counts as JSON, and a picture of occupancy per
sector over time.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from foam_common.config import load_config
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
    p.add_argument("--set", action="append", default=[], metavar="camera.FIELD=VALUE")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(overrides=[f"camera.sectors={args.sectors}",
                                 f"lidar.sectors={args.sectors}", f"camera.mode={args.mode}",
                                 f"camera.hfov_deg={args.hfov_deg}",
                                 f"lidar.hfov_deg={args.hfov_deg}", *args.set])
    try:
        source = FileSource(args.source, args.fps, args.rotate)
    except SourceError as exc:
        raise SystemExit(f"foam perceive: {exc}") from None
    core = CameraCore(cfg.camera)
    frames = []
    for frame in source.frames():
        occ = core.process(frame.gray, frame.stamp_ns)
        frames.append({"index": frame.index, "stamp_ns": frame.stamp_ns,
                       "occupancy": list(occ.occupancy), "unknown": list(occ.unknown),
                       "features": list(occ.feature_count)})
    if not frames:
        raise SystemExit(f"foam perceive: {args.source} gave no frames")
    result = {"frames": frames, "sectors": cfg.camera.sectors, "mode": cfg.camera.mode,
              "source": args.source}
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(result))
    if args.plot:
        plot_occupancy(result, args.plot)
    occ = np.array([f["occupancy"] for f in frames])
    print(f"{len(frames)} frames, {cfg.camera.sectors} sectors ({cfg.camera.mode} mode); "
          f"mean occupancy per sector: {np.round(occ.mean(axis=0), 3).tolist()}")
    return 0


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
