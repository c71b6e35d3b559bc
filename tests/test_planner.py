"""The planner's pure algorithms: unicycle, goal geometry, modes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from hilo.algorithms.planner import (
    Planner,
    PlannerConfig,
    SwayFilter,
    goal_positions,
    to_robot_frame,
    walking_direction,
)
from hilo.algorithms.unicycle import rollout
from hilo.models.policy import FollowPolicy, build


def test_unicycle_straight_and_arc():
    pose = torch.zeros(2, 3)
    u = torch.zeros(2, 10, 2)
    u[0, :, 0] = 1.0  # straight at 1 m/s
    u[1, :, 0], u[1, :, 1] = 1.0, 1.0  # circle of radius 1
    out = rollout(pose, u, 0.1)
    assert torch.allclose(out[0, -1], torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)
    # after 1 s on a unit circle: (sin 1, 1 - cos 1), heading 1 rad
    assert torch.allclose(out[1, -1], torch.tensor([math.sin(1.0), 1 - math.cos(1.0), 1.0]), atol=1e-5)


def _rollout_stepwise(pose: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
    """The unicycle integrated one step after the other: the reference for `rollout`."""
    x, y, th = pose[:, 0], pose[:, 1], pose[:, 2]
    out = []
    for k in range(u.shape[1]):
        v, w = u[:, k, 0], u[:, k, 1]
        dth = w * dt
        small = dth.abs() < 1e-6
        safe_w = torch.where(small, torch.ones_like(w), w)
        sx = torch.where(
            small, v * dt * torch.cos(th + 0.5 * dth), v / safe_w * (torch.sin(th + dth) - torch.sin(th))
        )
        sy = torch.where(
            small, v * dt * torch.sin(th + 0.5 * dth), -v / safe_w * (torch.cos(th + dth) - torch.cos(th))
        )
        x, y, th = x + sx, y + sy, th + dth
        out.append(torch.stack([x, y, th], dim=-1))
    return torch.stack(out, dim=1)


def test_rollout_at_once_is_the_step_by_step_integration():
    """The cumulative-sum rollout against the loop over steps: straight steps (w = 0), steps under the
    small-w limit, and arcs, from random poses, to float32 rounding."""
    g = torch.Generator().manual_seed(3)
    pose = torch.randn(64, 3, generator=g)
    u = torch.randn(64, 10, 2, generator=g)
    u[:8, :, 1] = 0.0
    u[8:16, ::2, 1] = 1e-8
    got = rollout(pose, u, 0.028)
    assert got.shape == (64, 10, 3)
    assert torch.allclose(got, _rollout_stepwise(pose, u, 0.028), atol=2e-5)


def test_goal_is_ahead_along_walking_direction():
    states = np.array([[0.0, 0.0, 0.0, 1.0]] * 3)  # walking along +y
    walk = walking_direction(states, 0.0, 0.1)
    assert np.allclose(walk, math.pi / 2)
    goal = goal_positions(states, np.array([[0.6, 0.0]] * 3), walk)
    assert np.allclose(goal, [[0.0, 0.6]] * 3)
    # standing user: the fallback orientation is held
    assert np.allclose(walking_direction(np.zeros((2, 4)), 0.3, 0.1), 0.3)


def test_to_robot_frame():
    pose = np.array([1.0, 1.0, math.pi / 2])
    s = to_robot_frame(np.array([[1.0, 2.0, 0.0, 1.0]]), pose)
    assert np.allclose(s, [[1.0, 0.0, 1.0, 0.0]])


def _walk(speed=1.0, t=10, dt=0.028, start=(-0.6, 0.0)):
    return np.array([[start[0] + speed * dt * (i + 1), start[1], speed, 0.0] for i in range(t)])


@pytest.mark.parametrize("mode", ["mpc", "kinematic"])
def test_modes_move_towards_the_goal(mode):
    """User 0.6 m behind the robot, walking at 1 m/s along +x: every mode drives forward."""
    torch.manual_seed(0)
    policy = FollowPolicy(output_scale=[1.0, 0.1])
    # A policy that has learned nothing still gives the MPC samples; exploration does the rest.
    planner = Planner(PlannerConfig(mode=mode, seed=1), policy)
    pose = np.zeros(3)
    for _ in range(40):
        r = planner.plan(pose, _walk(start=(pose[0] - 0.6, 0.0)), np.tile([0.6, 0.0], (10, 1)))
        pose = rollout(torch.tensor(pose, dtype=torch.float32)[None], torch.tensor([[[r.v, r.w]]]), 0.028)[
            0, 0
        ].numpy()
    assert r.v > 0.5 and abs(pose[1]) < 0.1
    if mode != "kinematic":
        assert r.costs.shape == (50,) and r.sequences.shape == (50, 10, 2)
        assert r.costs[r.chosen] == r.costs.min()


def test_policy_architectures_and_mc_dropout():
    for layers in ([["lstm", 32]], [["fc", 32], ["fc", 16]], [["fc", 16], ["lstm", 16], ["lstm", 8]]):
        net = build({"layers": layers})
        assert net(torch.zeros(3, 10, 4)).shape == (3, 10, 2)
    with pytest.raises(ValueError):
        FollowPolicy(layers=[["lstm", 8], ["fc", 8]])
    net = FollowPolicy()
    net.eval()
    x = torch.randn(10, 4)
    s = net.sample(x, 50)
    assert s.shape == (50, 10, 2)
    assert s.std(dim=0).mean() > 0  # MC dropout gives distinct samples
    assert torch.equal(net(x[None]), net(x[None]))  # the mean pass is deterministic


def test_planner_refuses_missing_policy_and_bad_mode():
    with pytest.raises(ValueError):
        Planner(PlannerConfig(mode="policy_mpc"))
    with pytest.raises(ValueError):
        Planner(PlannerConfig(mode="nope"))


def _quiet_config(**kw) -> PlannerConfig:
    """policy_mpc with every noise source off: all samples are the policy's own output."""
    zero = dict.fromkeys(
        ["explore_v_std", "explore_w_std", "explore_v_offset_std", "explore_w_offset_std"], 0.0
    )
    return PlannerConfig(mode="policy_mpc", state_noise_xy_std=0.0, state_noise_theta_std=0.0, **zero, **kw)


