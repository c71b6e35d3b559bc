"""The walker's chain as real processes: replayed scans come back as commands, matched by source stamp."""

from __future__ import annotations

import math

import pytest

from hilo.tools.bench_chain import RECORDING, measure

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_replayed_scans_reach_commands_through_the_chain():
    (row,) = measure([1.0], RECORDING, settle_s=0.0)
    assert row["scans_count"] == 535  # the player lost nothing
    # every stage carries the scan's source stamp: matched counts, not just counts
    assert row["human_count"] >= 0.95 * row["scans_count"]
    assert row["cmd_count"] >= 0.8 * row["scans_count"]  # at least; the bench reports the rest
    assert row["forecast_count"] >= 0.8 * row["scans_count"]
    assert row["lost_count"] + row["no_cmd_user_lost_count"] + row["cmd_count"] == row["scans_count"]
    assert math.isfinite(row["latency_p50_ms"]) and row["latency_p50_ms"] > 0
