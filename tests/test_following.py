"""Following: demonstrations and their ground truth, policy training, the committed policy, and a
short closed loop on a held-out trial."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from hilo.algorithms.walker_world.base import BaseState, integrate
from hilo.data import splits
from hilo.planner import demonstrations as D
from hilo.planner.standins import NoisyTruthTracker, cv_forecast, stride_coupling


def _demo(name_prefix: str, profile: str = "normal", source: str = "standin") -> D.Demo:
    src = next(s for s in D.walking_sources() if s.name.startswith(name_prefix))
    return D.make_demo(src, profile, D.DemoConfig(input=source))


def test_split_is_by_trial_and_track(shared_data):
    train = {s.name for s in D.walking_sources("train")}
    test = {s.name for s in D.walking_sources("test")}
    assert test == set(D.WALKING_HOLDOUT) and not train & test and len(train) == 10
    assert not splits.shared_subjects(train, test)  # by subject: no test walk's subject trains
    from hilo.data import ethucy

    cfg = D.DemoConfig()
    tracks = [t for t in ethucy.load_file(ethucy.raw_file("students003.txt"), 5) if D.usable_track(t, cfg)]
    held = [D.ethucy_held_out(t, cfg.ethucy_test_frac) for t in tracks]
    assert 0.1 < np.mean(held) < 0.3  # by track: every window of a track is on one side
    assert all(t.duration_s >= 8.0 and t.path_length_m >= 5.0 for t in tracks)


def test_eval_held_out_tracks_are_unseen_by_the_intention_models_too(shared_data):
    """The held-out ETH/UCY tracks of `eval following`: held out of the policy (hash split) and their
    pedestrians absent from raw/train, which HuMIM and the coupling model trained on."""
    from hilo.data import ethucy

    held = D.ethucy_sources("test")
    unseen = D.ethucy_sources("test", unseen_by_intention=True)
    assert 0 < len(unseen) < len(held) and {s.name for s in unseen} <= {s.name for s in held}
    for s in unseen:
        train_file = s.file.parent.parent / "train" / f"{s.file.stem}_train.txt"
        ped = int(s.name.split(":ped")[1].split(":")[0])
        assert ped not in {t.ped_id for t in ethucy.load_file(train_file, min_steps=1)}
    # the policy's training tracks do not change
    assert [s.name for s in D.ethucy_sources("train", unseen_by_intention=True)] == [
        s.name for s in D.ethucy_sources("train")
    ]


def test_reference_velocities_integrate_back_to_the_reference_path(shared_data):
    d = _demo("sample_09")
    r = d.ref
    # full planar velocity (forward v, the reference's small sideways part, w): back to the path
    th = np.unwrap(r.pose[:, 2])
    vel = np.stack(
        [r.v * np.cos(th) - r.v_lateral * np.sin(th), r.v * np.sin(th) + r.v_lateral * np.cos(th)], 1
    )
    xy = r.pose[0, :2] + np.concatenate(
        [[[0, 0]], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * np.diff(r.t)[:, None], 0)]
    )
    assert np.max(np.hypot(*(xy - r.pose[:, :2]).T)) < 0.02
    thi = th[0] + np.concatenate([[0], np.cumsum(0.5 * (r.w[1:] + r.w[:-1]) * np.diff(r.t))])
    assert np.max(np.abs(thi - th)) < 0.02
    # the unicycle alone (v, w), which is what the policy learns: close, the residual is the
    # reference's sideways sway, which a unicycle cannot follow
    s = BaseState(*r.pose[0])
    uni = [r.pose[0, :2]]
    for k in range(len(r.t) - 1):
        s = integrate(s, 0.5 * (r.v[k] + r.v[k + 1]), 0.5 * (r.w[k] + r.w[k + 1]), r.t[k + 1] - r.t[k])
        uni.append([s.x, s.y])
    assert np.max(np.hypot(*(np.array(uni) - r.pose[:, :2]).T)) < 0.2


@pytest.mark.parametrize("source", ["standin", "forecast"])
def test_windows_are_in_the_reference_frame(shared_data, source):
    d = _demo("sample_03__gait-raw", source=source)
    X, Y = D.windows(d, 10, 1)
    assert X.shape[1:] == (10, 4) and Y.shape[1:] == (10, 2) and len(X) == len(Y)
    # the user walks behind the rollator, towards it: x < 0, forward velocity > 0
    assert np.all(X[:, 0, 0] < -0.3) and np.median(X[:, :, 2]) > 0.8
    t = int(np.flatnonzero(np.isfinite(d.views).all(axis=(1, 2)))[0])  # X[0] is the first window seen
    assert np.allclose(Y[0, :, 0], d.ref.v[t : t + 10]) and np.allclose(Y[0, :, 1], d.ref.w[t : t + 10])
    # the robot sees the tracker's estimates, not the truth, and the policy gets their forecasts
    err = d.estimates[:, 0] - d.user.com[:, 0]
    assert np.isfinite(err).mean() > 0.9 and 0.005 < np.nanstd(err) < 0.1
    w = np.isfinite(d.views).all(axis=(1, 2))
    assert w.mean() > 0.7  # from the tracker's first full history on
    assert np.isfinite(X).all()
    t = int(np.flatnonzero(w)[5])  # a forecast of the next 10 states: near them, not the same
    assert np.max(np.hypot(*(d.views[t, :, :2] - d.user.com[t + 1 : t + 11]).T)) < 0.25


def test_corrective_windows_return_to_the_reference_with_its_own_lag(shared_data):
    """Corrective copies: the reference's own windows first, unchanged; then the same states seen from
    a pose shifted along the heading and turned, labelled with the reference's return at its lag."""
    d = _demo("sample_03__gait-raw")
    X0, Y0 = D.windows(d, 10, 1)
    cfg = D.DemoConfig(
        corrective_copies=2,
        corrective_along_std_m=0.3,
        corrective_heading_std_rad=0.05,
        corrective_lateral_std_m=0.0,
        corrective_label="lag",
    )
    X, Y = D.windows(d, 10, 1, cfg, seed=3)
    m = len(X0)
    assert X.shape == (3 * m, 10, 4) and np.array_equal(X[:m], X0) and np.array_equal(Y[:m], Y0)
    # recover each copy's offsets from what the robot sees: the user's first state, shifted
    tau, dt = cfg.reference.tau_s, float(np.median(np.diff(d.user.t)))
    decay = np.exp(-np.arange(10) * dt / tau)
    for c in (1, 2):
        Xc, Yc = X[c * m : (c + 1) * m], Y[c * m : (c + 1) * m]
        dth = -(np.arctan2(Xc[:, 0, 3], Xc[:, 0, 2]) - np.arctan2(X0[:, 0, 3], X0[:, 0, 2]))
        # the user's velocity turns by -dtheta in the turned frame; the along shift moves x by -along
        assert np.allclose(Yc[:, :, 1], Y0[:, :, 1] - (dth[:, None] * decay) / tau, atol=2e-3)
        ahead = Yc[:, 0, 0] < Y0[:, 0, 0] * np.cos(dth) - 1e-6  # slower: the robot starts ahead
        assert 0.3 < ahead.mean() < 0.7
        assert np.all(np.abs(Yc[:, :, 0] - Y0[:, :, 0]) < 5 * 0.3 / tau)
    # an ahead copy (user farther behind in x) is told to slow down, a lagging one to speed up
    xshift = X[m : 2 * m, 0, 0] - X0[:, 0, 0]  # ~ -along (for small turns)
    dv = Y[m : 2 * m, 0, 0] - Y0[:, 0, 0]
    assert np.corrcoef(xshift, dv)[0, 1] > 0.95