def _policy(dropout=0.4):
    torch.manual_seed(0)
    return FollowPolicy(output_scale=[1.0, 0.5], dropout=dropout).eval()


def test_weighted_average_of_identical_samples_is_that_sample():
    policy = _policy(dropout=0.0)  # no MC-dropout spread: all 50 samples identical
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    r = Planner(_quiet_config(temperature=0.05), policy).plan(np.zeros(3), states, coupling)
    assert np.allclose(r.sequences, r.sequences[:1])
    assert np.isclose(r.weights.sum(), 1.0) and np.allclose(r.weights, 1 / 50)
    assert np.isclose(r.v, r.sequences[0, 0, 0], atol=1e-6) and np.isclose(
        r.w, r.sequences[0, 0, 1], atol=1e-6
    )


def test_softmin_weights_favour_cheap_samples_and_zero_temperature_is_argmin():
    policy = _policy()
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    r = Planner(PlannerConfig(mode="policy_mpc", temperature=0.01), policy).plan(
        np.zeros(3), states, coupling
    )
    order = np.argsort(r.costs)
    assert r.weights[order[0]] == r.weights.max() and np.all(np.diff(r.weights[order]) <= 1e-9)
    # the command is the weighted average of the first actions (clamped samples)
    assert np.isclose(r.v, float(r.weights @ r.sequences[:, 0, 0]), atol=1e-5)
    r0 = Planner(PlannerConfig(mode="policy_mpc", temperature=0.0), policy).plan(
        np.zeros(3), states, coupling
    )
    assert r0.weights[r0.chosen] == 1.0 and r0.v == r0.sequences[r0.chosen, 0, 0]


