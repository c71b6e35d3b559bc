"""`hilo eval pendulum`: PILCO swing-up of the Pendulum-v1 dynamics, per seed: data size, seconds of
model fitting and policy optimisation, real and predicted reward, interaction seconds so far."""

from __future__ import annotations

import argparse
import logging
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from hilo.algorithms.pendulum import Pendulum, PendulumConfig
from hilo.core import cli_args
from hilo.models.pilco import OptimConfig, Pilco, PilcoConfig, SaturatingCost, StateSpec

log = logging.getLogger(__name__)


@dataclass
class PendulumEvalConfig:
    horizon: int = 40  # actions per rollout (6 s)
    n_random: int = 4  # random rollouts before learning
    n_basis: int = 30
    max_iters: int = 8  # learning iterations at most; stop once solved
    cost_width: float = (
        0.5  # sigma_c on the tip position (m), as PILCO's pendulum; 1.0 stalled at cos ~0.74 (seed 0)
    )
    velocity_weight: float = 0.0  # no cost on speed: the tip distance alone drives the swing-up
    init_std: float = 0.05
    solved_cos: float = 0.95  # solved: mean cos(theta) over the last 10 steps
    solved_last: int = 10
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(max_iter=150, max_evals=150))
    # RBF policy length-scales start at >= 1 (GPflow's RbfController starts at 1): the random rollouts
    # leave cos(theta) within ~0.05 of -1, and a policy started at that spread is flat near upright, so
    # the optimiser cannot shape the balancing part (seed 0: stuck at J ~35 of 40 for five iterations
    # without it, solved at iteration 2 with it)
    policy_ls_min: float = 1.0
    # and the initial centres spread at least as widely (GPflow draws them from N(0, 1)): drawn from
    # the random rollouts alone they all sit near hanging down, none near upright, where balancing
    # needs them (seeds 2 and 3: J ~24 with the pendulum falling over again at the end without it,
    # solved at iterations 4 and 5 with it)
    policy_spread_min: float = 1.0
    # the first search starts from the best of policy_screen random policies by predicted J, a later one from the
    # lower of that and the warm start; up to 2 restarts when a start stalls before its budget
    # (PilcoConfig.policy_restarts). From the warm start alone, seeds 1 and 3 kept a policy that never
    # swings up (real cost 34-36 of 40 for 8 iterations; seed 3 solved at iteration 7); with the
    # screened start they solved at iteration 2. Three runs of `--seeds 5` on a 2-core AMD EPYC then
    # solved 4, 3 and 5 of 5 within 54 s, and `--seeds 10` 6 of 10 (seeds 4, 5, 6, 9 not): every
    # search runs into its 19 s limit, so how far it gets moves with the machine's speed and load.
    # On a 2-core Intel Xeon (0.11-0.13 s per objective+gradient against ~0.16 there), `--seeds 5`
    # solved 4 of 5 (seeds 1-4 at 42 / 36 / 36 / 30 s; no search hit the limit) and `--seeds 10` 7 of
    # 10 (seeds 0, 6, 9 not; seed 0 sits at mean cos ~0.43, its reward predicted within 0.1: a local
    # optimum of the search, not a model error, that random restarts from the best of 8 draws did not
    # leave within the time left). Screening 32 draws per start instead (forward passes, ~1/4 of an
    # evaluation each) solved seeds 0, 6 and 9 at 36 / 36 / 42 s and the other seven too (1-5, 7, 8
    # at 48 / 30 / 42 / 30 / 36 / 36 / 54 s), searches at most 19.2 s, seeds run one by one; then
    # `--seeds 10` 9 of 10 within 54 s (seed 8 at 66 s: the time limit again), all 10 within 8 iterations.
    policy_restarts: int = 2
    policy_screen: int = 32
    threads: int = 1