def test_tracking_labels_steer_a_sideways_offset_back_onto_the_reference():
    """Kanayama labels on a reference walking straight along x at 1 m/s then turning at 0.4 rad/s:
    a robot started 0.2 m to the left turns right, one started 0.1 m behind speeds up, one turned
    left turns right; rolled out with their own labels all three end on the reference, and the
    labels stay within the planner's bounds."""
    dt, n = 0.028, 260
    w_ref = np.where(np.arange(n) < 100, 0.0, 0.4)
    th = np.concatenate([[0.0], np.cumsum(w_ref[:-1] * dt)])
    xy = np.zeros((n, 2))
    for k in range(1, n):
        mid = th[k - 1] + 0.5 * w_ref[k - 1] * dt
        xy[k] = xy[k - 1] + dt * np.array([np.cos(mid), np.sin(mid)])
    ref = np.column_stack([xy, th])
    vw = np.column_stack([np.ones(n), w_ref])
    starts = np.zeros(3, dtype=int)
    pose0 = np.array([[0.0, 0.2, 0.0], [-0.1, 0.0, 0.0], [0.0, 0.0, 0.3]])
    horizon = 240
    Y = D.tracking_labels(pose0, ref, vw, starts, horizon, dt, (1.5, 4.0, 4.0))
    assert Y.shape == (3, horizon, 2)
    assert Y[0, 0, 1] < -0.5 and Y[2, 0, 1] < -0.5  # left of the path / turned left: turn right
    assert Y[1, 0, 0] > 1.1  # behind: faster than the reference's 1 m/s
    assert abs(Y[1, 0, 1]) < 1e-9  # straight behind: no turn
    lo, hi = D.LABEL_V_RANGE
    assert (Y[..., 0] >= lo).all() and (Y[..., 0] <= hi).all() and (np.abs(Y[..., 1]) <= D.LABEL_W_MAX).all()
    x = pose0.copy()
    for k in range(horizon):
        v, w = Y[:, k, 0], Y[:, k, 1]
        mid = x[:, 2] + 0.5 * w * dt
        x[:, 0] += v * dt * np.cos(mid)
        x[:, 1] += v * dt * np.sin(mid)
        x[:, 2] += w * dt
    err = x - ref[horizon]
    assert np.abs(err[:, :2]).max() < 0.02 and np.abs(err[:, 2]).max() < 0.05