def test_the_executed_plan_has_its_own_rollout_and_cost():
    """With the softmin the command is a blend that no sample is: its rollout and cost are computed and
    reported (the published 'chosen' was the cheapest sample's); without it they are the cheapest's."""
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    # identical samples from a noise-free start: the blend is each of them, so is its rollout and cost
    same = Planner(_quiet_config(temperature=0.05), _policy(dropout=0.0)).plan(np.zeros(3), states, coupling)
    assert np.allclose(same.executed_trajectory, same.trajectories[0], atol=1e-6)
    assert same.executed_cost == pytest.approx(float(same.costs[0]), rel=1e-5)
    # spread samples: the blend's rollout starts with the command, and its cost is its own
    r = Planner(PlannerConfig(mode="policy_mpc", temperature=0.05), _policy()).plan(
        np.zeros(3), states, coupling
    )
    assert r.executed_trajectory.shape == (10, 3) and np.isfinite(r.executed_cost)
    assert not np.any(np.all(np.isclose(r.trajectories, r.executed_trajectory[None], atol=1e-6), axis=(1, 2)))
    r0 = Planner(PlannerConfig(mode="policy_mpc", temperature=0.0), _policy()).plan(
        np.zeros(3), states, coupling
    )
    assert np.array_equal(r0.executed_trajectory, r0.trajectories[r0.chosen])
    assert r0.executed_cost == float(r0.costs[r0.chosen])


def test_mean_action_is_among_the_candidates():
    policy = _policy()
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    x = torch.as_tensor(to_robot_frame(states, np.zeros(3)), dtype=torch.float32)
    mean = policy(x[None])[0].detach().numpy()
    cfg = PlannerConfig(mode="policy_mpc", include_mean=True, v_max=10.0, w_max=10.0)
    r = Planner(cfg, policy).plan(np.zeros(3), states, coupling)
    assert np.allclose(r.sequences[0], mean, atol=1e-5)  # noise-free, dropout off
    assert not np.allclose(r.sequences[1], mean, atol=1e-3)  # the others stay samples
    s = policy.sample(x, 8, include_mean=True)
    assert torch.allclose(s[0], torch.as_tensor(mean), atol=1e-6) and s[1:].std(dim=0).mean() > 0


class _TurningPolicy(FollowPolicy):
    """Every sample drives on and turns hard left, whatever it sees."""

    def forward(self, x, mc_dropout=False, keep_first=False):
        return torch.tensor([0.3, 1.0]).expand(*x.shape[:-1], 2).clone()


def test_stop_is_among_the_candidates_when_every_sample_turns_away():
    """A user standing at the goal's origin, the robot at its goal already turned to the corridor's
    edge, and a policy whose every sample turns further: with include_stop the planner stops facing
    as it does; without it, it can only pick among the turns."""
    states = np.zeros((10, 4))  # the user stands at the origin
    coupling = np.tile([0.6, 0.0], (10, 1))
    pose = np.array([0.6, 0.0, 0.7])  # at the goal, 0.7 rad off the walking direction (orientation 0)
    kw = dict(heading_limit_rad=0.8, include_mean=True)
    r = Planner(_quiet_config(include_stop=True, **kw), _TurningPolicy()).plan(
        pose, states, coupling, orientation=0.0
    )
    assert np.all(r.sequences[-1] == 0.0) and not np.allclose(r.sequences[0], 0.0)
    assert r.chosen == len(r.costs) - 1 and (r.v, r.w) == (0.0, 0.0)
    r = Planner(_quiet_config(**kw), _TurningPolicy()).plan(pose, states, coupling, orientation=0.0)
    assert r.w == pytest.approx(1.0)  # nothing else on offer


