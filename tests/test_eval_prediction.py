"""`hilo eval prediction --walking`, on the held-out mocap trials with the committed weights (the
tracked and coupling parts skipped to keep it to seconds)."""

from __future__ import annotations

import pytest

from hilo.intention import eval_prediction


def test_walking_forecasts_are_scored_on_the_same_windows_beside_the_baselines(shared_data, json_line):
    walking = shared_data / "walking" / "pelvis_csv"
    args = ["--walking", str(walking), "--no-tracked", "--no-coupling", "--json"]
    assert eval_prediction.main(args) == 0
    m = json_line()["metrics"]
    overall = {k.removeprefix("humim/overall/"): v for k, v in m.items() if k.startswith("humim/overall/")}
    assert {k for k in m if k.startswith("humim/per_trial/")}  # each held-out trial its rows
    methods = ("humim", "humim_mocap", "constant_velocity", "hold")
    counts = {overall[k]["windows_count"] for k in methods}
    assert len(counts) == 1 and counts.pop() > 100  # every method on the same held-out windows
    for k in methods:
        assert 0 < overall[k]["ade_m"] < overall[k]["fde_m"]  # errors grow over the horizon
    # walking at ~1 m/s, holding the last position is far worse than any forecast of motion
    assert overall["hold"]["ade_m"] > 3 * max(overall[k]["ade_m"] for k in methods[:3])
    cv, hm = overall["constant_velocity"]["ade_m"], overall["humim"]["ade_m"]
    assert overall["humim_vs_constant_velocity"]["ade_gain_pct"] == pytest.approx(100 * (cv - hm) / cv)
    # the model trained on mocap beats constant velocity on held-out mocap, given causal histories (13 %
    # in ADE on an AMD EPYC, 2026-12-25); the deployed one, fine-tuned on the tracker's output, is
    # scored on its own input in the tracked part this test skips
    assert (
        overall["humim_mocap"]["ade_m"] < cv
        and overall["humim_mocap"]["fde_m"] < overall["constant_velocity"]["fde_m"]
    )