def test_corrective_copies_with_a_sideways_offset_see_the_user_shifted_and_are_tracking_labelled(shared_data):
    """A copy moved sideways sees its user moved the other way, and its first label is the tracking
    law's own turn back towards the path; the lag's labels refuse a sideways offset."""
    d = _demo("sample_03__gait-raw")
    X0, Y0 = D.windows(d, 10, 1)
    cfg = D.DemoConfig(
        corrective_copies=1,
        corrective_along_std_m=0.0,
        corrective_heading_std_rad=0.0,
        corrective_lateral_std_m=0.2,
        corrective_label="tracking",
    )
    X, Y = D.windows(d, 10, 1, cfg, seed=5)
    m = len(X0)
    assert np.array_equal(X[:m], X0) and np.array_equal(Y[:m], Y0)
    lateral = X0[:, 0, 1] - X[m:, 0, 1]  # the robot moved left by d: the user appears d to its right
    assert lateral.std() > 0.1
    # the first step's label is the law itself: no along or heading error, e_y = -offset, so
    # v = v_r and w = w_r - v_r k_y offset (left of the path: turn right), within the bounds
    k_y = cfg.corrective_gains[1]
    v_r, w_r = Y0[:, 0, 0].astype(float), Y0[:, 0, 1].astype(float)
    assert np.allclose(Y[m:, 0, 0], np.clip(v_r, *D.LABEL_V_RANGE), atol=1e-5)
    w_law = np.clip(w_r - v_r * k_y * lateral, -D.LABEL_W_MAX, D.LABEL_W_MAX)
    assert np.allclose(Y[m:, 0, 1], w_law, atol=1e-4)
    assert (
        np.sign(Y[m:, 0, 1] - w_r)[np.abs(lateral) > 0.05] == -np.sign(lateral[np.abs(lateral) > 0.05])
    ).mean() > 0.9
    with pytest.raises(ValueError, match="tracking"):
        D.windows(d, 10, 1, dataclasses.replace(cfg, corrective_label="lag"), seed=5)