def test_warm_start_offers_the_previous_plan_shifted():
    policy = _policy()
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    planner = Planner(PlannerConfig(mode="policy_mpc", warm_start=True), policy)
    r1 = planner.plan(np.zeros(3), states, coupling)
    r2 = planner.plan(np.zeros(3), states, coupling)
    prev = r1.sequences[r1.chosen]
    assert np.allclose(r2.sequences[1, :-1], prev[1:]) and np.allclose(r2.sequences[1, -1], prev[-1])
    planner.reset()  # a new walk: no incumbent from the old one
    r3 = planner.plan(np.zeros(3), states, coupling)
    assert not np.allclose(r3.sequences[1, :-1], r2.sequences[r2.chosen, 1:], atol=1e-3)


def test_rollouts_ramp_at_the_base_acceleration_limits():
    """From standstill a command of 1.5 m/s reaches only a*dt per step; the rollout's end point moves
    accordingly (without the limits the robot is predicted 0.42 m ahead after 0.28 s)."""
    cfg = PlannerConfig(mode="mpc", accel_v_mps2=1.0, accel_w_radps2=3.0)
    planner = Planner(cfg)
    u = torch.zeros(2, 10, 2)
    u[:, :, 0] = 1.5
    u[1, :, 1] = -1.0
    real = planner._realised(u, np.array([0.0, 0.2]))
    k = torch.arange(1, 11, dtype=torch.float32)
    assert torch.allclose(real[0, :, 0], 0.028 * k, atol=1e-6)
    assert torch.allclose(real[1, :, 1], torch.clamp(0.2 - 0.084 * k, min=-1.0), atol=1e-6)
    end = rollout(torch.zeros(1, 3), real[:1], 0.028)[0, -1, 0]
    assert math.isclose(float(end), 0.028 * 0.028 * 55, rel_tol=1e-4)
    assert Planner(PlannerConfig(mode="mpc"))._realised(u, np.zeros(2)) is u  # off: the bare unicycle


def test_rollouts_brake_at_the_drives_deceleration_limit_and_set_off_at_its_acceleration():
    """`hilo drive` brakes at 0.5 m/s^2 and sets off at 0.8 (DriveLimits): the rollouts ramp as the
    drive does, per step, as `drive_control.slew` does; without decel_v_mps2 both ways at 0.8."""
    from hilo.algorithms.drive_control import slew

    cfg = PlannerConfig(mode="mpc", accel_v_mps2=0.8, accel_w_radps2=3.0, decel_v_mps2=0.5)
    u = torch.zeros(3, 10, 2)
    u[0, :, 0] = 0.0  # stop from 1.2 m/s
    u[1, :, 0] = 1.5  # speed up from 1.2 m/s
    u[2, :5, 0], u[2, 5:, 0] = 0.0, 1.5  # brake, then set off again
    u[:, :, 1] = 0.5

    def drive_ramp(v, targets):  # the drive's own limiter, step by step
        out = []
        for target in targets:
            v = slew(v, float(target), 0.8, 0.5, 0.028)
            out.append(v)
        return torch.tensor(out)

    real = Planner(cfg)._realised(u, np.array([1.2, 0.0]))
    for i in range(3):
        assert torch.allclose(real[i, :, 0], drive_ramp(1.2, u[i, :, 0]), atol=1e-6), i
    assert torch.allclose(real[:, :, 1], torch.clamp(0.084 * torch.arange(1, 11.0), max=0.5), atol=1e-6)
    assert math.isclose(float(real[0, -1, 0]), 1.2 - 0.5 * 0.28, abs_tol=1e-6)
    symmetric = Planner(dataclasses.replace(cfg, decel_v_mps2=0.0))._realised(u, np.array([1.2, 0.0]))
    assert math.isclose(float(symmetric[0, -1, 0]), 1.2 - 0.8 * 0.28, abs_tol=1e-6)
    assert torch.allclose(symmetric[1], real[1])  # speeding up: the same
    # a planner allowed to reverse (v_min < 0): braking through zero stops there for a step first
    back = dataclasses.replace(cfg, v_min=-0.5)
    u2 = torch.zeros(1, 10, 2)
    u2[0, :, 0] = -0.5
    real2 = Planner(back)._realised(u2, np.array([0.03, 0.0]))
    assert torch.allclose(real2[0, :, 0], drive_ramp(0.03, u2[0, :, 0]), atol=1e-6)
    assert float(real2[0, 2, 0]) == 0.0 and float(real2[0, -1, 0]) < -0.1


