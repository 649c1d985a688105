"""Aggregate metrics of many episodes: success rates with Wilson 95 % intervals."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (good at 0 % and 100 %)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


CELL_KEYS = ("world", "speed_m_s", "planner")


def aggregate(episodes: Iterable[dict]) -> list[dict]:
    """One cell per (world, speed, planner): counts, rate, interval, means; with the
    oracle's episodes among them, each cell's time over the oracle's on the same seeds."""
    cells: dict[tuple, list[dict]] = {}
    oracle: dict[tuple, float] = {}
    for e in episodes:
        cells.setdefault(tuple(e[k] for k in CELL_KEYS), []).append(e)
        if e["planner"] == "oracle" and e["outcome"] == "success":
            oracle[e["world"], e["speed_m_s"], e.get("seed", 0)] = e["time_s"]
    out = []
    for key, eps in sorted(cells.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2])):
        # the means' sums in seed order, whatever order the episodes finished in
        eps = sorted(eps, key=lambda e: e.get("seed", 0))
        n = len(eps)
        succ = [e for e in eps if e["outcome"] == "success"]
        lo, hi = wilson_interval(len(succ), n)

        def mean(vals: Sequence[float]) -> float | None:
            return float(np.mean(vals)) if len(vals) else None

        out.append({
            **dict(zip(CELL_KEYS, key, strict=True)),
            "episodes": n, "successes": len(succ),
            "collisions": sum(e["outcome"] == "collision" for e in eps),
            "mover_collisions": sum(e["outcome"] == "mover-collision" for e in eps),
            "timeouts": sum(e["outcome"] == "timeout" for e in eps),
            "lost": sum(e["outcome"] == "lost" for e in eps),
            "vehicles": eps[0].get("fleet", 1),
            "vehicle_collisions": sum(e["outcome"] == "vehicle-collision" for e in eps),
            "vehicles_arrived": sum(e.get("vehicles_arrived", e["outcome"] == "success")
                                    for e in eps),
            "min_separation_m": min((e["min_separation_m"] for e in eps
                                     if e.get("min_separation_m") is not None), default=None),
            "success_rate": len(succ) / n, "ci_low": lo, "ci_high": hi,
            "mean_time_s": mean([e["time_s"] for e in succ]),
            "mean_path_ratio": mean([e["path_ratio"] for e in succ]),
            "mean_speed_ratio": mean([e.get("speed_ratio", 0.0) for e in succ]),
            "mean_oracle_ratio": mean([e["time_s"] / oracle[o] for e in succ
                                       if (o := (e["world"], e["speed_m_s"],
                                                 e.get("seed", 0))) in oracle]),
            "mean_deviation_m": mean([e["mean_deviation_m"] for e in succ]),
            "min_clearance_m": float(min(e["min_clearance_m"] for e in eps)),
        })
    return out


def markdown_table(cells: Sequence[dict]) -> str:
    head = ("| world | speed [m/s] | planner | episodes | success | 95 % CI | collisions | "
            "mover collisions | timeouts | lost | mean time [s] | speed ratio | "
            "time / oracle | path ratio | mean deviation [m] | min clearance [m] |")
    fleet = any(c.get("vehicles", 1) > 1 for c in cells)
    if fleet:  # a fleet's columns: every vehicle arrived counts as a success
        head += " vehicles | vehicles arrived | vehicle collisions | min separation [m] |"
    rows = [head, "|" + "---|" * (20 if fleet else 16)]

    def f(v: float | None, fmt: str) -> str:
        return "–" if v is None else format(v, fmt)

    for c in cells:
        rows.append(f"| {c['world']} | {c['speed_m_s']:g} | {c['planner']} | {c['episodes']} | "
                    f"{100 * c['success_rate']:.0f} % | {100 * c['ci_low']:.0f}–"
                    f"{100 * c['ci_high']:.0f} % | {c['collisions']} | "
                    f"{c.get('mover_collisions', 0)} | {c['timeouts']} | "
                    f"{c.get('lost', 0)} | {f(c['mean_time_s'], '.1f')} | "
                    f"{f(c.get('mean_speed_ratio'), '.2f')} | "
                    f"{f(c.get('mean_oracle_ratio'), '.2f')} | {f(c['mean_path_ratio'], '.2f')} | "
                    f"{f(c['mean_deviation_m'], '.2f')} | {c['min_clearance_m']:.2f} |")
        if fleet:
            n = c.get("vehicles", 1)
            rows[-1] += (f" {n} | {c.get('vehicles_arrived', 0)} of {n * c['episodes']} | "
                         f"{c.get('vehicle_collisions', 0)} | "
                         f"{f(c.get('min_separation_m'), '.2f')} |")
    return "\n".join(rows) + "\n"