def test_corrective_copies_train_only(shared_data, monkeypatch):
    """The held-out windows score the reference's own behaviour: no corrective copies there."""
    seen = []
    windows, sources = D.windows, D.walking_sources
    monkeypatch.setattr(D, "walking_sources", lambda split: sources(split)[:1])
    monkeypatch.setattr(D, "ethucy_sources", lambda split, cfg: [])

    def spy(demo, horizon, stride, cfg=None, seed=0):
        seen.append(cfg)
        return windows(demo, horizon, stride, cfg, seed)

    monkeypatch.setattr(D, "windows", spy)
    cfg = D.DemoConfig(corrective_copies=1, profiles=("normal",))
    tr, te = D.build_split("train", cfg, progress=False), D.build_split("test", cfg, progress=False)
    assert seen == [cfg, None]
    n_train = len(
        windows(D.make_demo(sources("train")[0], "normal", cfg, seed=cfg.seed), 10, cfg.window_stride)[0]
    )
    assert len(tr.X) == 2 * n_train and len(te.X) > 0


@pytest.mark.slow
def test_robot_does_not_turn_round_in_front_of_a_user_who_froze(shared_data):
    """A training track under the freezing profile, closed loop with the real perception: the robot
    overshoots when the user stops dead (it brakes within its limit). With the deployed planner (the
    stop among its candidates, the heading corridor) it waits facing the walk; with neither, it turned
    round towards its goal behind it, spun back when the user set off and lost them (3.6 m position
    RMSE on an Intel Xeon, 4.6 m on an AMD EPYC; the corridor alone held it on the first machine and
    not on the second, where every sample of the policy kept turning). That was the policy trained
    before its demonstrations had corrective copies; the committed one turns back to its user, and
    without the guards it held this run too (0.44 m, AMD EPYC): the guards' own behaviour is tested
    in test_planner, and here the deployed planner must keep this user."""
    from hilo.planner import eval_following as E
    from hilo.planner.gains import load_kinematic_gains
    from hilo.planner.train_policy import load_policy

    torch.set_num_threads(1)
    src = next(s for s in D.ethucy_sources("train") if s.name == "students001:ped361:f1000")
    deployed = E.deployed_planner_config(E.DEPLOYED_PLANNER)
    assert deployed.heading_limit_rad > 0 and deployed.include_stop
    policy, gains = load_policy(), load_kinematic_gains()
    # run seed 39: the run's index in training_subset(8, 3, ethucy_every_profile=True), where the
    # failure was measured (students001 ped 361 under freezing), so this is that very run
    torch.manual_seed(39)
    run = E.closed_loop(
        src.traj, "freezing", E.make_planner("policy_mpc", policy, gains, 0, deployed), seed=39
    )
    rmse = float(np.sqrt(np.mean(run.pos_err**2)))
    assert rmse < 0.6, rmse


def test_standins():
    f = cv_forecast(np.array([0.0, 0.0, 1.0, 0.5]), 10, 0.028)
    assert np.allclose(f[-1, :2], [0.28, 0.14]) and np.allclose(f[:, 2:], [1.0, 0.5])
    assert np.allclose(stride_coupling(0.45, 3), [[0.6, 0.0]] * 3)
    assert stride_coupling(2.0, 1)[0, 0] == pytest.approx(0.9)  # clipped as the reference clips
    # the reference's own rule, whatever its constants
    from hilo.algorithms.walker_world.reference import ReferenceConfig, ideal_separation

    ref = ReferenceConfig(offset_m=0.1, min_sep_m=0.5, max_sep_m=0.7)
    for step in (0.0, 0.3, 0.45, 0.55, 0.6, 0.65, 2.0):
        assert stride_coupling(step, 2, ref)[:, 0] == pytest.approx([float(ideal_separation(step, ref))] * 2)


@pytest.mark.slow
def test_tiny_training_lowers_l1(shared_data):
    from hilo.planner.train_policy import l1, train

    cfg = D.DemoConfig()
    sets = []
    for names in (("sample_03__gait-raw", "sample_06", "sample_09"), ("sample_04",)):
        xs, ys = zip(*(D.windows(_demo(n, p), 10, 1) for n in names for p in ("normal", "slow")), strict=True)
        sets.append(D.DemoSet(np.concatenate(xs), np.concatenate(ys), list(names), []))
    torch.manual_seed(0)
    torch.set_num_threads(1)
    from hilo.models.policy import FollowPolicy

    layers = [["fc", 32], ["lstm", 16]]
    X, Y = torch.as_tensor(sets[1].X), torch.as_tensor(sets[1].Y)
    scale_in = torch.as_tensor(sets[0].X).reshape(-1, 4).std(0).tolist()
    scale_out = torch.as_tensor(sets[0].Y).reshape(-1, 2).std(0).tolist()
    before = l1(FollowPolicy(layers, input_scale=scale_in, output_scale=scale_out), X, Y)[0]
    model, info = train(layers, sets[0], sets[1], epochs=8, batch=64, progress=False)
    assert info["metrics"]["test_l1_cost"] < 0.7 * before
    assert info["loss_history"][-1] < info["loss_history"][0]
    # the paper's recipe: Adam at 1e-3, divided by 10 at half the epochs
    assert info["lr_history"] == pytest.approx([1e-3] * 4 + [1e-4] * 4)
    assert cfg.horizon == 10


