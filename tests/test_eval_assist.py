"""`hilo eval assist`: the paper's experiment, cut short so that it runs in seconds."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from hilo.evaluation import assist
from hilo.learner.trainer import AssistTrainer
from hilo.models.pilco import OptimConfig


def _short(**kw) -> assist.AssistEvalConfig:
    # 6 s of random torque, one learning iteration, a policy search of 15 evaluations
    return assist.AssistEvalConfig(random_s=6.0, iterations=1, unassisted_episodes=2,
                                   optim=OptimConfig(max_evals=15, max_iter=15, time_limit_s=0.0),
                                   **kw)  # fmt: skip


def test_a_run_is_reproducible_and_bounded_by_evaluations_alone(shared_data):
    """Two runs of one seed give the same episode to the last digit: the search stops at its
    evaluation budget, not at a wall-clock limit that the machine's load would move."""
    a = assist.run(_short(), seed=3)
    b = assist.run(_short(), seed=3)
    assert a["rows"][0]["stop"].endswith("max_evals")
    keys = ("accumulated_cost", "predicted_cost", "mvc_pct", "final_error_rad", "interaction_s")
    assert [a["rows"][0][k] for k in keys] == [b["rows"][0][k] for k in keys]
    assert a["unassisted_cost"] == b["unassisted_cost"] > 0
    assert a["interaction_s"] == 6.0 + 3.0  # two random episodes of 3 s, one learning episode
    assert 0.0 < a["unassisted_mvc_pct"] < 100.0
    # one episode over time per stage for Fig. 7: 30 control steps of 0.1 s
    assert list(a["traces"]) == ["unassisted", "iteration 1"]
    for tr in a["traces"].values():
        assert len(tr["t_s"]) == len(tr["theta_rad"]) == len(tr["mvc_pct"]) == 30
        assert abs(tr["t_s"][-1] - 3.0) < 1e-9
    assert sum(a["traces"]["iteration 1"]["mvc_pct"]) / 30 == pytest.approx(a["rows"][0]["mvc_pct"])
    # per channel (E_r, E_l): their mean is the reported %MVC
    row = a["rows"][0]
    assert (row["mvc_r_pct"] + row["mvc_l_pct"]) / 2 == pytest.approx(row["mvc_pct"])
    assert (a["unassisted_mvc_r_pct"] + a["unassisted_mvc_l_pct"]) / 2 == pytest.approx(
        a["unassisted_mvc_pct"]
    )
    assert row["mvc_r_pct"] > 0 and row["mvc_l_pct"] > 0


def test_default_search_has_no_time_limit_and_is_the_clis():
    # run()'s default is what `hilo eval assist` runs: no wall-clock limit, and L-BFGS iterations
    # that never end the search before its evaluations do (60 iterations moved seed 0's result)
    optim = assist.AssistEvalConfig().optim
    assert optim.time_limit_s == 0.0
    assert optim.max_iter >= optim.max_evals


def test_cli_prints_the_iterations_and_ends_with_json(shared_data, capsys, tmp_path):
    png = tmp_path / "assist.png"
    args = ["--seed", "1", "--iterations", "1", "--max-evals", "15", "--json", "--plot", str(png)]
    assert assist.main(args) == 0
    assert png.stat().st_size > 10_000  # Figs. 6-7: four panels
    out = capsys.readouterr().out.strip().splitlines()
    res = json.loads(out[-1])
    m = res["metrics"]
    assert len(m["accumulated_cost"]) == 1 and m["unassisted_cost"] > 0
    assert m["final_to_unassisted_cost_ratio"] == m["accumulated_cost"][0] / m["unassisted_cost"]
    assert m["interaction_s"] == 15.0 + 3.0  # the paper's 15 s of random torque, one episode of 3 s
    assert res["run"]["config"]["optim"]["time_limit_s"] == 0.0
    assert res["run"]["config"]["optim"]["max_iter"] == 15
    assert any(line.startswith("iteration") for line in out)
    assert any(line.startswith("unassisted final error per trial (m): ") for line in out)
    assert len(m["unassisted_final_error_per_trial_m"]) == 5  # the paper's five unassisted trials
    assert m["unassisted_final_error_m"] == pytest.approx(np.mean(m["unassisted_final_error_per_trial_m"]))
    assert m["cost_rises_count"] == 0 and m["last_to_first_cost_ratio"] == 1.0  # one iteration


def test_the_live_learner_runs_the_task_that_eval_assist_evaluates():
    # `hilo learner`'s PILCO settings are the evaluated ones: cost, policy, model and search budget
    # (the live learner adds a wall-clock bound, a safety limit the offline eval must not have)
    live = AssistTrainer().agent
    _, cost, pc = assist.make_task(assist.AssistEvalConfig(), seed=0)
    assert np.allclose(live.cost.weight.cpu().numpy(), cost.weight.cpu().numpy())
    assert live.cost.idx == cost.idx

    def settings(c):
        d = dataclasses.asdict(c)
        d["optim"].pop("time_limit_s")
        return d

    assert settings(live.config) == settings(pc)
    assert live.config.optim.time_limit_s > 0