def test_command_filter_is_a_first_order_lag():
    policy = _policy(dropout=0.0)
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    raw = Planner(_quiet_config(), policy).plan(np.zeros(3), states, coupling)
    f = Planner(_quiet_config(cmd_filter_tau_s=0.1), policy).plan(np.zeros(3), states, coupling)
    a = 1 - math.exp(-0.028 / 0.1)
    assert np.isclose(f.v, a * raw.v, atol=1e-6) and np.isclose(f.w, a * raw.w, atol=1e-6)
    # the turn rate alone: v passes as planned, w through its own lag (with or without the other)
    a_w = 1 - math.exp(-0.028 / 0.5)
    fw = Planner(_quiet_config(cmd_filter_w_tau_s=0.5), policy).plan(np.zeros(3), states, coupling)
    assert np.isclose(fw.v, raw.v, atol=1e-6) and np.isclose(fw.w, a_w * raw.w, atol=1e-6)
    both = _quiet_config(cmd_filter_tau_s=0.1, cmd_filter_w_tau_s=0.5)
    fb = Planner(both, policy).plan(np.zeros(3), states, coupling)
    assert np.isclose(fb.v, a * raw.v, atol=1e-6) and np.isclose(fb.w, a_w * raw.w, atol=1e-6)
    assert abs(raw.w) > 1e-3  # (a turn to filter)
    # policy_mpc's alone: the mpc baseline's turn rate is not lagged
    mpc = dict(mode="mpc", seed=2)
    raw_mpc = Planner(PlannerConfig(**mpc)).plan(np.zeros(3), states, coupling)
    f_mpc = Planner(PlannerConfig(**mpc, cmd_filter_w_tau_s=0.5)).plan(np.zeros(3), states, coupling)
    assert abs(raw_mpc.w) > 1e-3 and f_mpc.w == raw_mpc.w


def _same_draws_with_and_without(states, **extra):
    """policy_mpc's plans (without, with `extra` settings) from the same samples."""
    policy, coupling = _policy(), np.tile([0.6, 0.0], (len(states), 1))
    out = []
    for cfg in (PlannerConfig(mode="policy_mpc", seed=3), PlannerConfig(mode="policy_mpc", seed=3, **extra)):
        torch.manual_seed(5)
        out.append(Planner(cfg, policy).plan(np.zeros(3), states, coupling))
    return out


def test_terminal_cost_adds_the_last_steps_error():
    ra, rb = _same_draws_with_and_without(_walk(), cost_terminal=4.0)
    err = ra.trajectories[:, -1, :2] - ra.goal[-1]
    assert np.allclose(rb.costs - ra.costs, 0.5 * 4.0 * (err**2).sum(axis=1), atol=1e-5)


def test_along_walk_cost_adds_the_separation_errors_share():
    """cost_along weighs the error's component along the walking direction alone: a user walking
    along +y puts it on the y error, none on x."""
    states = _walk()
    states[:, 2:4] = states[:, 3:1:-1]  # walking along +y instead of +x
    states[:, :2] = states[:, 1::-1]
    ra, rb = _same_draws_with_and_without(states, cost_along=2.0)
    err = ra.trajectories[:, :, :2] - ra.goal
    assert np.allclose(rb.costs - ra.costs, 0.5 * 2.0 * (err[..., 1] ** 2).sum(axis=1), atol=1e-4)