def test_committed_policy_loads_through_verify():
    from hilo.models import weights
    from hilo.models.policy import build
    from hilo.planner.train_policy import WEIGHTS_DIR, load_policy

    pkg = weights.load(WEIGHTS_DIR, "policy")
    assert len(pkg.safetensors) < 5e6
    assert pkg.metrics["test_l1_cost"] > 0 and "data_files" in pkg.meta
    policy = load_policy()
    out = policy(torch.zeros(1, 10, 4))
    assert out.shape == (1, 10, 2) and torch.isfinite(out).all()
    pkg.safetensors = pkg.safetensors[:-8] + b"\0" * 8
    with pytest.raises(weights.WeightsRejected):
        weights.verify(pkg, build, expected_model="policy")


@pytest.mark.slow
def test_closed_loop_policy_mpc_keeps_separation_on_a_held_out_trial(shared_data):
    from hilo.planner.eval_following import closed_loop, load_kinematic_gains, make_planner, rmse
    from hilo.planner.train_policy import load_policy

    torch.set_num_threads(1)
    src = next(s for s in D.walking_sources("test") if s.name.startswith("sample_10"))
    run = closed_loop(src.traj, "normal", make_planner("policy_mpc", load_policy(), load_kinematic_gains()))
    m = rmse([run])
    assert len(run.sep_err) > 150
    assert np.max(np.abs(run.sep_err)) < 0.3 and m["separation_rmse_m"] < 0.15
    assert m["position_rmse_m"] < 0.3


def test_noisy_truth_tracker_is_not_the_truth():
    class Tr:
        user_com = np.array([1.0, 2.0])
        user_v = np.array([1.0, 0.0])
        heel_strikes = []

    t = NoisyTruthTracker(0.028, seed=0)
    errs = np.array([t.update(Tr)[0] - [1, 2, 1, 0] for _ in range(2000)])
    assert 0.015 < errs[:, 0].std() < 0.05 and 0.04 < errs[:, 2].std() < 0.12


def test_eval_following_pools_seeds_and_lists_each(shared_data, json_line):
    """`hilo eval following --seeds 2`: the table pools both seeds' runs, each seed's own figures are
    in the run record, and the runs of different seeds differ (their draws never coincide)."""
    from hilo.data.paths import data_path
    from hilo.planner.eval_following import main

    walking = data_path("walking", "pelvis_csv")
    args = ["--walking", str(walking), "--profile", "ataxic", "--modes", "kinematic", "--max-seconds", "3"]
    assert main([*args, "--seeds", "2", "--json"]) == 0
    out = json_line()
    m = out["metrics"]
    assert out["run"]["seeds"] == [0, 1] and {k for k in m if k.startswith("per_seed/")} == {
        "per_seed/0/kinematic",
        "per_seed/1/kinematic",
    }
    assert not {"per_seed", "by_profile", "comparison", "planner_tick", "wall_s"} & set(out["run"])
    assert m["walks_count"] == len(out["run"]["walks"]) and m["wall_s"] > 0
    assert m["planner_tick/kinematic"]["p50_ms"] <= m["planner_tick/kinematic"]["p99_ms"]
    assert m["by_profile/ataxic/kinematic"] == pytest.approx(m["kinematic"])  # one profile: the pool
    pooled = m["kinematic"]["position_rmse_m"]
    s0, s1 = (m[f"per_seed/{k}/kinematic"]["position_rmse_m"] for k in ("0", "1"))
    assert s0 != s1 and min(s0, s1) <= pooled <= max(s0, s1)
    # the run names what the numbers turn on besides the walks, with their hashes
    named = {Path(f).name for f in out["run"]["files"]}
    assert {
        "policy.safetensors",
        "humim.safetensors",
        "coupling.safetensors",
        "kinematic_gains.json",
    } <= named
    assert main([*args, "--json"]) == 0  # one seed: seed 0 alone, as before
    one = json_line()
    assert one["metrics"]["kinematic"]["position_rmse_m"] == pytest.approx(s0)