def make_task(cfg: PendulumEvalConfig, seed: int) -> tuple[StateSpec, SaturatingCost, PilcoConfig]:
    # z = [theta, theta_dot, sin theta, cos theta]; policy and GP see [theta_dot, sin, cos]
    spec = StateSpec(2, angle_idx=(0,), policy_idx=(1, 2, 3), dyn_idx=(1, 2, 3))
    # squared tip distance to upright: l^2 (sin^2 + (cos - 1)^2)
    w = np.diag([cfg.velocity_weight, 1.0 / cfg.cost_width**2, 1.0 / cfg.cost_width**2])
    cost = SaturatingCost([0.0, 0.0, 1.0], w, idx=(1, 2, 3))
    pc = PilcoConfig(n_basis=cfg.n_basis, u_max=(2.0,), horizon=cfg.horizon, optim=cfg.optim, seed=seed,
                     policy_ls_min=cfg.policy_ls_min, policy_spread_min=cfg.policy_spread_min,
                     policy_restarts=cfg.policy_restarts, policy_screen=cfg.policy_screen)  # fmt: skip
    return spec, cost, pc


def run_episode(env: Pendulum, horizon: int, act) -> tuple[np.ndarray, np.ndarray, float]:
    x = env.reset()
    xs, us, rew = [x], [], 0.0
    for _ in range(horizon):
        u = float(np.clip(act(x), -2.0, 2.0))
        x = env.step(u)
        rew += env.gym_reward(x, u)
        xs.append(x)
        us.append(u)
    return np.array(xs), np.array(us), rew