def test_lookahead_projects_the_terminal_error_at_the_last_velocities():
    """cost_lookahead_s moves each sample's last error by tau times its speed mismatch with the user
    at the horizon's end; 0 leaves the terminal term the error itself."""
    states = _walk()
    ra, rb = _same_draws_with_and_without(states, cost_terminal=4.0, cost_lookahead_s=0.5)
    tr = ra.trajectories
    end = tr[:, -1, :2] - ra.goal[-1] + 0.5 * ((tr[:, -1, :2] - tr[:, -2, :2]) / 0.028 - states[-1, 2:4])
    err = tr[:, -1, :2] - ra.goal[-1]
    assert np.allclose(rb.costs - ra.costs, 0.5 * 4.0 * (end**2).sum(axis=1), atol=1e-4)
    assert not np.allclose(end, err, atol=1e-3)
    _, rc = _same_draws_with_and_without(states, cost_terminal=4.0, cost_lookahead_s=0.0)
    assert np.allclose(rc.costs - ra.costs, 0.5 * 4.0 * (err**2).sum(axis=1), atol=1e-4)


def test_state_noise_reaches_the_policy_when_asked():
    """state_noise_to_policy: each sample's policy input is the user seen from its own noisy pose (the
    batched transform equals the one-pose one); off, every sample sees the estimated pose."""
    from hilo.algorithms.planner import _robot_frame_batch

    rng = np.random.default_rng(0)
    st, poses = rng.normal(size=(10, 4)), rng.normal(size=(5, 3))
    batch = _robot_frame_batch(
        torch.as_tensor(st, dtype=torch.float32), torch.as_tensor(poses, dtype=torch.float32)
    )
    for k in range(5):
        np.testing.assert_allclose(batch[k].numpy(), to_robot_frame(st, poses[k]), atol=1e-5)
    states, coupling = _walk(), np.tile([0.6, 0.0], (10, 1))
    cfg = _quiet_config()
    cfg.state_noise_xy_std, cfg.state_noise_theta_std = 0.2, 0.3
    off = Planner(cfg, _policy(dropout=0.0)).plan(np.zeros(3), states, coupling)
    assert np.allclose(off.sequences, off.sequences[:1])  # one input for all: identical samples
    cfg.state_noise_to_policy = True
    on = Planner(cfg, _policy(dropout=0.0)).plan(np.zeros(3), states, coupling)
    assert not np.allclose(on.sequences, on.sequences[:1])  # no dropout, no exploration: the poses differ


@pytest.mark.parametrize(
    ("pose", "bound"),
    [
        ((-100.0, 0.0, 2.5), ("v_min", "-w_max")),  # 100 m from the user, facing across their path
        ((0.14, 0.0, 1.0), ("v_max", "-w_max")),  # on the user running at 5 m/s, turned 1 rad left
        ((0.14, 0.0, -1.0), ("v_max", "w_max")),  # ... and 1 rad right
    ],
    ids=["far", "turned-left", "turned-right"],
)
def test_kinematic_command_stays_within_the_configured_bounds(pose, bound):
    """Huge errors: the formation law asks for far more than the base may do (up to -150 m/s and 5 rad/s
    here); the command, and the action it remembers, is clipped to the configured bounds."""
    from hilo.algorithms.planner import KinematicGains, formation_control

    cfg = PlannerConfig(mode="kinematic", v_min=-0.2, v_max=0.8, w_max=0.5)
    states, coupling, pose = _walk(speed=5.0, start=(0.0, 0.0)), np.tile([0.6, 0.0], (10, 1)), np.array(pose)
    raw_v, raw_w = formation_control(pose, states[0], 0.0, coupling[0], KinematicGains())
    want = {"v_min": -0.2, "v_max": 0.8, "w_max": 0.5, "-w_max": -0.5}
    v_b, w_b = want[bound[0]], want[bound[1]]
    assert abs(raw_v) > abs(v_b) and raw_v * v_b > 0 and abs(raw_w) > 1.0 and raw_w * w_b > 0
    planner = Planner(cfg)
    r = planner.plan(pose, states, coupling)
    assert (r.v, r.w) == (v_b, w_b)
    assert np.array_equal(planner.last_action, [v_b, w_b])