def test_eval_following_states_each_verdict_with_its_interval(shared_data, json_line, capsys):
    """policy_mpc against each baseline run, per profile and column: the ratio of the table's own
    RMSEs, its bootstrap interval over the walks, and the verdict, in the text and the run record."""
    from hilo.data.paths import data_path
    from hilo.planner.eval_following import main

    walking = data_path("walking", "pelvis_csv")
    args = ["--walking", str(walking), "--modes", "policy_mpc", "kinematic", "--max-seconds", "2"]
    assert main([*args, "--json"]) == 0
    out = json_line()
    m = out["metrics"]
    cells = {metric: m[f"comparison/normal/kinematic/{metric}"] for metric in m["policy_mpc"]}
    for metric, mine in m["policy_mpc"].items():
        c = cells[metric]
        assert c["rmse_ratio"] == pytest.approx(mine / m["kinematic"][metric])
        assert c["ci95_low_ratio"] <= c["rmse_ratio"] <= c["ci95_high_ratio"]
        assert c["win_count"] == (c["rmse_ratio"] < 1.0) and c["loss_count"] == (c["rmse_ratio"] > 1.0)
        clear = c["ci95_high_ratio"] < 1.0 if c["win_count"] else c["ci95_low_ratio"] > 1.0
        assert c["clear_count"] == clear
    assert not any(k.startswith("comparison/normal/imitation") for k in m)  # not run
    assert main(args) == 0
    won = sum(c["rmse_ratio"] < 1.0 for c in cells.values())
    assert f"policy_mpc beats kinematic in {won} of 4 cells" in capsys.readouterr().out


def test_eval_following_scores_against_the_swaying_reference_when_asked(shared_data, json_line):
    """`--swaying-reference`: the same closed loops scored against the reference rollator that turns
    with the pelvis's sway (the walking direction its instantaneous velocity), not the sway-free
    default; the ataxic profile's sway turns that one, so the turn-rate error rises, and the run record
    names the reference scored against."""
    from hilo.data.paths import data_path
    from hilo.planner.eval_following import main

    walking = data_path("walking", "pelvis_csv")
    args = ["--walking", str(walking), "--profile", "ataxic", "--modes", "kinematic", "--max-seconds", "3"]
    assert main([*args, "--json"]) == 0
    free = json_line()
    assert main([*args, "--swaying-reference", "--json"]) == 0
    swayed = json_line()
    assert swayed["run"]["config"]["reference"]["walk_cutoff_hz"] == 0.0
    assert free["run"]["config"]["reference"]["walk_cutoff_hz"] == pytest.approx(0.3)
    w = [r["metrics"]["kinematic"]["angular_velocity_rmse_radps"] for r in (swayed, free)]
    assert w[1] < 0.8 * w[0]


def test_a_policy_mpc_run_does_not_depend_on_what_ran_before(shared_data):
    """MC dropout draws from torch's generator: evaluate() seeds it per run, so a run gives the same
    result whatever consumed random numbers before it."""
    from hilo.planner.eval_following import evaluate, load_kinematic_gains, rmse
    from hilo.planner.train_policy import load_policy

    torch.set_num_threads(1)
    src = [next(s for s in D.walking_sources("test") if s.name.startswith("sample_10"))]
    policy, gains = load_policy(), load_kinematic_gains()
    first = evaluate(src, ["normal"], ["policy_mpc"], policy, gains, seed=0, max_s=8.0, progress=False)
    torch.rand(1000)  # anything else drawing from torch's global generator
    second = evaluate(src, ["normal"], ["policy_mpc"], policy, gains, seed=0, max_s=8.0, progress=False)
    a, b = (rmse(r["policy_mpc"]["normal"]) for r in (first, second))
    assert a == b


