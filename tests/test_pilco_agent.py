"""The learner API: fit from transition arrays, optimise, policy tensors round trip, fast controller."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from hilo.models.pilco import (
    GPFitError,
    OptimConfig,
    Pilco,
    PilcoConfig,
    SaturatingCost,
    StateSpec,
    controller_from_tensors,
    minimize,
)
from hilo.models.pilco.kernels import GPTrainConfig


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small dense ops: one thread is much faster than two on a shared 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _transitions(n=40, seed=0):
    """A damped 1-D arm, x = [theta, theta_dot], dt 0.1, torque u."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-1, 2, n), rng.uniform(-2, 2, n)])
    u = rng.uniform(-3, 3, (n, 1))
    xn = x.copy()
    xn[:, 1] = x[:, 1] + 0.1 * (u[:, 0] - 0.5 * x[:, 1] - 2.0 * np.sin(x[:, 0]))
    xn[:, 0] = x[:, 0] + 0.1 * xn[:, 1]
    return x, u, xn


def _agent(policy="rbf"):
    spec = StateSpec(2)
    cost = SaturatingCost([1.0, 0.0], np.diag([2.0, 0.1]))
    cfg = PilcoConfig(n_basis=8, policy=policy, u_max=(3.0,), horizon=10, gp=GPTrainConfig(restarts=1, max_iter=30),
                      optim=OptimConfig(max_iter=12, max_evals=15, time_limit_s=20.0))  # fmt: skip
    return Pilco(spec, cost, cfg)


@pytest.mark.parametrize("policy", ["rbf", "linear"])
def test_fit_optimise_export_rebuild(policy):
    agent = _agent(policy)
    info = agent.fit_dynamics(*_transitions())
    assert info["n"] == 40 and not info["sparse"]
    m0, s0 = np.zeros(2), 0.01 * np.eye(2)
    res = agent.optimize_policy(m0, s0)
    assert res.value < res.initial  # the optimiser improved J
    ms, ss, cs = agent.predict(m0, s0)
    assert ms.shape == (11, 2) and cs.shape == (10,)
    tensors = agent.policy_tensors()
    assert all(isinstance(v, torch.Tensor) for v in tensors.values())
    from safetensors.torch import load, save

    ctrl = controller_from_tensors(load(save(tensors)))
    x = np.array([0.3, -0.2])
    with torch.no_grad():
        ref = float(agent.policy(torch.as_tensor(x)[None])[0, 0])
    assert abs(ctrl.act(x) - ref) < 1e-10
    assert abs(ctrl.act(x)) <= 3.0
    t = time.perf_counter()
    for _ in range(200):
        ctrl.act(x)
    assert (time.perf_counter() - t) / 200 < 2e-3  # far inside the 100 ms control period


def test_no_nan_reaches_the_policy():
    agent = _agent()
    x, u, xn = _transitions()
    x[3, 0] = np.nan  # dropped, not fitted
    agent.fit_dynamics(x, u, xn)
    agent.optimize_policy(np.zeros(2), 0.01 * np.eye(2))
    ctrl = agent.controller()
    with pytest.raises(ValueError, match="non-finite"):
        ctrl.act(np.array([np.nan, 0.0]))
    with pytest.raises(GPFitError):
        agent.fit_dynamics(np.zeros((5, 3)), np.zeros(5), np.zeros((5, 3)))


def test_optimiser_keeps_best_finite_parameters():
    # J = (p - 2)^2 is NaN from p = 1 on: its minimum lies behind the wall, so every method keeps stepping
    # into the NaN region after its best point. 12 evaluations end L-BFGS at an unevaluated line-search
    # trial, scipy at a NaN point and Adam one step into the NaN region: only restoring the best finite
    # parameters returns what the result reports
    p = torch.nn.Parameter(torch.tensor([0.0], dtype=torch.float64))
    values = []

    def obj():
        v = (p - 2.0) ** 2
        v = v if float(p.detach()) < 1.0 else v * float("nan")
        values.append(float(v.detach()))
        return v

    for method in ("lbfgs", "scipy", "adam"):
        values.clear()
        p.data.fill_(0.0)
        r = minimize([p], obj, OptimConfig(method=method, max_evals=12, adam_lr=0.2))
        assert r.n_evals == len(values) == 12 and r.value == min(v for v in values if math.isfinite(v))
        after_best = values[values.index(r.value) + 1 :]
        assert any(not math.isfinite(v) for v in after_best), (method, values)  # the wall was hit after it
        assert torch.isfinite(p).all() and 0.3 < float(p.detach()) < 1.0 and r.value < r.initial, (method, p)
        with torch.no_grad():
            assert float(obj()) == r.value, (method, p, r.value)  # the returned parameters are the best seen


def test_optimisers_reach_a_minimum_walled_by_nan():
    p = torch.nn.Parameter(torch.tensor([2.0], dtype=torch.float64))

    def obj():  # NaN outside |p| < 3: a step there must not stick
        v = (p - 1.0) ** 2
        return v if abs(float(p.detach())) < 3 else v * float("nan")

    for method in ("lbfgs", "scipy", "adam"):
        p.data.fill_(2.0)
        r = minimize([p], obj, OptimConfig(method=method, max_evals=60, adam_lr=0.2))
        assert torch.isfinite(p).all() and r.value <= 1.0 + 1e-12, (method, p)
        assert abs(float(p.detach()) - 1.0) < 0.2, (method, p)