def run_seed(cfg: PendulumEvalConfig, seed: int, progress=None) -> dict:
    env = Pendulum(PendulumConfig(init_std=cfg.init_std), seed=seed)
    rng = np.random.default_rng(seed + 1000)
    spec, cost, pc = make_task(cfg, seed)
    agent = Pilco(spec, cost, pc)
    from hilo.models.pilco.moment_matching import augment_np

    m0 = np.array([np.pi, 0.0])
    s0 = np.diag([cfg.init_std**2, cfg.init_std**2])
    xs_all, us_all, xn_all = [], [], []
    interaction = 0.0
    for _ in range(cfg.n_random):
        xs, us, _ = run_episode(env, cfg.horizon, lambda x: rng.uniform(-2, 2))
        xs_all.append(xs[:-1])
        us_all.append(us)
        xn_all.append(xs[1:])
        interaction += cfg.horizon * env.control_dt
    rows, solved_at, solved_s = [], None, None
    for it in range(1, cfg.max_iters + 1):
        X, U, XN = np.concatenate(xs_all), np.concatenate(us_all), np.concatenate(xn_all)
        fit = agent.fit_dynamics(X, U, XN)
        res = agent.optimize_policy(m0, s0)
        ctrl = agent.controller()
        xs, us, gym = run_episode(env, cfg.horizon, ctrl.act)
        interaction += cfg.horizon * env.control_dt
        real_cost = float(cost.value_np(augment_np(xs[1:], spec.angle_idx)).sum())
        mean_cos = float(np.cos(xs[-cfg.solved_last :, 0]).mean())
        row = {"iteration": it, "data_count": fit["n"], "model_fit_s": fit["seconds"], "policy_opt_s": res.seconds,
               "evals_count": res.n_evals, "stop": res.reason, "s_per_eval": res.seconds_per_eval, "real_reward": -real_cost,
               "predicted_reward": -res.value, "gym_return": gym, "mean_cos_last10": mean_cos,
               "interaction_s": interaction}  # fmt: skip
        rows.append(row)
        log.info("seed %d %s", seed, row)
        if progress is not None:
            progress.update(1)
            progress.set_postfix(seed=seed, it=it, cos=f"{mean_cos:.2f}")
        xs_all.append(xs[:-1])
        us_all.append(us)
        xn_all.append(xs[1:])
        if mean_cos >= cfg.solved_cos:
            solved_at, solved_s = it, interaction
            break
    return {"seed": seed, "solved_iteration": solved_at, "solved_interaction_s": solved_s, "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hilo eval pendulum", description=__doc__)
    ap.add_argument("--seeds", type=cli_args.positive_int, default=5)
    ap.add_argument("--first-seed", type=cli_args.non_negative_int, default=0)
    ap.add_argument("--max-iters", type=cli_args.positive_int, default=8)
    ap.add_argument("--optimizer", default="lbfgs", choices=["lbfgs", "scipy", "adam"])
    ap.add_argument("--threads", type=cli_args.positive_int, default=1)
    ap.add_argument(
        "--max-evals",
        type=cli_args.positive_int,
        default=150,
        help="objective+gradient evaluations per optimisation",
    )
    ap.add_argument(
        "--time-limit", type=float, default=OptimConfig.time_limit_s, help="seconds per optimisation"
    )
    ap.add_argument("--restarts", type=cli_args.non_negative_int, default=PendulumEvalConfig.policy_restarts,
                    help="screened random restarts of the policy search (0: the warm start alone)")  # fmt: skip
    ap.add_argument("--compile", action="store_true", help="torch.compile the GP moment matching")
    ap.add_argument("--cost-width", type=float, default=PendulumEvalConfig.cost_width)
    ap.add_argument("--velocity-weight", type=float, default=PendulumEvalConfig.velocity_weight)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    torch.set_num_threads(a.threads)
    if a.compile:
        from hilo.models.pilco.moment_matching import enable_compile

        enable_compile()
    cfg = PendulumEvalConfig(max_iters=a.max_iters, optim=OptimConfig(method=a.optimizer, max_evals=a.max_evals, max_iter=a.max_evals, time_limit_s=a.time_limit), threads=a.threads,
                             cost_width=a.cost_width, velocity_weight=a.velocity_weight,
                             policy_restarts=a.restarts)  # fmt: skip
    from tqdm import tqdm

    from hilo.core.report import emit, flatten_tables, format_table, run_info

    seeds = list(range(a.first_seed, a.first_seed + a.seeds))
    t0 = time.perf_counter()
    results = []
    with tqdm(total=len(seeds) * cfg.max_iters, file=sys.stderr, desc="pendulum") as bar:
        for s in seeds:
            results.append(run_seed(cfg, s, bar))
    text = []
    for r in results:
        text.append(
            f"seed {r['seed']}: solved at iteration {r['solved_iteration']} after {r['solved_interaction_s']} s"
        )
        text.append(format_table(r["rows"]))
    solved = [
        r
        for r in results
        if r["solved_interaction_s"] is not None and r["solved_interaction_s"] <= 54.0 + 1e-9
    ]
    all_rows = [row for r in results for row in r["rows"]]
    # a seed that never met the target has no solving time or iteration: the two series hold the solved
    # seeds' only (in seed order; each seed's row says whether it was, `solved_count` 1 or 0), and
    # `not_solved_count` says how many are missing from them
    done = [r for r in results if r["solved_interaction_s"] is not None]
    metrics = {
        "seeds_count": len(seeds),
        "solved_within_54s_count": len(solved),
        "not_solved_count": len(results) - len(done),
        "solved_interaction_s": [r["solved_interaction_s"] for r in done],
        "solved_iteration_count": [r["solved_iteration"] for r in done],
        "policy_opt_median_s": float(np.median([x["policy_opt_s"] for x in all_rows])),
        "policy_opt_max_s": float(np.max([x["policy_opt_s"] for x in all_rows])),
        "model_fit_max_s": float(np.max([x["model_fit_s"] for x in all_rows])),
        "objective_grad_median_s": float(np.median([x["s_per_eval"] for x in all_rows])),
        # searches the wall-clock limit ended before their evaluations ran out: on a slower machine
        # the limit, not the budget, decides how far the search gets
        "policy_opt_time_limited_count": sum(x["stop"].endswith("time_limit") for x in all_rows),
        "wall_s": time.perf_counter() - t0,
        "per_seed": {f"seed{r['seed']}": {k: [row[k] for row in r["rows"]] for k in (
            "data_count", "model_fit_s", "policy_opt_s", "evals_count", "real_reward", "predicted_reward", "interaction_s")}
            | {"solved_count": int(r["solved_interaction_s"] is not None)}
            | ({"solved_interaction_s": r["solved_interaction_s"], "solved_iteration_count": r["solved_iteration"]}
               if r["solved_interaction_s"] is not None else {})
            for r in results},
    }  # fmt: skip
    # per_seed leaves are lists; names must end in units: the costs themselves (lower is better), not
    # the rewards (minus the costs) the table shows
    for v in metrics["per_seed"].values():
        v["real_cost"] = [-x for x in v.pop("real_reward")]
        v["predicted_cost"] = [-x for x in v.pop("predicted_reward")]
    text.append(format_table([{k: v for k, v in metrics.items() if not isinstance(v, dict)}]))
    # one level of tables: per_seed/seed0, ...
    emit(flatten_tables(metrics), run_info(asdict(cfg), seeds=seeds), as_json=a.json, text="\n\n".join(text))
    return 0 if len(solved) >= min(4, len(seeds)) else 1


if __name__ == "__main__":
    raise SystemExit(main())