def test_tune_mpc_weighs_walking_and_ethucy_alike(shared_data, monkeypatch):
    """--tune-mpc's default objective is the mean of the walking runs' ratio and the ETH/UCY runs'
    ratio (each against its own better baseline), whatever their numbers of runs; "pooled" scores all
    runs as one set. A 1-trial, 1-track, 2 s search of two settings."""
    from hilo.planner import eval_following as ef
    from hilo.planner.train_policy import load_policy

    torch.set_num_threads(1)
    monkeypatch.setattr(ef, "MPC_GRID", {"cost_terminal": (0.0, 5.0)})
    kw = dict(n_walking=1, n_ethucy=1, max_s=2.0, max_s_ethucy=2.0, progress=False)
    policy, base = load_policy(), ef.PlannerConfig(mode="policy_mpc")
    res = ef.tune_mpc(policy, base, **kw)
    assert res["objective"] == "per_dataset" and len(res["all"]) == 2
    for r in res["all"]:
        per = r["ratio_by_set"]
        assert set(per) == {"all", "walking", "ethucy"}
        assert r["objective_ratio"] == pytest.approx((per["walking"] + per["ethucy"]) / 2)
        assert r["metrics"] == r["metrics_by_set"]["all"]
    pooled = ef.tune_mpc(policy, base, objective="pooled", **kw)
    for r in pooled["all"]:
        assert r["objective_ratio"] == pytest.approx(r["ratio_by_set"]["all"])
    with pytest.raises(ValueError, match="objective"):
        ef.tune_mpc(policy, base, objective="mean", **kw)


def test_tune_kinematic_runs_training_tracks_under_every_profile_at_full_length(shared_data, monkeypatch):
    """--tune-kinematic scores each gain setting on walking and ETH/UCY training walks alike, each
    under every profile and as long as Table II runs them (30 s): on one straight 12 s track under
    one profile it chose gains that lost held-out ETH/UCY users. It keeps the setting of least
    objective. The closed loop is replaced by a stand-in whose errors fall with k_bearing."""
    import numpy as np

    from hilo.algorithms.walker_world.profiles import PROFILES
    from hilo.planner import eval_following as ef

    calls = []

    def fake_loop(traj, profile, planner, seed, max_s):
        g = planner.config.kinematic
        calls.append((profile, max_s, g))
        e = np.full(10, 1.0 / (1.0 + g.k_bearing) + 0.01 * g.k_heading)
        return ef.Run(e, e, e, e, np.zeros(10))

    monkeypatch.setattr(ef, "closed_loop", fake_loop)
    res = ef.tune_kinematic(progress=False)
    tracks = [w for w in res["training_walks"] if ":" in w]  # ETH/UCY names: scene:ped:frame
    assert len(tracks) == 3 * len(PROFILES) and {w.rsplit("@", 1)[1] for w in tracks} == set(PROFILES)
    assert {m for _, m, _ in calls} == {30.0} and res["max_s_per_walk"] == 30.0
    assert res["gains"]["k_bearing"] == max(res["grid"]["k_bearing"])
    assert res["gains"]["k_heading"] == min(res["grid"]["k_heading"])


def test_training_subset_can_run_every_track_under_every_profile(shared_data):
    from hilo.planner.eval_following import PROFILES, training_subset

    one = training_subset(2, 3)
    every = training_subset(2, 3, ethucy_every_profile=True)
    walking = [(s.name, p) for s, p in one if s.kind != "ethucy"]
    assert walking == [(s.name, p) for s, p in every if s.kind != "ethucy"]  # walking unchanged
    tracks_one = [(s.name, p) for s, p in one if s.kind == "ethucy"]
    tracks_every = [(s.name, p) for s, p in every if s.kind == "ethucy"]
    assert len(tracks_one) == 3 and len(tracks_every) == 3 * len(PROFILES)
    assert set(tracks_one) <= set(tracks_every)  # the same tracks
    for name in {n for n, _ in tracks_every}:
        assert sorted(p for n, p in tracks_every if n == name) == sorted(PROFILES)


