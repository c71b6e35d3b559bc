"""`hilo eval pendulum` and `hilo bench pilco`, cut short so that they run in seconds: what they print
and the exit status that says whether the swing-up target was met."""

from __future__ import annotations

import pytest

from hilo.evaluation import bench_pilco, pendulum


def test_pendulum_cli_reports_every_iteration_and_fails_when_not_solved(json_line):
    # one learning iteration of 4 evaluations cannot swing the pendulum up: the run says so in its
    # metrics and in its exit status, and still reports what the issue asks per iteration
    assert pendulum.main(["--seeds", "1", "--max-iters", "1", "--max-evals", "4", "--json"]) == 1
    res = json_line()
    m = res["metrics"]
    assert m["seeds_count"] == 1 and m["solved_within_54s_count"] == 0
    # no seed solved: no solving time, and the count that says why the series are empty (they held null)
    assert (
        m["solved_interaction_s"] == [] and m["solved_iteration_count"] == [] and m["not_solved_count"] == 1
    )
    per = m["per_seed/seed0"]
    assert per["solved_count"] == 0 and "solved_interaction_s" not in per
    assert per["data_count"] == [4 * 40]  # the four random rollouts of 40 actions
    assert per["evals_count"] == [4] and m["policy_opt_time_limited_count"] == 0  # the budget ended it
    # their 24 s (40 actions of 3 sub-steps of 0.05 s) and the learnt policy's 6 s
    assert per["interaction_s"] == [pytest.approx(30.0)]
    assert len(per["real_cost"]) == len(per["predicted_cost"]) == 1 and per["real_cost"][0] >= 0.0
    assert 0 < m["policy_opt_max_s"] and 0 < m["model_fit_max_s"]
    assert res["run"]["config"]["optim"]["max_evals"] == 4 and res["run"]["seeds"] == [0]


def test_pendulum_cli_counts_the_searches_its_time_limit_ended(json_line):
    # 150 evaluations cannot fit in 0.3 s: the search stops at the wall-clock limit, and says so
    assert pendulum.main(["--seeds", "1", "--max-iters", "1", "--time-limit", "0.3", "--json"]) == 1
    m = json_line()["metrics"]
    assert m["policy_opt_time_limited_count"] == 1 and m["per_seed/seed0"]["evals_count"][0] < 150


def test_pendulum_run_seed_stops_once_solved():
    # solved is judged on the last 10 steps' mean cos(theta) against the configured threshold: with a
    # threshold every rollout meets, the first iteration stops the run
    cfg = pendulum.PendulumEvalConfig(max_iters=3, solved_cos=-1.0)
    cfg.optim.max_evals = cfg.optim.max_iter = 3
    r = pendulum.run_seed(cfg, seed=1)
    assert r["solved_iteration"] == 1 and len(r["rows"]) == 1
    assert r["solved_interaction_s"] == r["rows"][0]["interaction_s"] == pytest.approx(30.0)


def test_bench_pilco_times_each_optimiser_from_the_same_start(json_line):
    args = ["--tasks", "pendulum", "--methods", "lbfgs,adam", "--evals", "3", "--reps", "1", "--json"]
    assert bench_pilco.main(args) == 0
    m = json_line()["metrics"]["pendulum"]
    assert m["data_count"] == 200  # the GPflow reference point: 5 rollouts of 40
    assert (
        m["objective_grad_s"] > 0
        and m["objective_grad_reference_s"] > 0
        and m["objective_grad_autograd_s"] > 0
    )
    assert m["autograd_to_numpy_ratio"] == pytest.approx(
        m["objective_grad_autograd_s"] / m["objective_grad_s"]
    )
    for method in ("lbfgs", "adam"):
        assert m[f"{method}_policy_opt_s"] > 0 and m[f"{method}_final_cost"] > 0