def test_sampled_actions_are_clamped_to_the_velocity_bounds():
    """Every candidate action is clamped to v in [v_min, v_max], w in [-w_max, w_max] (bounds only: the
    base's acceleration limits act in the rollouts, `_realised`), whatever the sampler gives: random
    shooting around an action far out of bounds, a policy whose outputs are 50 times too large, with the
    user 100 m away."""
    bounds = dict(v_min=0.0, v_max=0.8, w_max=0.5)
    u = torch.tensor([[[5.0, -7.0], [-3.0, 9.0], [0.3, 0.2]]])
    clamped = Planner(PlannerConfig(mode="mpc", **bounds))._clamp(u)
    assert torch.equal(clamped, torch.tensor([[[0.8, -0.5], [0.0, 0.5], [0.3, 0.2]]]))
    torch.manual_seed(0)
    policy = FollowPolicy(output_scale=[50.0, 50.0]).eval()
    states, coupling = _walk(speed=5.0, start=(100.0, 30.0)), np.tile([0.6, 0.0], (10, 1))
    for mode in ("mpc", "imitation", "policy_mpc"):
        planner = Planner(PlannerConfig(mode=mode, **bounds), policy)
        planner.last_action = np.array([5.0, -5.0])  # mpc's random walks start from it
        r = planner.plan(np.zeros(3), states, coupling)
        v, w = r.sequences[..., 0], r.sequences[..., 1]
        assert v.min() >= 0.0 and v.max() <= 0.8 and np.abs(w).max() <= 0.5, mode
        assert np.isclose(v, 0.8).mean() > 0.3 and np.isclose(np.abs(w), 0.5).mean() > 0.3, (
            mode
        )  # bounds bind
        assert 0.0 <= r.v <= 0.8 + 1e-7 and abs(r.w) <= 0.5, mode  # (float32's 0.8)


def test_walk_dir_low_pass_holds_the_goal_ahead_through_the_sway():
    """A user walking along +x at 0.5 m/s whose velocity swings +-0.4 rad each stride (the pelvis's
    sway): with walk_dir_tau_s the goal's direction follows the progression, without it the sway."""
    dt = 0.028
    spread = {}
    for tau in (0.0, 0.5):
        planner = Planner(PlannerConfig(mode="kinematic", walk_dir_tau_s=tau))
        angles = []
        for k in range(200):
            a = 0.4 * math.sin(2 * math.pi * 0.6 * k * dt)
            v = 0.5 * np.array([math.cos(a), math.sin(a)])
            states = np.array([[k * dt * 0.5 + i * dt * v[0], i * dt * v[1], v[0], v[1]] for i in range(10)])
            r = planner.plan(np.array([states[0, 0] + 0.65, 0.0, 0.0]), states, np.tile([0.65, 0.0], (10, 1)))
            d = r.goal[0] - states[0, :2]
            angles.append(math.atan2(d[1], d[0]))
        spread[tau] = float(np.ptp(angles[100:]))
    # a first-order low pass at tau 0.5 s passes a 0.6 Hz sway at 1 / sqrt(1 + (2 pi 0.6 0.5)^2) = 0.47
    gain = 1 / math.sqrt(1 + (2 * math.pi * 0.6 * 0.5) ** 2)
    assert spread[0.0] > 0.7 and spread[0.5] == pytest.approx(gain * spread[0.0], rel=0.15), spread


def test_rollouts_model_the_bases_response():
    """PlannerConfig.response_delay_s / response_tau_s: the last command as sent blends into the first
    part of the first step (see Planner._realised for why not the stepped base's limited setpoint), and
    the velocity closes on the setpoints through the first-order lag."""
    dt = 0.028
    p = Planner(PlannerConfig(mode="mpc", dt_s=dt, response_delay_s=0.02))
    p.last_action = np.array([0.2, 0.0])
    u = torch.ones(1, 4, 2)
    got = p._realised(u, np.array([0.2, 0.0]))[0]
    f = 0.02 / dt
    assert got[0].tolist() == pytest.approx([f * 0.2 + (1 - f), f * 0.0 + (1 - f)], rel=1e-6)  # no limits
    assert got[1:].flatten().tolist() == pytest.approx([1.0] * 6)
    tau = 0.035
    p = Planner(PlannerConfig(mode="mpc", dt_s=dt, response_tau_s=tau))
    got = p._realised(u, np.array([0.0, 0.0]))[0, :, 0].numpy()
    # the mean over each step of 1 - exp(-t / tau)
    k = np.arange(4)
    want = 1 - tau / dt * (np.exp(-k * dt / tau) - np.exp(-(k + 1) * dt / tau))
    assert got == pytest.approx(want, rel=1e-5)
    off = Planner(PlannerConfig(mode="mpc"))._realised(u, np.zeros(2))
    assert math.isclose(off.sum().item(), 8.0)  # off: u itself


