"""The leg tracker on simulated rollator scans of the walking trials (`hilo eval tracking --walking`)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hilo.algorithms.legtracking import GaitAnalyzer, GaitConfig, TrackerConfig
from hilo.algorithms.legtracking.synth import WalkParams, walking_legs
from hilo.algorithms.walker_world import gait as G
from hilo.algorithms.walker_world import user as U
from hilo.data.trajectory import LASER_PERIOD_S, Trajectory
from hilo.sensing import eval_tracking
from hilo.sensing import tracking_walking as tw

# Two trials of the report split (not tuned on), with knee and ankle markers: normal-speed adults of
# two labs (sample_26: Qualisys, 1.4 m/s; sample_14: 0.8 m/s).
TRIALS = [("sample_26", "Capture0003"), ("sample_14", "sample14")]


def _link_trials(shared_data, tmp_path):
    """A DIR holding the two trials in both layouts: c3d/<folder>/<name>.c3d and pelvis_csv/*.csv."""
    for folder, name in TRIALS:
        d = tmp_path / "c3d" / folder
        d.mkdir(parents=True)
        (d / f"{name}.c3d").symlink_to(shared_data / "walking" / "c3d" / folder / f"{name}.c3d")
    (tmp_path / "pelvis_csv").mkdir()
    for folder, name in TRIALS:
        csv = f"{folder}__{name}.csv"
        (tmp_path / "pelvis_csv" / csv).symlink_to(shared_data / "walking" / "pelvis_csv" / csv)
    return tmp_path


def test_walking_eval_on_two_real_trials_meets_targets(shared_data, tmp_path, json_line):
    root = _link_trials(shared_data, tmp_path)
    assert eval_tracking.main(["--walking", str(root), "--json"]) == 0
    out = json_line()
    m = out["metrics"]
    own, model = m["own_markers"], m["gait_model"]
    # C3D trials with leg markers: own legs; the pelvis CSVs: the gait model.
    assert own["trials_count"] == 2 and model["trials_count"] == 2
    per_trial = {
        k.removeprefix("trials/own_markers/"): v for k, v in m.items() if k.startswith("trials/own_markers/")
    }
    assert set(per_trial) == {f"{a}/{b}" for a, b in TRIALS}
    assert m["own_markers_by_split/report"]["trials_count"] == 2 and "gait_model_by_split/report" in m
    # The targets on trials with their own legs.
    assert own["com_rmse_m"] <= 0.05
    assert own["stride_error_m"] <= 0.05
    assert own["com_rmse_worst_trial_m"] <= 0.05 and own["stride_error_worst_trial_m"] <= 0.05
    assert own["found_frac"] >= 0.97 and own["acquire_max_s"] <= 0.2
    assert own["stride_detected_frac"] == 1.0 and own["strides_matched_count"] >= 4
    for sc in per_trial.values():
        assert sc["strides_matched_count"] == sc["strides_true_count"] >= 2
    # The gait model's legs are tracked too (no target: the model's shins are not the subject's).
    assert model["com_rmse_m"] < 0.1 and model["stride_error_m"] < 0.1
    assert set(out["run"]["shin_source"].values()) == {"ankle-knee", "gait_model"}


def test_discover_names_both_layouts(shared_data, tmp_path):
    root = _link_trials(shared_data, tmp_path)
    src = tw.discover(root)
    assert sorted((s.kind, s.name) for s in src) == sorted(
        [("c3d", f"{a}/{b}") for a, b in TRIALS] + [("csv", f"{a}/{b}") for a, b in TRIALS]
    )
    assert all(s.group.startswith("sample_") for s in src)


def _straight(speed: float, dur: float) -> Trajectory:
    t = np.arange(0.0, dur, LASER_PERIOD_S)
    xy = np.stack([speed * t, np.zeros_like(t)], axis=1)
    return Trajectory(t=t, xy=xy, vxy=np.tile([speed, 0.0], (len(t), 1)), source="synthetic")


@pytest.mark.parametrize("speed", [0.6, 1.2])
def test_stride_error_is_zero_on_a_regular_synthetic_gait(speed):
    """A perfectly regular gait (the gait model on a straight constant-speed path): every mocap stride
    after the tracker's first two steps is found, each within 1 cm."""
    user = U.user_from_trajectory(_straight(speed, 6.0))
    true = user.stride_lengths()
    assert np.ptp(true) < 1e-6  # regular indeed
    run = tw.run_trial(user, TrackerConfig.rollator(), name="synthetic")
    sc = tw.score_run(run)
    assert sc["found_frac"] == 1.0
    assert sc["strides_matched_count"] >= sc["strides_true_count"] - 1  # all but the first
    assert sc["stride_error_m"] < 0.012, sc
    assert sc["stride_max_error_m"] < 0.025
    # The CoM: the model's shin midpoint lies a few cm behind its pelvis; no more than that.
    assert sc["com_rmse_m"] < 0.06


def test_stride_travel_survives_swapped_leg_tracks():
    """The tracker's two leg tracks exchange identities halfway (legs passing in one segment): the gait
    analysis follows the legs by their sides, so strikes keep alternating and strides stay right."""
    p = WalkParams(stride_m=1.0, cadence_hz=0.9, step_width_m=0.15)
    dt = 0.028
    t = np.arange(0.0, 8.0, dt)
    a, b = walking_legs(p, t)
    v = p.stride_m * p.cadence_hz
    com = np.stack([v * t - 0.5 * p.stride_m * 0.75, np.zeros_like(t)], axis=1)  # any steady point
    g = GaitAnalyzer(GaitConfig())
    strides, legs = [], []
    for k in range(t.size):
        la, lb = (a[k], b[k]) if t[k] < 4.0 else (b[k], a[k])  # the swap
        st = g.update(t[k], la, lb, np.array([v, 0.0]), np.zeros(2), np.zeros(2), True, 0.0, com[k])
        legs += [e.leg for e in st.events]
        if st.events and math.isfinite(st.stride_length_m):
            strides.append(st.stride_length_m)
    assert all(x != y for x, y in zip(legs, legs[1:], strict=False))
    assert len(strides) >= 10
    assert np.max(np.abs(np.array(strides) - p.stride_m)) < 0.03


@pytest.mark.parametrize("folder,name", TRIALS)
def test_shins_from_feet_match_the_marker_shins(shared_data, folder, name):
    """For trials without knee markers the shins are built from the feet with the model's offset; on
    trials that have knees, the built shins lie (along the walk) within a few cm of the marker shins,
    far nearer than the heels. (Across, the lateral knee/ankle markers sit outside the leg.)"""
    from hilo.algorithms.walker_world.geometry import heading_from_velocity
    from hilo.data import c3d

    lt = c3d.resample_legs(c3d.load_trial(shared_data / "walking" / "c3d" / folder / f"{name}.c3d"))
    assert lt.shin_source == "ankle-knee"
    ev = G.detect_heel_strikes(lt.t, lt.com, lt.com_v, lt.foot)
    built = G.shin_from_foot(lt.t, lt.com_v, lt.foot, ev.hs)
    th = heading_from_velocity(lt.com_v, 0.1)
    h = np.stack([np.cos(th), np.sin(th)], axis=1)
    err = np.einsum("nkd,nd->nk", built - lt.shin, h)
    heel = np.einsum("nkd,nd->nk", lt.foot - lt.shin, h)
    assert np.sqrt(np.mean(err**2)) < 0.05
    assert np.sqrt(np.mean(err**2)) < 0.5 * np.sqrt(np.mean(heel**2))


def test_a_pelvis_offset_the_laser_cannot_see_is_reported_and_scored_apart():
    """Moving a user's pelvis 15 cm back from the same legs (a crouch-like posture) leaves the legs the
    laser sees as they were (the rollator, which keeps its distance from the pelvis, stands 15 cm further
    back): the CoM RMSE grows by about the offset, `legs_pelvis_along_m` reports it, and the error once
    it is known (`com_rmse_given_offset_m`) stays that of the tracking."""
    user = U.user_from_trajectory(_straight(1.0, 6.0))
    base = tw.score_run(tw.run_trial(user, TrackerConfig.rollator(), name="synthetic"))
    shifted = U.user_from_trajectory(_straight(1.0, 6.0))
    shifted.com = shifted.com - np.array([0.15, 0.0])  # walking along +x: 15 cm behind
    sc = tw.score_run(tw.run_trial(shifted, TrackerConfig.rollator(), name="synthetic"))
    assert sc["legs_pelvis_along_m"] == pytest.approx(base["legs_pelvis_along_m"] + 0.15, abs=1e-9)
    assert sc["com_bias_along_m"] == pytest.approx(base["com_bias_along_m"] + 0.15, abs=0.005)
    assert sc["com_rmse_m"] > base["com_rmse_m"] + 0.08
    assert sc["com_rmse_given_offset_m"] == pytest.approx(base["com_rmse_given_offset_m"], abs=0.005)
    assert base["com_rmse_given_offset_m"] < 0.04
    pooled = tw.pool([base, sc])
    assert pooled["com_rmse_given_offset_m"] == pytest.approx(base["com_rmse_given_offset_m"], abs=0.005)
