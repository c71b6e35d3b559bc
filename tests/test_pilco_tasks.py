"""The PILCO task environments and the time-varying cost target."""

from __future__ import annotations

import numpy as np
import torch

from hilo.algorithms.pendulum import Pendulum
from hilo.algorithms.squat_arm import SquatArm, SquatConfig, desired
from hilo.models.pilco import SaturatingCost


def test_pendulum_matches_pendulum_v1_update():
    env = Pendulum(seed=0)
    env.state = np.array([2.0, 0.5])
    th, thd = 2.0, 0.5
    for _ in range(3):  # three sub-steps of Pendulum-v1's update
        thd = np.clip(thd + (3 * 10 / 2 * np.sin(th) + 3.0 * 1.5) * 0.05, -8, 8)
        th = th + thd * 0.05
    assert np.allclose(env.step(1.5), [th, thd])
    assert np.allclose(env.step(99.0)[1], env.state[1])  # torque clipped, no error
    x0 = env.reset()
    assert abs(x0[0] - np.pi) < 0.3  # starts hanging down


def test_squat_arm_shapes_and_noise_free_rest():
    cfg = SquatConfig(v_noise_var_per_s=0.0, v_drift=0.0, init_std=0.0)
    env = SquatArm(cfg)
    x = env.reset()
    for _ in range(10):
        x = env.step([0.0, 0.0])
    assert x.shape == (5,) and np.allclose(x, [0.6, -1.2, 0, 0, 0])  # no gravity: rests where it starts
    d = desired(cfg, np.array([0.0, 2.0]))
    assert np.allclose(d[0], [0.6, -1.2]) and np.allclose(d[1], [0.7, -1.4])


def test_cost_with_target_trajectory():
    traj = np.array([[0.0], [1.0], [2.0]])
    c = SaturatingCost(traj, [[1.0]])
    m, s = torch.tensor([1.0], dtype=torch.float64), torch.tensor([[1e-12]], dtype=torch.float64)
    assert float(c.expected(m, s, t=2)) < 1e-9  # x_2's target is row 1
    assert float(c.expected(m, s, t=1)) > 0.3
    assert np.allclose(c.value_np(np.array([[0.0], [1.0], [2.0]])), 0.0)


def test_squat_eval_is_reproducible_and_bounded_by_its_search_budget():
    """`hilo eval squat`, cut to one short iteration: two runs of one seed agree to the last digit, as
    a search bounded by iterations and evaluations (no wall-clock limit) must."""
    from hilo.evaluation import squat
    from hilo.models.pilco import OptimConfig

    cfg = squat.SquatEvalConfig(iterations=1, horizon_s=1.0, n_basis=10,
                                optim=OptimConfig(max_evals=8, max_iter=8, time_limit_s=0.0))  # fmt: skip
    a, b = squat.run(cfg, seed=2), squat.run(cfg, seed=2)
    keys = ("accumulated_cost", "predicted_cost", "data_count")  # row 0, the exploration, predicts nothing
    assert a["rows"][0]["accumulated_cost"] == b["rows"][0]["accumulated_cost"]
    assert [a["rows"][1][k] for k in keys] == [b["rows"][1][k] for k in keys]
    assert a["rows"][1]["accumulated_cost"] > 0 and a["rows"][1]["data_count"] == 10
    assert squat.SquatEvalConfig().optim.time_limit_s == 0.0