def test_initial_rbf_policy_spread_and_length_scale_floors():
    # theta_dot barely varies in these data: without floors the policy starts as narrow as the data
    x, u, xn = _transitions(n=40)
    x[:, 1] *= 0.01
    xn[:, 1] = x[:, 1]
    widths = {}
    for floor in (None, 1.0):
        agent = _agent()
        agent.config.n_basis = 200  # enough centres for a stable spread estimate
        agent.config.policy_ls_min = agent.config.policy_spread_min = floor
        agent.fit_dynamics(x, u, xn)
        agent._init_policy()
        ls = torch.exp(agent.policy.log_ls.detach())[0]
        widths[floor] = (float(agent.policy.centres.detach()[:, 1].std()), float(ls[1]))
    assert widths[None][0] < 0.1 and widths[None][1] < 0.1
    assert 0.8 < widths[1.0][0] < 1.2 and widths[1.0][1] >= 1.0


def test_optimiser_says_why_it_stopped_after_one_evaluation(caplog):
    # J = 1 - exp(-p^2) is exactly flat at p = 0: L-BFGS returns after its first evaluation
    p = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))
    with caplog.at_level("WARNING", logger="hilo.models.pilco.optimize"):
        r = minimize([p], lambda: 1.0 - torch.exp(-(p**2).sum()), OptimConfig(max_evals=50))
    assert r.n_evals == 1 and r.reason == "grad_tol" and r.grad_max == 0.0
    assert "stopped after 1 evaluations: grad_tol" in caplog.text
    q = torch.nn.Parameter(torch.tensor([-1.2, 1.0], dtype=torch.float64))  # Rosenbrock: many steps
    r = minimize(
        [q], lambda: (1 - q[0]) ** 2 + 100 * (q[1] - q[0] ** 2) ** 2, OptimConfig(max_evals=5, max_iter=50)
    )
    assert r.reason == "max_evals" and r.n_evals == 5


def _saturate(policy):
    """u = u_max sin(0 x + pi/2): the constant top torque, where J is exactly flat in (W, b)."""
    with torch.no_grad():
        policy.weight.zero_()
        policy.bias.fill_(np.pi / 2)


def test_flat_warm_start_hands_its_budget_to_a_random_restart():
    m0, s0 = np.zeros(2), 0.01 * np.eye(2)
    runs = {}
    for restarts in (0, 1):
        agent = _agent("linear")
        agent.config.policy_restarts = restarts
        agent.fit_dynamics(*_transitions())
        agent._init_policy()
        _saturate(agent.policy)
        runs[restarts] = (agent.optimize_policy(m0, s0), agent)
    stuck, _ = runs[0]
    assert stuck.n_evals == 1 and stuck.reason == "grad_tol"  # alone, the warm start cannot move
    r, agent = runs[1]
    starts = agent.last_starts
    # the flat warm start wins the screen (predicted better than the random draws), stalls at once,
    # and hands the rest of the budget to the random restart, whose lower J is kept
    assert [s[0] for s in starts] == ["warm", "random8"] and starts[0][3] == 1 and starts[0][4] == "grad_tol"
    assert r.n_evals > 1 and r.value < stuck.value and r.initial == stuck.initial
    assert abs(float(agent.policy.bias.detach()[0]) - np.pi / 2) > 1e-6  # the saturated policy was left


def test_screen_replaces_a_warm_start_predicted_worse():
    agent = _agent("linear")
    agent.config.policy_restarts = 1
    agent.fit_dynamics(*_transitions())
    agent._init_policy()
    with torch.no_grad():  # the full torque away from the target: worse than almost any random policy
        agent.policy.weight.zero_()
        agent.policy.bias.fill_(-np.pi / 2)
    m0, s0 = np.zeros(2), 0.01 * np.eye(2)
    j_bad = agent._predicted_j(agent._t(m0), agent._t(s0), None)
    r = agent.optimize_policy(m0, s0)
    assert agent.last_starts[0][0] == "random8" and agent.last_starts[0][1] < j_bad
    assert r.value < j_bad


def test_no_restart_starts_in_the_last_fifth_of_the_time_limit(monkeypatch):
    # a start that stalls late leaves too little time for another one: its screening alone would
    # overrun the limit, so the search ends there with what it has
    from hilo.models.pilco import agent as agent_mod
    from hilo.models.pilco.optimize import OptimResult

    limit = 0.5
    cfg = PilcoConfig(n_basis=4, u_max=(2.0,), policy_restarts=2, policy_screen=3,
                      optim=OptimConfig(time_limit_s=limit, max_evals=100))  # fmt: skip
    agent = Pilco(StateSpec(2), SaturatingCost([0.0, 0.0], np.eye(2)), cfg)
    screened = []

    def screen(m0, s0, horizon, n):
        screened.append(n)
        agent._init_policy()

    def stalls_late(params, objective, cfg_k):
        time.sleep(0.85 * limit)
        return OptimResult(1.0, 2.0, 3, 0.85 * limit, "lbfgs", "change_tol")

    monkeypatch.setattr(agent, "_screened_random_policy", screen)
    monkeypatch.setattr(agent_mod, "minimize", stalls_late)
    r = agent.optimize_policy(np.zeros(2), 0.01 * np.eye(2))
    assert screened == [3] and len(agent.last_starts) == 1
    assert r.seconds < limit
