"""docs/results.md's generator, on two seeds of a few cells: it cannot rot."""

from __future__ import annotations

import json
import sys

import pytest

pytestmark = pytest.mark.integration


def test_a_tables_fingerprint_follows_its_planners_recorded_flights_only():
    sys.path.insert(0, "benchmarks")
    import results

    foam, baseline = results.fingerprint(["foam"], False), results.fingerprint(["px4-cp"], False)
    assert foam == results.fingerprint(["lidar-only", "camera-only"], False)  # one mode
    assert len({foam, baseline, results.fingerprint(["foam"], True)}) == 3


def test_the_generator_flies_its_tables_and_writes_the_document(tmp_path):
    sys.path.insert(0, "benchmarks")
    import results

    doc = tmp_path / "docs" / "results.md"
    assert results.main(["--quick", "--runs", str(tmp_path / "runs"), "--out", str(doc)]) == 0
    text = doc.read_text()
    assert "## `pole`" in text and "## What each realism factor costs" in text
    # the vehicle's camera resolution: each cell beside the same seeds at the sim's default
    at_vehicle = text.split("## At the vehicle's camera resolution")[1].split("##")[0]
    row = next(line for line in at_vehicle.splitlines() if line.startswith("| `pole`"))
    assert row.startswith("| `pole` | `lidar-only` | 100 % (34–100)") and row.count("100 %") == 2
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    # a row per planner and world profile; the oracle measures itself at 1
    assert any(r.startswith("| `oracle` | ideal | 100 %") and "×1.00" in r for r in rows)
    assert any(r.startswith("| `lidar-only` | vehicle |") for r in rows)
    # straight flies in two quick tables, the same two seeds: counted once (0 of 2, not 4)
    assert any(r.startswith("| `straight` | ideal | 0 % (0–66)") for r in rows), rows
    assert "foam evaluate --world pole" in text
    stamp = json.loads((tmp_path / "runs" / "forests" / "flown.json").read_text())
    assert stamp["flights"] == results.table_fingerprint(results.quick()[0])
    # episodes of another flight code are not used: the table drops out until flown again
    (tmp_path / "runs" / "baselines" / "flown.json").write_text(
        json.dumps({**stamp, "flights": "0" * 16}))
    results.main(["--quick", "--write", "--runs", str(tmp_path / "runs"), "--out", str(doc)])
    assert "`px4-cp`" not in doc.read_text()