def test_table1_default_is_the_policy_architectures_best_size_within_the_tick_budget():
    from hilo.planner.train_policy import POLICY_ARCH, pick_default, table1_note

    def row(arch, size, l1, p99, test_l1=None):
        metrics = {"train_l1_cost": l1, "test_l1_cost": l1 if test_l1 is None else test_l1}
        return {"arch": arch, "size": size, "metrics": metrics, "tick_p99_ms": p99}

    # tiny has the lower test L1, small the lower train L1: the choice goes by train L1
    rows = [row("1LSTM", "small", 0.100, 2.0), row(POLICY_ARCH, "paper", 0.105, 170.0),
            row(POLICY_ARCH, "small", 0.110, 5.0), row(POLICY_ARCH, "tiny", 0.120, 3.0, test_l1=0.105)]  # fmt: skip
    best = pick_default(rows, 8.0)
    # the lowest L1 of all (1LSTM) is not the policy's architecture, the paper size misses the budget
    assert (best["arch"], best["size"]) == (POLICY_ARCH, "small")
    assert [r["chosen"] for r in rows] == [False, False, True, False]
    note = table1_note(rows, "test data", 30, 120.0, 8.0)
    assert "1LSTM small (0.1000)" in note and "3 of 4 rows fit" in note and "train L1" in note
    # none fits: the fastest of the policy's sizes
    assert pick_default(rows, 1.0)["size"] == "tiny"


def test_train_policy_refuses_corrective_gains_that_are_not_positive(capsys):
    from hilo.planner.train_policy import main

    with pytest.raises(SystemExit) as e:
        main(["--corrective-gains", "1.5", "-1", "2", "--no-save"])
    assert e.value.code == 2
    assert "--corrective-gains must be three positive numbers" in capsys.readouterr().err


def _committed(name: str) -> dict:
    import json

    from hilo.planner import eval_following as ef

    path = {"mpc": ef.MPC_TUNING_FILE, "kinematic": ef.KINEMATIC_FILE}[name]
    return json.loads(path.read_text())


@pytest.mark.parametrize("mode", ["mpc", "kinematic"])
def test_tune_modes_end_with_one_json_line_of_the_convention(mode, tmp_path, monkeypatch, json_line):
    """`--tune-mpc --json` and `--tune-kinematic --json` end with the {metrics, run} line (they printed
    text only): every figure of the search as one-level rows, the settings in `run`. The searches
    themselves stand in by their committed results (they run for many minutes)."""
    from hilo.core.report import check_metric_names
    from hilo.planner import eval_following as ef

    res = _committed(mode)
    monkeypatch.setattr(ef, "MPC_TUNING_FILE", tmp_path / "mpc.json")
    monkeypatch.setattr(ef, "KINEMATIC_FILE", tmp_path / "gains.json")
    monkeypatch.setattr(ef, "tune_mpc", lambda *a, **k: res)
    monkeypatch.setattr(ef, "tune_kinematic", lambda *a, **k: res)
    monkeypatch.setattr("hilo.planner.train_policy.load_policy", lambda *a, **k: None)
    assert ef.main([f"--tune-{mode}", "--planner-config", "", "--json"]) == 0
    out = json_line()
    m = out["metrics"]
    check_metric_names(m)
    n = len(res["all"])
    assert m["grid_points_count"] == n and {f"grid/{i}" for i in range(n)} <= set(m)
    if mode == "mpc":
        best = res["best"]
        assert m["grid/0"]["objective_ratio"] == best["objective_ratio"]
        assert m["grid/0"]["ethucy_ratio"] == best["ratio_by_set"]["ethucy"]
        assert m["grid/0/walking"] == best["metrics_by_set"]["walking"]
        assert (
            m["kinematic"] == res["kinematic_metrics"]
            and m["imitation/ethucy"] == res["imitation_metrics_by_set"]["ethucy"]
        )
        assert out["run"]["best_settings"] == best["settings"] == out["run"]["settings_by_rank"][0]
    else:
        assert m["grid/0"] == {**res["metrics"], "objective_ratio": res["objective"]}
        assert m["defaults"] == res["defaults_metrics"] and m["lowest"] == res["lowest_metrics"]
        assert out["run"]["gains"] == res["gains"] == out["run"]["gains_by_rank"][0]
