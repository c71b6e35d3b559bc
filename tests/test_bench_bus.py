"""`hilo bench bus` runs end to end (few round trips) and ends with the JSON line of the convention."""

from __future__ import annotations

import json
import math

import pytest
from support import spawn

from hilo.tools import bench_bus

pytestmark = pytest.mark.integration


def test_messages_have_the_payload_sizes():
    for label, msg in bench_bus.bench_messages(0).items():
        assert msg.ByteSize() == bench_bus.SIZES[label]


def test_bench_json_line_has_the_metrics():
    proc = spawn(
        ["bench", "bus", "--round-trips", "40", "--warmup", "5", "--rounds", "4", "--json", "--no-recorder"]
    )
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "ratio = typed / bare" in out
    doc = json.loads(out.strip().splitlines()[-1])
    metrics = doc["metrics"]
    for label in bench_bus.SIZES:
        for mode in ("typed", "bare"):
            for q in ("p50", "p99"):
                v = metrics[f"{mode}_{q}_{label}_us"]
                assert math.isfinite(v) and v > 0
        assert metrics[f"p50_{label}_ratio"] == pytest.approx(
            metrics[f"typed_p50_{label}_us"] / metrics[f"bare_p50_{label}_us"]
        )
        assert metrics[f"p99_{label}_ratio"] > 0
        assert len(metrics[f"p50_{label}_per_round_ratio"]) == 4
    assert metrics["round_trips_count"] + metrics["lost_count"] == 6 * 40
    assert doc["run"]["config"]["round_trips"] == 40
    assert doc["run"]["config"]["payload_bytes"] == {"64b": 64, "16kib": 16384, "16kib_floats": 16384}
