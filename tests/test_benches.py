"""`hilo bench planner`, `hilo bench intention` and `hilo bench sensing`, cut short: each runs with the
committed weights or the shared recording, times what it says, and ends with its JSON line."""

from __future__ import annotations

from hilo.intention import bench as bench_intention
from hilo.planner import bench_planner
from hilo.sensing import bench_sensing


def test_bench_planner_times_ticks_per_sample_count(json_line):
    assert bench_planner.main(["--samples", "5", "10", "--reps", "3", "--sizes", "default", "--json"]) == 0
    m = json_line()["metrics"]
    assert sorted(m) == ["default_ns10", "default_ns5"]  # one point per policy size and N_s
    for point in m.values():
        assert point["reps_count"] == 3 and 0 < point["tick_p50_ms"] <= point["tick_p99_ms"]


def test_bench_intention_times_forecasts(json_line):
    assert bench_intention.main(["-n", "20", "--json"]) == 0
    m = json_line()["metrics"]
    assert m["forecasts_count"] == 20
    assert 0 < m["forecast_p50_ms"] <= m["forecast_p99_ms"] <= m["forecast_max_ms"]


def test_bench_sensing_times_every_scan_of_the_recording(shared_data, json_line):
    assert bench_sensing.main(["--json"]) == 0
    m = json_line()["metrics"]
    for part in ("real_245_beams", "rollator_682_beams"):
        s = m[part]
        assert s["scans_count"] > 100
        assert 0 < s["scan_p50_ms"] <= s["scan_p99_ms"] <= s["scan_max_ms"]