def _swaying_walk(k: int, dt: float, sway_m: float, period_s: float, curvature: float = 0.0):
    """A user at 1 m/s along a circle of the given curvature (0: the x axis), their pelvis swaying
    sway_m across the path once per stride: the forecast's states (10, 4) at tick k and the gait phase."""
    t = k * dt
    phase = 2 * math.pi * t / period_s
    heading = curvature * t
    base = (
        np.array([t, 0.0])
        if curvature == 0
        else np.array([math.sin(heading), 1 - math.cos(heading)]) / curvature
    )
    along = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-along[1], along[0]])
    p = base + sway_m * math.sin(phase) * across
    v = along + sway_m * 2 * math.pi / period_s * math.cos(phase) * across
    return np.array([[*(p + i * dt * v), *v] for i in range(10)]), phase % (2 * math.pi)


@pytest.mark.parametrize("bins", [0, 16])
def test_sway_filter_takes_the_stride_sway_off_the_policy_input(bins):
    """A 3 cm sway at a 1.1 s stride along a straight path, tau 2 s: what the filter passes on keeps
    under 0.4 of the sway (measured 0.27 with the low pass, 0.34 with the phase template; a
    first-order low pass would keep 0.09, see SwayFilter), and the path itself is left alone."""
    dt = 0.028
    f = SwayFilter(2.0, bins, 0.2, dt, 0.1)
    raw, kept = [], []
    for k in range(800):
        states, phase = _swaying_walk(k, dt, 0.03, 1.1)
        out = f.update(states, phase)
        raw.append(states[0, 1])
        kept.append(out[0, 1])
    raw_amp, kept_amp = np.ptp(raw[400:]) / 2, np.ptp(kept[400:]) / 2
    assert raw_amp == pytest.approx(0.03, rel=0.02)
    assert kept_amp < 0.4 * raw_amp, (raw_amp, kept_amp)
    assert abs(np.mean(kept[400:])) < 0.003  # centred on the path
    assert np.allclose(out[:, 0], states[:, 0], atol=0.01)  # nothing taken along the path


def test_sway_filter_template_passes_a_turn_without_lag():
    """A steady turn without sway (radius 5 m): the low pass alone holds the user a few cm outside the
    turn (its lag), the gait-phase template, which keeps only what is locked to the stride, does not."""
    dt = 0.028
    bias = {}
    for bins in (0, 16):
        f = SwayFilter(0.5, bins, 0.2, dt, 0.1)
        for k in range(600):
            states, phase = _swaying_walk(k, dt, 0.0, 1.1, curvature=0.2)
            out = f.update(states, phase)
        bias[bins] = float(np.hypot(*(out[0, :2] - states[0, :2])))
    assert bias[0] > 0.02 and bias[16] < 0.003, bias


def test_sway_filter_passes_states_unchanged_when_off_standing_or_without_phase():
    states, phase = _swaying_walk(5, 0.028, 0.03, 1.1)
    assert SwayFilter(0.0, 16, 0.2, 0.028, 0.1).update(states, phase) is states
    f = SwayFilter(0.5, 16, 0.2, 0.028, 0.1)
    f.update(states, phase)
    assert f.update(states, None) is states and f.update(states, math.nan) is states
    standing = states.copy()
    standing[:, 2:] = 0.0
    g = SwayFilter(0.5, 0, 0.2, 0.028, 0.1)
    g.update(standing)
    assert g.update(standing) is standing
