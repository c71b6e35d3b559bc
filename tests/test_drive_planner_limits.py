"""The simulated walker's drive, planner and stepped evaluation agree on what the base can do: the
planner's rollouts take its commands as reached, the drive enforces its limits last, and the
evaluation's base moves under the drive's limits (a faster-turning stepped base hid the live
chain's weaving behind the drive's 1.0 rad/s^2 yaw-acceleration limit)."""

from __future__ import annotations

import numpy as np
import pytest

from hilo.algorithms.drive_control import DiffDriveGeometry, DriveLimits
from hilo.algorithms.walker_world.base import BaseConfig, BaseState, limit
from hilo.core import config
from hilo.planner import eval_following as E


def _deployed_drive():
    from hilo.drive.service import DriveServiceConfig

    return config.load(DriveServiceConfig, E.DEPLOYED_DRIVE).wheels


def test_deployed_planner_commands_lie_within_the_drive_limits():
    planner = E.deployed_planner_config(E.DEPLOYED_PLANNER)
    lim = _deployed_drive().limits
    assert planner.v_max <= lim.max_speed_mps
    assert planner.w_max <= lim.max_yaw_rate_radps  # the drive clipped 19 % of the demo's commands at 1.0


def test_eval_base_moves_under_the_deployed_drive_limits():
    drive = _deployed_drive()
    b = E.deployed_base_config()
    assert (b.v_max_mps, b.w_max_radps) == (drive.limits.max_speed_mps, drive.limits.max_yaw_rate_radps)
    assert (b.a_max_mps2, b.d_max_mps2) == (drive.limits.max_accel_mps2, drive.limits.max_decel_mps2)
    assert b.alpha_max_radps2 == drive.limits.max_yaw_accel_radps2
    assert b.wheel_base_m == drive.geometry.track_width_m
    assert E.deployed_base_config(v_max=1.8).v_max_mps == 1.8


def test_base_brakes_at_its_decel_limit_and_sets_off_at_its_accel_limit():
    b = BaseConfig.from_drive(DriveLimits(max_accel_mps2=0.8, max_decel_mps2=0.5), DiffDriveGeometry())
    dt = 0.028
    v, _ = limit(0.0, 0.0, BaseState(v=1.0), dt, b)
    assert v == pytest.approx(1.0 - 0.5 * dt)
    v, _ = limit(1.5, 0.0, BaseState(v=1.0), dt, b)
    assert v == pytest.approx(1.0 + 0.8 * dt)
    v, _ = limit(-1.0, 0.0, BaseState(v=-1.0 + 1e-3), dt, b)  # speeding up backwards: accel
    assert v == pytest.approx(-1.0)
    # the default base (no d_max) stays symmetric, as the demonstrations were made with it
    v, _ = limit(0.0, 0.0, BaseState(v=1.0), dt, BaseConfig())
    assert v == pytest.approx(1.0 - BaseConfig().a_max_mps2 * dt)


def _west_straight():
    """The demo walk's straight westward stretch (x from 3.3 to -7.3 m, 11 s, one gentle S-bend),
    from a standstill."""
    from hilo.algorithms.walker_world.profiles import start_from_standstill
    from hilo.data import recordings
    from hilo.data.trajectory import Trajectory

    w = recordings.load_demo_walk()
    t = w.t - w.t[0]
    sel = (t >= 26.0) & (t <= 37.3)
    seg = Trajectory(t=w.t[sel], xy=w.xy[sel], vxy=w.vxy[sel], source=w.source, meta=dict(w.meta))
    return start_from_standstill(seg, 3.0)


@pytest.mark.slow
def test_policy_mpc_follows_the_demo_straight_without_weaving_under_the_drive_limits():
    """Closed loop, stepped, as `hilo demo` runs it (deployed planner settings, the drive's limits,
    the leg tracker and intention models on simulated scans). Measured: position RMSE 0.21-0.22 m
    (seeds 0-2) with the deployed limits, 0.51-0.62 m with the former 1.0 rad/s and 1.0 rad/s^2,
    the weave of the live demo."""
    import torch

    from hilo.planner.train_policy import load_policy

    torch.set_num_threads(1)
    traj = _west_straight()
    planner = E.make_planner(
        "policy_mpc",
        load_policy(E.WEIGHTS_DIR),
        E.load_kinematic_gains(),
        0,
        E.deployed_planner_config(E.DEPLOYED_PLANNER),
    )
    lim = _deployed_drive().limits
    run = E.closed_loop(traj, "normal", planner, seed=0, v_max=lim.max_speed_mps)
    rmse = float(np.sqrt(np.mean(run.pos_err**2)))
    assert rmse < 0.35, rmse