def test_several_seeds_in_parallel_report_their_means_and_each_seed(shared_data, capsys, tmp_path):
    png = tmp_path / "assist.png"
    common = ["--iterations", "1", "--max-evals", "8", "--json"]
    assert assist.main(["--seed", "2", *common]) == 0
    alone = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["metrics"]
    assert assist.main(["--seed", "1", "--seeds", "2", "--jobs", "2", "--plot", str(png), *common]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    res = json.loads(out[-1])
    # a line per seed, then the pooled figures one per line
    assert any(line.startswith("seed  cost_per_iteration") for line in out)
    assert any(line.startswith("pooled over the seeds") for line in out)
    m = res["metrics"]
    assert res["run"]["seeds"] == [1, 2] and m["seeds_count"] == 2
    per = {k.removeprefix("per_seed/"): v for k, v in m.items() if k.startswith("per_seed/")}
    assert list(per) == ["seed1", "seed2"]
    # a seed run in a worker process gives what it gives alone, to the last digit
    for k in ("accumulated_cost", "mvc_pct", "mvc_r_pct", "mvc_l_pct", "unassisted_cost", "final_error_m"):
        assert per["seed2"][k] == alone[k]
    r = [p["final_to_unassisted_mvc_ratio"] for p in per.values()]
    assert m["final_to_unassisted_mvc_ratio"] == pytest.approx(np.mean(r))
    assert m["final_to_unassisted_mvc_worst_ratio"] == max(r)
    assert m["accumulated_cost"] == pytest.approx([np.mean([p["accumulated_cost"][0] for p in per.values()])])
    assert m["mvc_target_met_count"] == sum(x <= 0.25 for x in r)
    # what each count counts, said in the output
    assert any(line.startswith("final_error_target_met_count: seeds whose last (assisted)") for line in out)
    assert "cost_fell_every_iteration_count" in m and "unassisted_final_error_target_met_count" in m
    assert all(len(p["unassisted_final_error_per_trial_m"]) == 5 for p in per.values())
    assert png.stat().st_size > 10_000


def test_seeds_and_jobs_must_be_positive(capsys):
    with pytest.raises(SystemExit):
        assist.main(["--seeds", "0"])
    assert "at least 1" in capsys.readouterr().err


def test_the_cost_width_gives_the_documented_unassisted_cost_per_step(shared_data):
    """The module docstring's figures for sigma_c = 0.04 (it said "near 0.5" per step; it is 0.37-0.39,
    bimodal): the reach's first 1.2 s cost most, the rest of the episode little."""
    from hilo.algorithms.assisted_arm import AssistedArmEnv

    _, cost, _ = assist.make_task(assist.AssistEvalConfig(), seed=0)
    env = AssistedArmEnv(seed=0)
    c = np.array([cost.value_np(env.rollout(lambda x: 0.0)["states"][1:]) for _ in range(5)])
    assert 0.3 < c.mean() < 0.45
    assert c[:, :12].mean() > 0.6 and c[:, 12:].mean() < 0.2
    assert 0.3 < np.mean(c < 0.1) < 0.5 and np.mean(c > 0.9) < 0.15


def _fake_run(costs, un_errors, final_error=0.01):
    rows = [{"iteration": i + 1, "accumulated_cost": c, "mvc_pct": 10.0, "mvc_r_pct": 10.0, "mvc_l_pct": 10.0,
             "final_error_rad": final_error, "policy_opt_s": 1.0, "model_fit_s": 1.0}
            for i, c in enumerate(costs)]  # fmt: skip
    return {"rows": rows, "unassisted_cost": 11.0, "unassisted_mvc_pct": 26.0, "unassisted_mvc_r_pct": 30.0,
            "unassisted_mvc_l_pct": 22.0, "unassisted_final_error_rad": float(np.mean(un_errors)),
            "unassisted_final_errors_rad": un_errors, "interaction_s": 30.0}  # fmt: skip


def test_the_cost_falling_over_the_iterations_and_each_unassisted_trial_are_reported():
    """The target "the accumulated cost falls over the 5 iterations" was computed nowhere (seed 0 rose
    from 11.3 to 22.6 at iteration 2, unflagged), and the unassisted final error only as a mean."""
    rose = assist.seed_metrics(_fake_run([11.3, 22.6, 4.6, 2.8, 1.0], [0.03, 0.12, 0.02]))
    assert rose["cost_rises_count"] == 1
    assert rose["last_to_first_cost_ratio"] == pytest.approx(1.0 / 11.3)
    assert rose["unassisted_final_error_per_trial_m"] == [0.03, 0.12, 0.02]
    assert rose["unassisted_final_error_worst_m"] == 0.12
    fell = assist.seed_metrics(_fake_run([12.0, 9.0, 7.0, 5.0, 3.0], [0.01, 0.02, 0.03]))
    assert fell["cost_rises_count"] == 0
    worse = assist.seed_metrics(_fake_run([5.0, 6.0, 7.0, 8.0, 9.0], [0.01, 0.02, 0.03], final_error=0.3))
    pooled = assist.pooled_metrics([rose, fell, worse])
    assert pooled["cost_fell_every_iteration_count"] == 1
    assert pooled["cost_last_below_first_count"] == 2
    assert pooled["final_error_target_met_count"] == 2  # the assisted last episode's error
    assert pooled["unassisted_final_error_target_met_count"] == 2  # every unassisted trial within 0.1 rad
    assert pooled["unassisted_final_error_worst_m"] == 0.12
    assert "unassisted_final_error_per_trial_m" not in pooled  # a per-seed figure
    assert set(assist.COUNT_NOTES) == {k for k in pooled if k.endswith("_count") and k != "seeds_count"} - {
        "cost_rises_count"
    }
