"""The shape of every `--json` line (DESIGN.md, "Command-line conventions"): `metrics` maps names that
end in their unit to numbers or lists of numbers, or to one level of tables of them. `emit` refuses any
other shape, so each command's test that reads its JSON fails when the command breaks it."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest

from hilo.core.report import check_metric_names, emit, flatten_tables


@pytest.mark.parametrize(
    "metrics",
    [
        {"wall_s": 1.0, "lost_count": 0, "accumulated_cost": [1.0, 0.5]},
        {"kinematic": {"position_rmse_m": 0.41, "evals_count": [3, 4]}},
        {"by_rate/x4": {"latency_p50_ms": np.float64(3.0), "cmd_count": np.int64(5)}},
        {"no_latency_ms": float("nan")},  # no number for it: null in the JSON, said where it is made
        {"per_seed/seed0": {"solved_interaction_s": []}},
    ],
)
def test_the_convention_s_shapes_pass(metrics):
    check_metric_names(metrics)


@pytest.mark.parametrize(
    "metrics, says",
    [
        ({"eth": {"humim": {"ade_m": 0.5}}}, "nested deeper"),  # eth.humim.ade_m
        ({"by_rate": {"x4": {"latency_p50_ms": 3.0}}}, "nested deeper"),
        ({"latency": 3.0}, "unit suffix"),
        ({"table": {"ratio": 1.0}}, "unit suffix"),  # 'ratio' is no '_ratio'
        ({"real_time_lost_count": None}, "not a number"),
        ({"solved_interaction_s": [None]}, "numbers only"),
        ({"c": {"verdict_count": "win"}}, "not a number"),
        ({"ok_count": True}, "not a number"),
        ({"series_s": [[1.0]]}, "numbers only"),
    ],
)
def test_other_shapes_are_refused_by_name(metrics, says):
    with pytest.raises(ValueError, match=says):
        check_metric_names(metrics)
    with pytest.raises(ValueError, match=says):
        emit(metrics, {}, as_json=True, out=io.StringIO())


def test_flatten_tables_names_rows_by_their_path_and_keeps_every_figure():
    nested = {
        "wall_s": 2.0,
        "humim": {
            "overall": {"humim": {"ade_m": 0.1}, "gain": {"ade_gain_pct": 5.0}},
            "per_trial": {"sample_10/TYPE-3": {"hold": {"ade_m": 0.3, "windows_count": 7}}},
        },
        "own_markers": {"com_rmse_m": 0.02, "by_split": {"tune": {"com_rmse_m": 0.03}}},
    }
    flat = flatten_tables(nested)
    assert flat == {
        "wall_s": 2.0,
        "humim/overall/humim": {"ade_m": 0.1},
        "humim/overall/gain": {"ade_gain_pct": 5.0},
        "humim/per_trial/sample_10/TYPE-3/hold": {"ade_m": 0.3, "windows_count": 7},
        "own_markers": {"com_rmse_m": 0.02},
        "own_markers/by_split/tune": {"com_rmse_m": 0.03},
    }
    check_metric_names(flat)
    out = io.StringIO()
    emit(flat, {"config": {}}, as_json=True, out=out)
    doc = json.loads(out.getvalue().splitlines()[-1])
    assert doc["metrics"] == flat and doc["run"] == {"config": {}}
    with pytest.raises(ValueError, match="twice"):
        flatten_tables({"a/b": {"y_m": 2}, "a": {"b": {"x_m": 1}}})


def test_bench_chain_metrics_leave_out_what_was_not_measured_and_say_why():
    """`bench chain --rates 4` printed `real_time_lost_count: null` (1x not run) and, when every rate
    lost a scan, `fastest_no_drop_rate_ratio: null`; now each is present only when measured, and a
    count says whether it was."""
    from hilo.tools.bench_chain import chain_metrics

    row = {"scans_count": 10, "lost_count": 2, "cmd_count": 8, "latency_p50_ms": 3.0}
    m = chain_metrics([{"rate": 4.0, **row}], load=0.5)
    check_metric_names(m)
    assert m["by_rate/x4"] == row and m["real_time_runs_count"] == 0 and m["no_drop_rates_count"] == 0
    assert "real_time_lost_count" not in m and "fastest_no_drop_rate_ratio" not in m
    m = chain_metrics([{"rate": 1.0, **row, "lost_count": 0}, {"rate": 4.0, **row}], load=0.5)
    assert m["real_time_runs_count"] == 1 and m["real_time_lost_count"] == 0
    assert m["no_drop_rates_count"] == 1 and m["fastest_no_drop_rate_ratio"] == 1.0
    none_back = chain_metrics([{"rate": 2.0, **row, "cmd_count": 0, "latency_p50_ms": math.nan}], 0.5)
    check_metric_names(none_back)  # no command came back: no latency, NaN (null), its count 0
